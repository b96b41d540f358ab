//! A ground station's side of a conversation with one vehicle: heartbeats at 1 Hz of vehicle time,
//! every STATUSTEXT kept with its time, and the small client pieces the probes share (commands,
//! mode changes, message intervals, mission upload and download). It keeps no opinion on what the
//! answers should be; probes record what came back.

use mavlink::dialects::ardupilotmega::*;

use super::link::{LinkError, VehicleLink};
use crate::config::Profile;

/// Tags a probe failure that ends the conversation (the link died); anything the vehicle merely
/// did not answer is a recorded fact instead.
pub type Result<T> = std::result::Result<T, LinkError>;

/// A mission list item as the probes send and compare it.
pub type Item = MISSION_ITEM_INT_DATA;

pub struct Conversation<'l> {
    link: &'l mut dyn VehicleLink,
    pub profile: Profile,
    /// The autopilot's system id, learnt from its first HEARTBEAT (PX4 SITL uses 1 + instance).
    pub sysid: u8,
    next_heartbeat_ms: u64,
    /// Every STATUSTEXT with the vehicle time it arrived at.
    pub texts: Vec<(u64, String)>,
    pub heartbeat: Option<HEARTBEAT_DATA>,
    pub position: Option<GLOBAL_POSITION_INT_DATA>,
    last_text_id: u16,
    /// Everything the autopilot said, with the vehicle time it arrived at; probes read it back
    /// through [`Conversation::mark`] / [`Conversation::since`] and clear it between probes.
    pub log: Vec<(u64, MavMessage)>,
}

impl std::fmt::Debug for Conversation<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Conversation")
            .field("profile", &self.profile)
            .field("now_ms", &self.link.now_ms())
            .finish_non_exhaustive()
    }
}

/// What a command got back.
#[derive(Debug, Clone)]
pub struct CommandOutcome {
    pub result: Option<MavResult>,
    /// STATUSTEXTs between sending and shortly after the ACK.
    pub texts: Vec<String>,
    /// Messages (other than the ACK) that arrived in the same window, for probes that expect one.
    pub also: Vec<MavMessage>,
}

impl CommandOutcome {
    pub fn result_name(&self) -> String {
        self.result
            .map_or_else(|| "NO_ACK".to_string(), |r| format!("{r:?}"))
    }
}

/// How an upload answers the vehicle's requests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ItemEncoding {
    Int,
    Float,
}

/// What an upload got back.
#[derive(Debug, Clone, Default)]
pub struct UploadOutcome {
    pub ack: Option<MavMissionResult>,
    /// Names of the request messages the vehicle used (MISSION_REQUEST / MISSION_REQUEST_INT).
    pub request_kinds: Vec<&'static str>,
    pub requested: Vec<u16>,
}

impl UploadOutcome {
    pub fn ack_name(&self) -> String {
        self.ack
            .map_or_else(|| "NO_ACK".to_string(), |r| format!("{r:?}"))
    }
}

pub const TARGET_COMPONENT: u8 = 1;

impl<'l> Conversation<'l> {
    pub fn new(link: &'l mut dyn VehicleLink, profile: Profile) -> Self {
        Conversation {
            link,
            profile,
            sysid: 0,
            next_heartbeat_ms: 0,
            texts: Vec::new(),
            heartbeat: None,
            position: None,
            last_text_id: 0,
            log: Vec::new(),
        }
    }

    /// A position in the message log to read from later.
    pub fn mark(&self) -> usize {
        self.log.len()
    }

    pub fn since(&self, mark: usize) -> &[(u64, MavMessage)] {
        &self.log[mark.min(self.log.len())..]
    }

    pub fn clear_log(&mut self) {
        self.log.clear();
    }

    pub fn now_ms(&self) -> u64 {
        self.link.now_ms()
    }

    pub fn send(&mut self, msg: MavMessage) -> Result<()> {
        self.link.send(&msg)
    }

    /// The next message from the autopilot before vehicle time `until_ms`, keeping heartbeats going.
    pub fn next(&mut self, until_ms: u64) -> Result<Option<(u64, MavMessage)>> {
        loop {
            let now = self.link.now_ms();
            if now >= self.next_heartbeat_ms {
                self.next_heartbeat_ms = now + 1000;
                self.link.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_GCS,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }))?;
            }
            let step_until = until_ms.min(self.next_heartbeat_ms);
            match self.link.recv_until(step_until)? {
                Some((h, m)) => {
                    if self.sysid == 0
                        && h.component_id == TARGET_COMPONENT
                        && matches!(&m, MavMessage::HEARTBEAT(hb) if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID)
                    {
                        self.sysid = h.system_id as u8;
                    }
                    if self.sysid == 0
                        || h.system_id != u32::from(self.sysid)
                        || h.component_id != TARGET_COMPONENT
                    {
                        continue;
                    }
                    let t = self.link.now_ms();
                    match &m {
                        MavMessage::STATUSTEXT(s) => {
                            // Long texts come in chunks sharing an id (PX4); join them.
                            let part = s.text.to_str().unwrap_or("").to_string();
                            if s.id != 0 && s.chunk_seq > 0 && self.last_text_id == s.id {
                                if let Some((_, last)) = self.texts.last_mut() {
                                    last.push_str(&part);
                                    let joined = last.trim_end().to_string();
                                    *last = joined;
                                }
                            } else {
                                self.texts.push((t, part.trim_end().to_string()));
                            }
                            self.last_text_id = s.id;
                        }
                        MavMessage::HEARTBEAT(hb) => self.heartbeat = Some(hb.clone()),
                        MavMessage::GLOBAL_POSITION_INT(p) => self.position = Some(p.clone()),
                        _ => {}
                    }
                    self.log.push((t, m.clone()));
                    return Ok(Some((t, m)));
                }
                None if step_until >= until_ms => return Ok(None),
                None => {}
            }
        }
    }

    /// Receives (and drops) everything for `ms` of vehicle time.
    pub fn idle(&mut self, ms: u64) -> Result<()> {
        let until = self.now_ms() + ms;
        while self.next(until)?.is_some() {}
        Ok(())
    }

    /// Waits up to `ms` for a message `pick` accepts.
    pub fn wait_for<T>(
        &mut self,
        ms: u64,
        mut pick: impl FnMut(&MavMessage) -> Option<T>,
    ) -> Result<Option<T>> {
        let until = self.now_ms() + ms;
        while let Some((_, m)) = self.next(until)? {
            if let Some(v) = pick(&m) {
                return Ok(Some(v));
            }
        }
        Ok(None)
    }

    /// The texts since `t_ms`, less PX4's health reports ("Preflight: GPS
    /// Vertical Pos Drift too high"): its commander sends one whenever a
    /// health check changes state, on its own schedule (SIH's GPS drift
    /// estimate crosses its threshold now and then under load), so one in a
    /// command's window says nothing about the command. Refusals ("Arming
    /// denied: ...", "Preflight Fail: ...") are kept.
    pub fn texts_since(&self, t_ms: u64) -> Vec<String> {
        self.texts
            .iter()
            .filter(|(t, _)| *t >= t_ms)
            .filter(|(_, s)| !(self.profile == Profile::Px4Quad && s.starts_with("Preflight: ")))
            .map(|(_, s)| s.clone())
            .collect()
    }

    /// The custom_mode and armed flag of the newest HEARTBEAT.
    pub fn mode(&self) -> Option<(u32, bool)> {
        self.heartbeat.as_ref().map(|h| {
            (
                h.custom_mode,
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            )
        })
    }

    /// Waits for the next HEARTBEAT and returns its custom_mode and armed flag.
    pub fn fresh_mode(&mut self) -> Result<Option<(u32, bool)>> {
        self.wait_for(3000, |m| match m {
            MavMessage::HEARTBEAT(h) => Some((
                h.custom_mode,
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            )),
            _ => None,
        })
    }

    /// COMMAND_LONG; waits up to 3 s for its ACK (resending once after 1.5 s), then 300 ms more
    /// for the STATUSTEXTs that explain it.
    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> Result<CommandOutcome> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: self.sysid,
            target_component: TARGET_COMPONENT,
            confirmation: 0,
        });
        self.command_msg(command, msg)
    }

    /// The same as [`Self::command`] in COMMAND_INT form (x/y in degE7).
    pub fn command_int(
        &mut self,
        command: MavCmd,
        frame: MavFrame,
        p: [f32; 4],
        x: i32,
        y: i32,
        z: f32,
    ) -> Result<CommandOutcome> {
        let msg = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            x,
            y,
            z,
            command,
            target_system: self.sysid,
            target_component: TARGET_COMPONENT,
            frame,
            current: 0,
            autocontinue: 0,
        });
        self.command_msg(command, msg)
    }

    fn command_msg(&mut self, command: MavCmd, msg: MavMessage) -> Result<CommandOutcome> {
        let start = self.now_ms();
        self.send(msg.clone())?;
        let mut resent = false;
        let mut result = None;
        let mut also = Vec::new();
        let mut until = start + 3000;
        while let Some((t, m)) = self.next(until)? {
            match &m {
                MavMessage::COMMAND_ACK(a)
                    if a.command == command && a.result != MavResult::MAV_RESULT_IN_PROGRESS =>
                {
                    if result.is_none() {
                        result = Some(a.result);
                        until = t + 300;
                    }
                }
                MavMessage::STATUSTEXT(_) | MavMessage::HEARTBEAT(_) => {}
                other => {
                    if result.is_none() || t <= until {
                        also.push(other.clone());
                    }
                }
            }
            if result.is_none() && !resent && t >= start + 1500 {
                resent = true;
                self.send(msg.clone())?;
            }
        }
        Ok(CommandOutcome {
            result,
            texts: self.texts_since(start),
            also,
        })
    }

    /// MAV_CMD_DO_SET_MODE for a custom mode in this autopilot's encoding.
    pub fn set_mode(&mut self, custom_mode: u32) -> Result<CommandOutcome> {
        let p = if self.profile == Profile::Px4Quad {
            [
                1.0,
                ((custom_mode >> 16) & 0xff) as f32,
                ((custom_mode >> 24) & 0xff) as f32,
                0.,
                0.,
                0.,
                0.,
            ]
        } else {
            [1.0, custom_mode as f32, 0., 0., 0., 0., 0.]
        };
        self.command(MavCmd::MAV_CMD_DO_SET_MODE, p)
    }

    pub fn arm(&mut self, arm: bool) -> Result<CommandOutcome> {
        self.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [f32::from(u8::from(arm)), 0., 0., 0., 0., 0., 0.],
        )
    }

    pub fn set_interval(&mut self, message_id: u32, interval_us: f32) -> Result<CommandOutcome> {
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [message_id as f32, interval_us, 0., 0., 0., 0., 0.],
        )
    }

    pub fn set_param(&mut self, name: &str, value: f32) -> Result<Option<f32>> {
        self.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.sysid,
            target_component: TARGET_COMPONENT,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }))?;
        let name = name.to_string();
        self.wait_for(3000, |m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().ok() == Some(name.as_str()) => {
                Some(p.param_value)
            }
            _ => None,
        })
    }

    // ----- mission protocol client -----

    pub fn send_count(&mut self, kind: MavMissionType, count: u16) -> Result<()> {
        self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count,
            target_system: self.sysid,
            target_component: TARGET_COMPONENT,
            mission_type: kind,
            opaque_id: 0,
        }))
    }

    pub fn send_item(&mut self, item: &Item, encoding: ItemEncoding) -> Result<()> {
        let mut it = item.clone();
        it.target_system = self.sysid;
        it.target_component = TARGET_COMPONENT;
        match encoding {
            ItemEncoding::Int => self.send(MavMessage::MISSION_ITEM_INT(it)),
            ItemEncoding::Float => self.send(MavMessage::MISSION_ITEM(to_float(&it))),
        }
    }

    pub fn send_ack(&mut self, kind: MavMissionType) -> Result<()> {
        self.send(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.sysid,
            target_component: TARGET_COMPONENT,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: kind,
            opaque_id: 0,
        }))
    }

    /// Uploads `items` answering every request promptly, until the vehicle's MISSION_ACK or 10 s
    /// of silence.
    pub fn upload(
        &mut self,
        kind: MavMissionType,
        items: &[Item],
        encoding: ItemEncoding,
    ) -> Result<UploadOutcome> {
        let mut out = UploadOutcome::default();
        self.send_count(kind, items.len() as u16)?;
        let mut until = self.now_ms() + 10_000;
        while let Some((t, m)) = self.next(until)? {
            let (seq, name) = match &m {
                MavMessage::MISSION_REQUEST(r) if r.mission_type == kind => {
                    (r.seq, "MISSION_REQUEST")
                }
                MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == kind => {
                    (r.seq, "MISSION_REQUEST_INT")
                }
                MavMessage::MISSION_ACK(a) if a.mission_type == kind => {
                    out.ack = Some(a.mavtype);
                    break;
                }
                _ => continue,
            };
            if !out.request_kinds.contains(&name) {
                out.request_kinds.push(name);
            }
            out.requested.push(seq);
            until = t + 10_000;
            if let Some(it) = items.get(usize::from(seq)) {
                let mut it = it.clone();
                it.seq = seq;
                it.mission_type = kind;
                self.send_item(&it, encoding)?;
            }
        }
        Ok(out)
    }

    /// MISSION_REQUEST_LIST: the count the vehicle reports, or the ACK it answers with instead.
    pub fn request_count(
        &mut self,
        kind: MavMissionType,
    ) -> Result<std::result::Result<u16, Option<MavMissionResult>>> {
        for _ in 0..3 {
            self.send(MavMessage::MISSION_REQUEST_LIST(
                MISSION_REQUEST_LIST_DATA {
                    target_system: self.sysid,
                    target_component: TARGET_COMPONENT,
                    mission_type: kind,
                },
            ))?;
            let got = self.wait_for(2000, |m| match m {
                MavMessage::MISSION_COUNT(c) if c.mission_type == kind => Some(Ok(c.count)),
                MavMessage::MISSION_ACK(a) if a.mission_type == kind => Some(Err(Some(a.mavtype))),
                _ => None,
            })?;
            if let Some(g) = got {
                return Ok(g);
            }
        }
        Ok(Err(None))
    }

    /// The stored count, ending the download at once with a MISSION_ACK (PX4 otherwise stays busy
    /// sending the list until its 5 s protocol timeout).
    pub fn stored_count(
        &mut self,
        kind: MavMissionType,
    ) -> Result<std::result::Result<u16, Option<MavMissionResult>>> {
        let got = self.request_count(kind)?;
        if got.is_ok() {
            self.send_ack(kind)?;
        }
        Ok(got)
    }

    /// One item by MISSION_REQUEST_INT (`int`) or MISSION_REQUEST; what came back.
    pub fn request_item(
        &mut self,
        kind: MavMissionType,
        seq: u16,
        int: bool,
    ) -> Result<Option<MavMessage>> {
        for _ in 0..3 {
            if int {
                self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: self.sysid,
                    target_component: TARGET_COMPONENT,
                    mission_type: kind,
                }))?;
            } else {
                self.send(MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                    seq,
                    target_system: self.sysid,
                    target_component: TARGET_COMPONENT,
                    mission_type: kind,
                }))?;
            }
            let got = self.wait_for(2000, |m| match m {
                MavMessage::MISSION_ITEM_INT(i) if i.mission_type == kind && i.seq == seq => {
                    Some(m.clone())
                }
                MavMessage::MISSION_ITEM(i) if i.mission_type == kind && i.seq == seq => {
                    Some(m.clone())
                }
                MavMessage::MISSION_ACK(a) if a.mission_type == kind => Some(m.clone()),
                _ => None,
            })?;
            if got.is_some() {
                return Ok(got);
            }
        }
        Ok(None)
    }

    /// Downloads a whole list with MISSION_REQUEST_INT. `Err` holds why it could not.
    pub fn download(
        &mut self,
        kind: MavMissionType,
    ) -> Result<std::result::Result<Vec<Item>, String>> {
        let count = match self.request_count(kind)? {
            Ok(c) => c,
            Err(ack) => return Ok(Err(format!("no MISSION_COUNT (ack {ack:?})"))),
        };
        let mut items = Vec::with_capacity(usize::from(count));
        for seq in 0..count {
            match self.request_item(kind, seq, true)? {
                Some(MavMessage::MISSION_ITEM_INT(i)) => items.push(i),
                other => {
                    return Ok(Err(format!("item {seq}: {:?}", other.map(|m| name(&m)))));
                }
            }
        }
        self.send_ack(kind)?;
        Ok(Ok(items))
    }

    pub fn clear_all(&mut self, kind: MavMissionType) -> Result<Option<MavMissionResult>> {
        self.send(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.sysid,
            target_component: TARGET_COMPONENT,
            mission_type: kind,
        }))?;
        self.wait_for(3000, |m| match m {
            MavMessage::MISSION_ACK(a)
                if a.mission_type == kind || kind == MavMissionType::MAV_MISSION_TYPE_ALL =>
            {
                Some(a.mavtype)
            }
            _ => None,
        })
    }
}

pub fn name(m: &MavMessage) -> &'static str {
    use mavlink::Message;
    m.message_name()
}

fn is_global(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// The float form of an item, as a ground station without MISSION_ITEM_INT would send it.
pub fn to_float(it: &Item) -> MISSION_ITEM_DATA {
    let (x, y) = if is_global(it.frame) {
        (
            (f64::from(it.x) / 1e7) as f32,
            (f64::from(it.y) / 1e7) as f32,
        )
    } else {
        (it.x as f32, it.y as f32)
    };
    MISSION_ITEM_DATA {
        param1: it.param1,
        param2: it.param2,
        param3: it.param3,
        param4: it.param4,
        x,
        y,
        z: it.z,
        seq: it.seq,
        command: it.command,
        target_system: it.target_system,
        target_component: it.target_component,
        frame: it.frame,
        current: it.current,
        autocontinue: it.autocontinue,
        mission_type: it.mission_type,
    }
}
