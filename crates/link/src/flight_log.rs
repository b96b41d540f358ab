//! A tlog read back as what the vehicle did, for the flight report: its
//! positions, modes and armed state, the mission items it reported
//! reached, and the mission, fence and rally lists that crossed the link.
//!
//! Any tool's tlog reads the same (ours, QGroundControl's, MAVProxy's):
//! MAVLink 1 and 2 frames, other systems' traffic on the same link (ground
//! stations' heartbeats and commands) left out. The vehicle is the first
//! autopilot that sends a HEARTBEAT; a mission list is taken from either
//! direction (a ground station's upload or a download), once every item of
//! it has crossed. A position at (0, 0) is the autopilot before it has an
//! origin, not a position.

#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::{
    MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA, MavMessage, MavMissionType, MavModeFlag,
};
use mxd_core::mission::item::{MissionItem, alt_frame_of};
use mxd_core::position::LatLon;
use mxd_core::telemetry::{AutopilotKind, FlightMode};

use crate::frame::FrameParser;
use crate::identity::{LinkMonitor, VehicleIdentity};
use crate::mission::MissionKind;
use crate::modes::{VehicleClass, autopilot_kind, decode_mode, vehicle_class};
use crate::tlog::TlogRecord;

/// One GLOBAL_POSITION_INT of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoggedPosition {
    pub t_us: u64,
    pub at: LatLon,
    pub rel_alt_m: f64,
    pub ground_speed_m_s: f64,
}

/// The vehicle's mode or armed state as it changed (the first heartbeat, then
/// every change).
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedMode {
    pub t_us: u64,
    pub armed: bool,
    pub mode: FlightMode,
    /// As the autopilot's own ground station names it ("AUTO", "BRAKE").
    pub name: String,
}

/// A MISSION_ITEM_REACHED, by the plan index the rest of mxd speaks
/// (ArduPilot's home item at seq 0 taken off).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoggedReached {
    pub t_us: u64,
    pub plan_index: u16,
}

/// A whole mission, fence or rally list that crossed the link.
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedList {
    /// When its last item crossed.
    pub t_us: u64,
    pub kind: MissionKind,
    /// Plan-indexed: ArduPilot's home item is in `home`, not here.
    pub items: Vec<MissionItem>,
    /// ArduPilot's home item (seq 0), when it has a position.
    pub home: Option<LatLon>,
}

/// A STATUSTEXT of the vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedText {
    pub t_us: u64,
    /// MAV_SEVERITY: 0 emergency … 7 debug.
    pub severity: u8,
    pub text: String,
}

/// What a tlog says the vehicle did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FlightLog {
    pub vehicle: Option<VehicleIdentity>,
    pub positions: Vec<LoggedPosition>,
    pub modes: Vec<LoggedMode>,
    pub reached: Vec<LoggedReached>,
    pub lists: Vec<LoggedList>,
    /// HOME_POSITION as the vehicle last reported it.
    pub home: Option<LatLon>,
    pub texts: Vec<LoggedText>,
    /// The first and last record's time.
    pub span_us: Option<(u64, u64)>,
    /// Frames that did not parse (bad CRC, a message this dialect lacks).
    pub skipped_frames: u64,
}

impl FlightLog {
    /// The vehicle is a fixed-wing, for mode names and the like.
    pub fn fixed_wing(&self) -> bool {
        self.vehicle
            .is_some_and(|v| v.vehicle == VehicleClass::FixedWing)
    }
}

/// A list being transferred: its count, and the items seen so far by seq.
struct Pending {
    wire: Vec<Option<MissionItem>>,
}

fn kind_of(t: MavMissionType) -> Option<MissionKind> {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(MissionKind::Mission),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(MissionKind::Fence),
        MavMissionType::MAV_MISSION_TYPE_RALLY => Some(MissionKind::Rally),
        _ => None,
    }
}

fn item_of_int(it: &MISSION_ITEM_INT_DATA) -> MissionItem {
    let frame = it.frame as u8;
    // A global frame's x and y are degrees × 10⁷ in MISSION_ITEM_INT,
    // whichever global frame it names.
    let (x, y) = if alt_frame_of(frame).is_some() {
        (f64::from(it.x) / 1e7, f64::from(it.y) / 1e7)
    } else {
        (f64::from(it.x), f64::from(it.y))
    };
    MissionItem {
        command: it.command as u16,
        frame,
        params: [
            f64::from(it.param1),
            f64::from(it.param2),
            f64::from(it.param3),
            f64::from(it.param4),
            x,
            y,
            f64::from(it.z),
        ],
        autocontinue: it.autocontinue != 0,
    }
}

fn item_of_float(it: &MISSION_ITEM_DATA) -> MissionItem {
    MissionItem {
        command: it.command as u16,
        frame: it.frame as u8,
        params: [
            f64::from(it.param1),
            f64::from(it.param2),
            f64::from(it.param3),
            f64::from(it.param4),
            f64::from(it.x),
            f64::from(it.y),
            f64::from(it.z),
        ],
        autocontinue: it.autocontinue != 0,
    }
}

/// Reads `records` (in the order logged) as the vehicle's flight.
pub fn flight_log(records: &[TlogRecord]) -> FlightLog {
    let mut log = FlightLog {
        span_us: records
            .first()
            .zip(records.last())
            .map(|(a, b)| (a.unix_us, b.unix_us)),
        ..FlightLog::default()
    };
    let mut class = VehicleClass::Other;
    let mut pending: [Option<Pending>; 3] = [None, None, None];
    for r in records {
        let mut parser = FrameParser::new();
        parser.push(&r.frame);
        while let Some(frame) = parser.next_frame() {
            let Ok((header, msg)) = frame.result else {
                log.skipped_frames += 1;
                continue;
            };
            let t_us = r.unix_us;
            if log.vehicle.is_none()
                && let MavMessage::HEARTBEAT(hb) = &msg
                && LinkMonitor::is_vehicle_heartbeat(&header, hb)
            {
                class = vehicle_class(hb.mavtype);
                log.vehicle = Some(VehicleIdentity {
                    system_id: u8::try_from(header.system_id).unwrap_or(u8::MAX),
                    component_id: header.component_id,
                    autopilot: autopilot_kind(hb.autopilot),
                    vehicle: class,
                });
            }
            let Some(vehicle) = log.vehicle else {
                continue;
            };
            let from_vehicle = header.system_id == u32::from(vehicle.system_id)
                && header.component_id == vehicle.component_id;
            let to_vehicle = |system: u8, component: u8| {
                system == vehicle.system_id && (component == 0 || component == vehicle.component_id)
            };
            match &msg {
                MavMessage::MISSION_COUNT(c)
                    if from_vehicle || to_vehicle(c.target_system, c.target_component) =>
                {
                    if let Some(kind) = kind_of(c.mission_type) {
                        let list = Pending {
                            wire: vec![None; usize::from(c.count)],
                        };
                        pending[kind.index()] = Some(list);
                        finish(&mut log, &mut pending, kind, t_us);
                    }
                }
                MavMessage::MISSION_ITEM_INT(it)
                    if from_vehicle || to_vehicle(it.target_system, it.target_component) =>
                {
                    if let Some(kind) = kind_of(it.mission_type) {
                        fill(&mut log, &mut pending, kind, it.seq, item_of_int(it), t_us);
                    }
                }
                MavMessage::MISSION_ITEM(it)
                    if from_vehicle || to_vehicle(it.target_system, it.target_component) =>
                {
                    if let Some(kind) = kind_of(it.mission_type) {
                        fill(
                            &mut log,
                            &mut pending,
                            kind,
                            it.seq,
                            item_of_float(it),
                            t_us,
                        );
                    }
                }
                _ if !from_vehicle => {}
                MavMessage::HEARTBEAT(hb) => {
                    let armed = hb
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    let mode = decode_mode(vehicle.autopilot, class, hb.custom_mode);
                    if log
                        .modes
                        .last()
                        .is_none_or(|m| m.armed != armed || m.mode != mode)
                    {
                        log.modes.push(LoggedMode {
                            t_us,
                            armed,
                            mode,
                            name: mode
                                .name(Some(vehicle.autopilot), class == VehicleClass::FixedWing),
                        });
                    }
                }
                MavMessage::GLOBAL_POSITION_INT(p) if p.lat != 0 || p.lon != 0 => {
                    log.positions.push(LoggedPosition {
                        t_us,
                        at: LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7),
                        rel_alt_m: f64::from(p.relative_alt) / 1000.0,
                        ground_speed_m_s: f64::from(p.vx).hypot(f64::from(p.vy)) / 100.0,
                    });
                }
                MavMessage::MISSION_ITEM_REACHED(m) => {
                    if let Some(plan_index) = m.seq.checked_sub(vehicle.mission_home_offset()) {
                        log.reached.push(LoggedReached { t_us, plan_index });
                    }
                }
                MavMessage::HOME_POSITION(h) if h.latitude != 0 || h.longitude != 0 => {
                    log.home = Some(LatLon::new(
                        f64::from(h.latitude) / 1e7,
                        f64::from(h.longitude) / 1e7,
                    ));
                }
                MavMessage::STATUSTEXT(s) => {
                    let text = String::from_utf8_lossy(s.text.as_slice())
                        .trim_end_matches('\0')
                        .to_string();
                    log.texts.push(LoggedText {
                        t_us,
                        severity: s.severity as u8,
                        text,
                    });
                }
                _ => {}
            }
        }
    }
    log
}

fn fill(
    log: &mut FlightLog,
    pending: &mut [Option<Pending>; 3],
    kind: MissionKind,
    seq: u16,
    item: MissionItem,
    t_us: u64,
) {
    if let Some(slot) = pending[kind.index()]
        .as_mut()
        .and_then(|p| p.wire.get_mut(usize::from(seq)))
    {
        *slot = Some(item);
    }
    finish(log, pending, kind, t_us);
}

/// Moves a list whose every item has crossed into the log.
fn finish(log: &mut FlightLog, pending: &mut [Option<Pending>; 3], kind: MissionKind, t_us: u64) {
    let whole = pending[kind.index()]
        .as_ref()
        .is_some_and(|p| p.wire.iter().all(Option::is_some));
    if !whole {
        return;
    }
    let Some(list) = pending[kind.index()].take() else {
        return;
    };
    let mut items: Vec<MissionItem> = list.wire.into_iter().flatten().collect();
    let ardupilot = log
        .vehicle
        .is_some_and(|v| v.autopilot == AutopilotKind::ArduPilot);
    let mut home = None;
    if kind == MissionKind::Mission && ardupilot && !items.is_empty() {
        let h = items.remove(0);
        if h.params[4] != 0.0 || h.params[5] != 0.0 {
            home = Some(LatLon::new(h.params[4], h.params[5]));
        }
    }
    log.lists.push(LoggedList {
        t_us,
        kind,
        items,
        home,
    });
}

#[cfg(test)]
mod tests {
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::{
        GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MISSION_COUNT_DATA, MISSION_ITEM_REACHED_DATA,
        MavAutopilot, MavCmd, MavFrame, MavType,
    };

    use super::*;
    use crate::frame::{encode_frame, encode_frame_v1};

    fn rec(t_us: u64, sys: u8, comp: u8, msg: &MavMessage, v1: bool) -> TlogRecord {
        let h = MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: 0,
        };
        TlogRecord {
            unix_us: t_us,
            frame: if v1 {
                encode_frame_v1(h, msg)
            } else {
                encode_frame(h, msg)
            },
        }
    }

    fn heartbeat(
        mavtype: MavType,
        autopilot: MavAutopilot,
        custom_mode: u32,
        armed: bool,
    ) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype,
            autopilot,
            base_mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                MavModeFlag::empty()
            },
            ..Default::default()
        })
    }

    fn position(lat: i32, lon: i32) -> MavMessage {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat,
            lon,
            relative_alt: 20_000,
            vx: 300,
            vy: 400,
            ..Default::default()
        })
    }

    /// A ground station's tlog in MAVLink 1: its own heartbeats (system
    /// 255) among the copter's, the mission uploaded by the ground station
    /// with ArduPilot's home at seq 0 and MISSION_ITEM (float) items.
    #[test]
    fn a_ground_stations_mavlink1_tlog_reads_the_vehicle_alone() {
        let copter = |custom, armed| {
            heartbeat(
                MavType::MAV_TYPE_QUADROTOR,
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                custom,
                armed,
            )
        };
        let gcs = heartbeat(
            MavType::MAV_TYPE_GCS,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            0,
            false,
        );
        let item = |seq: u16, command: MavCmd, lat: f32, lon: f32| {
            MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
                seq,
                command,
                frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                x: lat,
                y: lon,
                z: 20.0,
                target_system: 1,
                target_component: 1,
                autocontinue: 1,
                ..Default::default()
            })
        };
        let records = [
            rec(1, 255, 190, &gcs, true),
            rec(2, 1, 1, &copter(0, false), true),
            rec(3, 1, 1, &position(0, 0), true),
            rec(
                4,
                255,
                190,
                &MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 3,
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                }),
                true,
            ),
            rec(
                5,
                255,
                190,
                &item(0, MavCmd::MAV_CMD_NAV_WAYPOINT, -35.36, 149.16),
                true,
            ),
            rec(
                6,
                255,
                190,
                &item(1, MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0),
                true,
            ),
            rec(7, 255, 190, &gcs, true),
            rec(
                8,
                255,
                190,
                &item(2, MavCmd::MAV_CMD_NAV_WAYPOINT, -35.361, 149.161),
                true,
            ),
            rec(9, 1, 1, &copter(3, true), true),
            rec(10, 1, 1, &position(-353_610_000, 1_491_610_000), true),
            // Another vehicle's position on the same link is not ours.
            rec(11, 2, 1, &position(-353_000_000, 1_490_000_000), true),
            rec(
                12,
                1,
                1,
                &MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq: 2 }),
                true,
            ),
            rec(13, 1, 1, &copter(6, true), false),
        ];
        let log = flight_log(&records);
        let v = log.vehicle.expect("the copter");
        assert_eq!((v.system_id, v.autopilot), (1, AutopilotKind::ArduPilot));
        assert_eq!(
            log.positions.len(),
            1,
            "(0, 0) and the other system left out"
        );
        assert_eq!(log.positions[0].ground_speed_m_s, 5.0);
        assert_eq!(
            log.modes
                .iter()
                .map(|m| (m.name.as_str(), m.armed))
                .collect::<Vec<_>>(),
            [("STABILIZE", false), ("AUTO", true), ("RTL", true)]
        );
        assert_eq!(log.lists.len(), 1);
        let list = &log.lists[0];
        assert_eq!(list.kind, MissionKind::Mission);
        assert_eq!(
            list.items.iter().map(|i| i.command).collect::<Vec<_>>(),
            [22, 16],
            "home taken off"
        );
        assert!((list.items[1].params[4] + 35.361).abs() < 1e-5);
        assert!(list.home.is_some());
        assert_eq!(
            log.reached,
            [LoggedReached {
                t_us: 12,
                plan_index: 1
            }]
        );
    }

    /// MISSION_ITEM_INT carries degrees × 10⁷ whichever global frame it
    /// names: mxd uploads GLOBAL_RELATIVE_ALT (3), not its _INT twin.
    #[test]
    fn mission_item_int_in_a_float_frame_number_is_still_degrees_e7() {
        let it = MISSION_ITEM_INT_DATA {
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            x: -353_627_214,
            y: 1_491_657_814,
            z: 30.0,
            ..Default::default()
        };
        let item = item_of_int(&it);
        assert!((item.params[4] + 35.362_721_4).abs() < 1e-9);
        assert!((item.params[5] - 149.165_781_4).abs() < 1e-9);
        let jump = MISSION_ITEM_INT_DATA {
            command: MavCmd::MAV_CMD_DO_JUMP,
            frame: MavFrame::MAV_FRAME_MISSION,
            x: 0,
            param1: 2.0,
            ..Default::default()
        };
        assert_eq!(item_of_int(&jump).params[0], 2.0);
    }
}
