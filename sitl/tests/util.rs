//! Shared harness: a GCS-side client built from the `mavlink` crate's own types,
//! driving the pure `Sim` by stepping sim time (no sleeps).
#![allow(dead_code, deprecated)]

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_sitl::{Profile, Sim, SimConfig};

pub const COMPANION: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};

#[derive(Debug)]
pub struct Rig {
    pub sim: Sim,
    pub log: Vec<(f64, MavMessage)>,
}

impl Rig {
    pub fn new(cfg: SimConfig) -> Self {
        let mut sim = Sim::new(&cfg);
        let log = sim.drain_outbox().into_iter().map(|m| (0.0, m)).collect();
        Rig { sim, log }
    }
    pub fn fast(p: Profile) -> Self {
        Rig::new(SimConfig::fast(p))
    }
    /// Sends a message and returns what the vehicle answered immediately.
    pub fn send(&mut self, msg: MavMessage) -> Vec<MavMessage> {
        self.sim.handle(COMPANION, &msg);
        let out = self.sim.drain_outbox();
        let t = self.sim.time_s();
        self.log.extend(out.iter().cloned().map(|m| (t, m)));
        out
    }
    /// Steps sim time, collecting output.
    pub fn run(&mut self, seconds: f64) -> Vec<MavMessage> {
        let mut all = Vec::new();
        let steps = (seconds * 50.0).round() as u64;
        for _ in 0..steps {
            self.sim.step();
            let out = self.sim.drain_outbox();
            let t = self.sim.time_s();
            self.log.extend(out.iter().cloned().map(|m| (t, m)));
            all.extend(out);
        }
        all
    }
    /// Steps until `pred` holds or `max_s` of sim time passes; returns whether it held.
    pub fn run_until(&mut self, max_s: f64, mut pred: impl FnMut(&Sim) -> bool) -> bool {
        for _ in 0..(max_s * 50.0) as u64 {
            if pred(&self.sim) {
                return true;
            }
            self.run(0.02);
        }
        pred(&self.sim)
    }
    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> Vec<MavMessage> {
        self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }))
    }
    pub fn ack_of(out: &[MavMessage], cmd: MavCmd) -> Option<MavResult> {
        out.iter().find_map(|m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
            _ => None,
        })
    }
    /// Sends a command and returns the result of its immediate COMMAND_ACK.
    pub fn command_ack(&mut self, command: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        let out = self.command(command, p);
        Self::ack_of(&out, command)
    }
    pub fn arm(&mut self) -> Option<MavResult> {
        self.command_ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        )
    }
    pub fn set_mode(&mut self, custom: u32) -> Option<MavResult> {
        self.command_ack(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, custom as f32, 0., 0., 0., 0., 0.],
        )
    }
    pub fn takeoff(&mut self, alt: f32) -> Option<MavResult> {
        let out = self.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0., 0., 0., 0., 0., 0., alt]);
        Self::ack_of(&out, MavCmd::MAV_CMD_NAV_TAKEOFF)
    }

    /// Uploads `items` the way a GCS does; returns the final MISSION_ACK code.
    pub fn upload(
        &mut self,
        mission_type: MavMissionType,
        items: &[MISSION_ITEM_INT_DATA],
    ) -> MavMissionResult {
        let mut out = self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type,
            ..Default::default()
        }));
        for _ in 0..(items.len() + 2) {
            let mut next = None;
            for m in &out {
                match m {
                    MavMessage::MISSION_ACK(a) => return a.mavtype,
                    MavMessage::MISSION_REQUEST(r) => next = Some(r.seq),
                    MavMessage::MISSION_REQUEST_INT(r) => next = Some(r.seq),
                    _ => {}
                }
            }
            let Some(seq) = next else { break };
            let mut it = items[seq as usize].clone();
            it.seq = seq;
            it.mission_type = mission_type;
            out = self.send(MavMessage::MISSION_ITEM_INT(it));
        }
        panic!("upload ended without MISSION_ACK: {out:?}");
    }

    pub fn download(&mut self, mission_type: MavMissionType) -> Vec<MISSION_ITEM_INT_DATA> {
        let out = self.send(MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type,
            },
        ));
        let count = out
            .iter()
            .find_map(|m| match m {
                MavMessage::MISSION_COUNT(c) => Some(c.count),
                _ => None,
            })
            .expect("MISSION_COUNT");
        (0..count)
            .map(|seq| {
                let out = self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: 1,
                    target_component: 1,
                    mission_type,
                }));
                out.into_iter()
                    .find_map(|m| match m {
                        MavMessage::MISSION_ITEM_INT(i) => Some(i),
                        _ => None,
                    })
                    .expect("MISSION_ITEM_INT")
            })
            .collect()
    }

    pub fn statustexts(&self) -> Vec<String> {
        self.log
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }
    pub fn reached(&self) -> Vec<u16> {
        self.log
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::MISSION_ITEM_REACHED(r) => Some(r.seq),
                _ => None,
            })
            .collect()
    }
}

/// A mission item at metres north/east of CMAC, `alt` m above home.
pub fn wp(cmd: MavCmd, north_m: f64, east_m: f64, alt: f32) -> MISSION_ITEM_INT_DATA {
    let (lat, lon) = mxd_sitl::geo::to_global_deg(&mxd_sitl::GeoPoint::CMAC, north_m, east_m);
    MISSION_ITEM_INT_DATA {
        x: mxd_sitl::geo::deg_to_e7(lat),
        y: mxd_sitl::geo::deg_to_e7(lon),
        z: alt,
        command: cmd,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        autocontinue: 1,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }
}

pub fn home_placeholder() -> MISSION_ITEM_INT_DATA {
    // Deliberately wrong: the vehicle must ignore it and download its real home.
    wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 5000.0, 5000.0, 0.0)
}

pub fn copter_mission() -> Vec<MISSION_ITEM_INT_DATA> {
    vec![
        home_placeholder(),
        wp(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 20.0),
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 100.0, 0.0, 20.0),
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 100.0, 100.0, 25.0),
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 0.0, 100.0, 20.0),
    ]
}

/// Copter armed in GUIDED at 10 m, ready for AUTO.
pub fn copter_airborne() -> Rig {
    let mut rig = Rig::fast(Profile::ArduCopter);
    rig.run(3.0);
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.takeoff(10.0), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(rig.run_until(30.0, |s| s.snapshot().alt_rel_m > 9.7));
    rig
}
