//! A scripted vehicle on the far end of an in-memory transport.
//!
//! It is a test fixture for protocol behaviour, not a simulator: it sends
//! heartbeats, answers commands from a script, and serves the mission
//! protocol the way ArduPilot (MISSION_REQUEST only, HOME at seq 0, re-ask
//! every second, give up after 8 tries, INVALID_SEQUENCE for an item it did
//! not ask for, ERROR for one once it is no longer receiving, DENIED to a
//! list request while receiving, the final ACK sent once) or PX4
//! (MISSION_REQUEST first, then MISSION_REQUEST_INT, a repeated last item
//! acknowledged again) do, optionally out of order, with NACKs, with its
//! final ACKs dropped, or with a seeded random drop rate in both directions.

#![allow(dead_code, deprecated)]

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_link::frame::{FrameParser, encode_frame};
use mxd_link::transport::MemoryPeer;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use tokio::time::Instant;

/// What the vehicle does with one COMMAND_LONG / COMMAND_INT.
#[derive(Clone, Debug)]
pub enum Reply {
    Ack(MavResult),
    Text(&'static str),
    /// Send the following replies after this long.
    Delay(Duration),
}

pub type Script = Arc<dyn Fn(MavCmd, u32) -> Vec<Reply> + Send + Sync>;

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Style {
    ArduPilot,
    Px4,
}

pub struct VehicleConfig {
    pub style: Style,
    pub mav_type: MavType,
    pub script: Script,
    pub drop_rate: f64,
    pub seed: u64,
    /// Seqs to request on upload instead of 0..count (duplicates allowed).
    pub request_order: Option<Vec<u16>>,
    /// Answer MISSION_COUNT with this ACK.
    pub nack_upload: Option<MavMissionResult>,
    /// Drop this many final upload ACKs (ACCEPTED after the last item).
    pub drop_final_acks: u32,
    /// While true, MISSION_COUNT goes unanswered.
    pub ignore_uploads: Arc<Mutex<bool>>,
    pub send_heartbeats: Arc<Mutex<bool>>,
}

impl VehicleConfig {
    pub fn new(style: Style) -> VehicleConfig {
        VehicleConfig {
            style,
            mav_type: MavType::MAV_TYPE_QUADROTOR,
            script: Arc::new(|_, _| vec![Reply::Ack(MavResult::MAV_RESULT_ACCEPTED)]),
            drop_rate: 0.0,
            seed: 1,
            request_order: None,
            nack_upload: None,
            drop_final_acks: 0,
            ignore_uploads: Arc::new(Mutex::new(false)),
            send_heartbeats: Arc::new(Mutex::new(true)),
        }
    }
}

/// What the vehicle saw, for assertions.
#[derive(Default, Debug)]
pub struct Seen {
    /// (command, confirmation) of every COMMAND_LONG received.
    pub commands: Vec<(MavCmd, u8)>,
    pub command_ints: Vec<COMMAND_INT_DATA>,
    pub command_longs: Vec<COMMAND_LONG_DATA>,
    /// Stored lists per mission type (0, 1, 2).
    pub lists: HashMap<u8, Vec<MISSION_ITEM_INT_DATA>>,
    pub heartbeats_from_link: Vec<MavHeader>,
    pub requests_sent: Vec<(u16, bool)>,
    /// MISSION_COUNTs received (upload starts).
    pub upload_counts: u32,
    /// MISSION_ACK results sent, in order.
    pub acks_sent: Vec<MavMissionResult>,
}

struct Receiving {
    mission_type: MavMissionType,
    count: u16,
    items: Vec<Option<MISSION_ITEM_INT_DATA>>,
    order: Vec<u16>,
    next: usize,
    asked_at: Instant,
    tries: u8,
    first_request: bool,
}

pub struct Vehicle {
    cfg: VehicleConfig,
    peer: MemoryPeer,
    rng: SmallRng,
    seq: u8,
    pub seen: Arc<Mutex<Seen>>,
    receiving: Option<Receiving>,
    finished_type: Option<(MavMissionType, u16)>,
    pending: Vec<(Instant, MavMessage)>,
    command_counts: HashMap<u32, u32>,
}

pub fn spawn(cfg: VehicleConfig, peer: MemoryPeer) -> Arc<Mutex<Seen>> {
    let seen = Arc::new(Mutex::new(Seen::default()));
    let v = Vehicle {
        rng: SmallRng::seed_from_u64(cfg.seed),
        cfg,
        peer,
        seq: 0,
        seen: Arc::clone(&seen),
        receiving: None,
        finished_type: None,
        pending: Vec::new(),
        command_counts: HashMap::new(),
    };
    tokio::spawn(v.run());
    seen
}

impl Vehicle {
    fn heartbeat(&self) -> MavMessage {
        let (autopilot, custom_mode) = match self.cfg.style {
            Style::ArduPilot => (MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 0),
            Style::Px4 => (MavAutopilot::MAV_AUTOPILOT_PX4, 0x0304_0000),
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: self.cfg.mav_type,
            autopilot,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn send(&mut self, msg: &MavMessage) {
        if self.cfg.drop_rate > 0.0 && self.rng.random_bool(self.cfg.drop_rate) {
            return;
        }
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let _ = self.peer.tx.try_send(encode_frame(h, msg));
    }

    async fn run(mut self) {
        let mut parser = FrameParser::new();
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        let mut next_hb = Instant::now();
        loop {
            tokio::select! {
                chunk = self.peer.rx.recv() => {
                    let Some(chunk) = chunk else { return };
                    if self.cfg.drop_rate > 0.0 && self.rng.random_bool(self.cfg.drop_rate) {
                        continue;
                    }
                    parser.push(&chunk);
                    let mut msgs = Vec::new();
                    while let Some(f) = parser.next_frame() {
                        if let Ok(m) = f.result {
                            msgs.push(m);
                        }
                    }
                    for (h, m) in msgs {
                        self.on_message(h, m);
                    }
                }
                _ = tick.tick() => {
                    let now = Instant::now();
                    if now >= next_hb {
                        next_hb = now + Duration::from_secs(1);
                        if *self.cfg.send_heartbeats.lock().unwrap() {
                            let hb = self.heartbeat();
                            self.send(&hb);
                        }
                    }
                    let due: Vec<MavMessage> = {
                        let (due, keep): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|(t, _)| *t <= now);
                        self.pending = keep;
                        due.into_iter().map(|(_, m)| m).collect()
                    };
                    for m in due {
                        self.send(&m);
                    }
                    self.reask(now);
                }
            }
        }
    }

    fn ask(&mut self) {
        let Some(r) = &mut self.receiving else { return };
        let seq = r.order[r.next];
        let mission_type = r.mission_type;
        let use_int = self.cfg.style == Style::Px4 && !r.first_request;
        r.first_request = false;
        r.asked_at = Instant::now();
        self.seen.lock().unwrap().requests_sent.push((seq, use_int));
        let msg = if use_int {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 191,
                mission_type,
            })
        } else {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: 1,
                target_component: 191,
                mission_type,
            })
        };
        self.send(&msg);
    }

    fn reask(&mut self, now: Instant) {
        let Some(r) = &mut self.receiving else { return };
        if now.duration_since(r.asked_at) < Duration::from_secs(1) {
            return;
        }
        r.tries += 1;
        if r.tries >= 8 {
            let mission_type = r.mission_type;
            self.receiving = None;
            self.ack(
                mission_type,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            );
            return;
        }
        self.ask();
    }

    fn ack(&mut self, mission_type: MavMissionType, result: MavMissionResult) {
        self.seen.lock().unwrap().acks_sent.push(result);
        self.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 1,
            target_component: 191,
            mavtype: result,
            mission_type,
            opaque_id: 0,
        }));
    }

    fn on_command(&mut self, command: MavCmd) {
        let n = self.command_counts.entry(command as u32).or_insert(0);
        *n += 1;
        let attempt = *n;
        let mut at = Instant::now();
        for reply in (self.cfg.script)(command, attempt) {
            let msg = match reply {
                Reply::Delay(d) => {
                    at += d;
                    continue;
                }
                Reply::Ack(result) => MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command,
                    result,
                    target_system: 1,
                    target_component: 191,
                    ..Default::default()
                }),
                Reply::Text(t) => MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity: MavSeverity::MAV_SEVERITY_CRITICAL,
                    text: t.into(),
                    ..Default::default()
                }),
            };
            if at <= Instant::now() {
                self.send(&msg);
            } else {
                self.pending.push((at, msg));
            }
        }
    }

    fn on_message(&mut self, header: MavHeader, msg: MavMessage) {
        match msg {
            MavMessage::HEARTBEAT(_) => self.seen.lock().unwrap().heartbeats_from_link.push(header),
            MavMessage::COMMAND_LONG(c) => {
                {
                    let mut seen = self.seen.lock().unwrap();
                    seen.commands.push((c.command, c.confirmation));
                    seen.command_longs.push(c.clone());
                }
                if c.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                    self.on_command(c.command);
                }
            }
            MavMessage::COMMAND_INT(c) => {
                self.seen.lock().unwrap().command_ints.push(c.clone());
                self.on_command(c.command);
            }
            MavMessage::MISSION_COUNT(c) => {
                self.seen.lock().unwrap().upload_counts += 1;
                if *self.cfg.ignore_uploads.lock().unwrap() {
                    return;
                }
                if let Some(code) = self.cfg.nack_upload {
                    self.ack(c.mission_type, code);
                    return;
                }
                if c.count == 0 {
                    self.seen
                        .lock()
                        .unwrap()
                        .lists
                        .insert(c.mission_type as u8, Vec::new());
                    self.ack(c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED);
                    return;
                }
                if self.receiving.is_some() {
                    return;
                }
                let order = match &self.cfg.request_order {
                    Some(o) if o.iter().all(|s| *s < c.count) => o.clone(),
                    _ => (0..c.count).collect(),
                };
                self.receiving = Some(Receiving {
                    mission_type: c.mission_type,
                    count: c.count,
                    items: vec![None; usize::from(c.count)],
                    order,
                    next: 0,
                    asked_at: Instant::now(),
                    tries: 0,
                    first_request: true,
                });
                self.ask();
            }
            MavMessage::MISSION_ITEM_INT(item) => {
                let Some(r) = &mut self.receiving else {
                    let t = item.mission_type;
                    if self.cfg.style == Style::Px4
                        && self.finished_type == Some((item.mission_type, item.seq))
                    {
                        self.ack(t, MavMissionResult::MAV_MISSION_ACCEPTED);
                    } else if self.cfg.style == Style::ArduPilot {
                        self.ack(t, MavMissionResult::MAV_MISSION_ERROR);
                    }
                    return;
                };
                if item.mission_type != r.mission_type || item.seq != r.order[r.next] {
                    if self.cfg.style == Style::ArduPilot {
                        let t = r.mission_type;
                        self.ack(t, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
                    }
                    return;
                }
                r.items[usize::from(item.seq)] = Some(item.clone());
                r.next += 1;
                r.tries = 0;
                if r.next < r.order.len() {
                    self.ask();
                    return;
                }
                if r.items.iter().any(|i| i.is_none()) {
                    return;
                }
                let mission_type = r.mission_type;
                let last = r.count - 1;
                let items: Vec<_> = r.items.drain(..).flatten().collect();
                self.receiving = None;
                self.finished_type = Some((mission_type, last));
                self.seen
                    .lock()
                    .unwrap()
                    .lists
                    .insert(mission_type as u8, items);
                if self.cfg.drop_final_acks > 0 {
                    self.cfg.drop_final_acks -= 1;
                    return;
                }
                self.ack(mission_type, MavMissionResult::MAV_MISSION_ACCEPTED);
            }
            MavMessage::MISSION_REQUEST_LIST(r) => {
                if self.cfg.style == Style::ArduPilot && self.receiving.is_some() {
                    self.ack(r.mission_type, MavMissionResult::MAV_MISSION_DENIED);
                    return;
                }
                let count = self
                    .seen
                    .lock()
                    .unwrap()
                    .lists
                    .get(&(r.mission_type as u8))
                    .map_or(0, |l| l.len() as u16);
                self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: 1,
                    target_component: 191,
                    mission_type: r.mission_type,
                    opaque_id: 0,
                }));
            }
            MavMessage::MISSION_REQUEST_INT(r) => {
                let item = self
                    .seen
                    .lock()
                    .unwrap()
                    .lists
                    .get(&(r.mission_type as u8))
                    .and_then(|l| l.get(usize::from(r.seq)).cloned());
                if let Some(mut item) = item {
                    item.target_system = 1;
                    item.target_component = 191;
                    self.send(&MavMessage::MISSION_ITEM_INT(item));
                }
            }
            _ => {}
        }
    }
}
