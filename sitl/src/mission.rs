//! The mission item protocol server (MAVLink "mission microservice") for the
//! mission, fence and rally lists, with ArduPilot's and PX4's observable quirks:
//! which request message they send, how they time out, what seq 0 means and
//! which MISSION_ACK code answers each mistake. Pure: time is passed in.

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA, MavCmd, MavFrame, MavMessage, MavMissionResult,
    MavMissionType,
};

use crate::geo::{GeoPoint, deg_to_e7};
use crate::scenario::RejectStage;

pub type Item = MISSION_ITEM_INT_DATA;

/// Resend the current request after this long without an answer (ArduPilot: 1 s + slowdown).
pub const REQUEST_RESEND_MS: u64 = 1000;
/// Give up an upload after this long without an item (ArduPilot `upload_timeout_ms`).
pub const UPLOAD_TIMEOUT_MS: u64 = 8000;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flavor {
    ArduPilot,
    Px4,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ListKind {
    Mission = 0,
    Fence = 1,
    Rally = 2,
}

impl ListKind {
    pub fn from_wire(t: MavMissionType) -> Option<Self> {
        match t {
            MavMissionType::MAV_MISSION_TYPE_MISSION => Some(ListKind::Mission),
            MavMissionType::MAV_MISSION_TYPE_FENCE => Some(ListKind::Fence),
            MavMissionType::MAV_MISSION_TYPE_RALLY => Some(ListKind::Rally),
            _ => None,
        }
    }
    pub fn wire(self) -> MavMissionType {
        match self {
            ListKind::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
            ListKind::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
            ListKind::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
        }
    }
    fn capacity(self) -> usize {
        match self {
            ListKind::Mission => 724,
            ListKind::Fence => 200,
            ListKind::Rally => 100,
        }
    }
}

/// What the vehicle learned from a finished transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionEvent {
    /// A complete upload was accepted; `count` is the number of items on the wire.
    Uploaded { kind: ListKind, count: u16 },
    /// A list was cleared (MISSION_CLEAR_ALL or count 0).
    Cleared { kind: ListKind },
}

/// Facts about the vehicle the protocol needs.
#[derive(Debug, Clone, Copy)]
pub struct Ctx {
    pub now_ms: u64,
    pub home: GeoPoint,
    /// ArduPilot refuses MISSION_CLEAR_ALL while a mission is running in AUTO.
    pub mission_running: bool,
}

#[derive(Debug, Clone)]
struct Upload {
    count: u16,
    next_seq: u16,
    staged: Vec<Item>,
    backup: Vec<Item>,
    peer: MavHeader,
    last_rx_ms: u64,
    last_request_ms: u64,
    px4_got_int: bool,
    inject: Option<MavMissionResult>,
}

#[derive(Debug, Clone)]
pub struct MissionServer {
    flavor: Flavor,
    /// Mission list. On ArduPilot index 0 is the home slot.
    pub mission: Vec<Item>,
    pub fence: Vec<Item>,
    pub rally: Vec<Item>,
    uploads: [Option<Upload>; 3],
}

fn is_global_frame(f: MavFrame) -> bool {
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

/// Mission commands ArduPilot's AP_Mission can store (anything else is MAV_MISSION_UNSUPPORTED).
fn mission_command_supported(cmd: u32) -> bool {
    matches!(
        cmd,
        16..=22
            | 30
            | 31
            | 82..=85
            | 92..=94
            | 112..=115
            | 176..=184
            | 186
            | 189
            | 191
            | 194..=223
            | 2000
            | 2500
            | 2501
            | 3000
            | 42600
            | 42602..=42603
    )
}

fn nav_with_location(cmd: u32) -> bool {
    matches!(cmd, 16..=19 | 21 | 22 | 31 | 82 | 84 | 85)
}

fn validate_item(kind: ListKind, item: &Item) -> MavMissionResult {
    let cmd = item.command as u32;
    let ok = match kind {
        ListKind::Mission => mission_command_supported(cmd),
        ListKind::Fence => (5000..=5004).contains(&cmd),
        ListKind::Rally => cmd == 5100,
    };
    if !ok {
        return MavMissionResult::MAV_MISSION_UNSUPPORTED;
    }
    let needs_location = match kind {
        ListKind::Mission => nav_with_location(cmd),
        ListKind::Fence | ListKind::Rally => true,
    };
    if needs_location && !is_global_frame(item.frame) {
        return MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME;
    }
    MavMissionResult::MAV_MISSION_ACCEPTED
}

/// Checks that every polygon vertex run has exactly `param1` vertices (ArduPilot: MAV_MISSION_ERROR).
pub fn validate_fence(items: &[Item]) -> Result<(), String> {
    let mut i = 0;
    while i < items.len() {
        let cmd = items[i].command;
        if matches!(
            cmd,
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        ) {
            let n = items[i].param1 as usize;
            if n < 3 {
                return Err(format!("fence item {i}: polygon with {n} vertices"));
            }
            for j in 0..n {
                match items.get(i + j) {
                    Some(v) if v.command == cmd && v.param1 as usize == n => {}
                    _ => {
                        return Err(format!(
                            "fence item {}: polygon starting at {i} declares {n} vertices",
                            i + j
                        ));
                    }
                }
            }
            i += n;
        } else {
            i += 1;
        }
    }
    Ok(())
}

/// Converts a float MISSION_ITEM to the int form used internally.
pub fn item_from_float(m: &MISSION_ITEM_DATA) -> Item {
    let (x, y) = if is_global_frame(m.frame) {
        (deg_to_e7(f64::from(m.x)), deg_to_e7(f64::from(m.y)))
    } else {
        (m.x as i32, m.y as i32)
    };
    Item {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x,
        y,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

fn item_to_float(m: &Item) -> MISSION_ITEM_DATA {
    let (x, y) = if is_global_frame(m.frame) {
        ((f64::from(m.x) / 1e7) as f32, (f64::from(m.y) / 1e7) as f32)
    } else {
        (m.x as f32, m.y as f32)
    };
    MISSION_ITEM_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x,
        y,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

impl MissionServer {
    pub fn new(flavor: Flavor) -> Self {
        MissionServer {
            flavor,
            mission: Vec::new(),
            fence: Vec::new(),
            rally: Vec::new(),
            uploads: [None, None, None],
        }
    }

    pub fn list(&self, kind: ListKind) -> &[Item] {
        match kind {
            ListKind::Mission => &self.mission,
            ListKind::Fence => &self.fence,
            ListKind::Rally => &self.rally,
        }
    }

    fn list_mut(&mut self, kind: ListKind) -> &mut Vec<Item> {
        match kind {
            ListKind::Mission => &mut self.mission,
            ListKind::Fence => &mut self.fence,
            ListKind::Rally => &mut self.rally,
        }
    }

    pub fn receiving(&self, kind: ListKind) -> bool {
        self.uploads[kind as usize].is_some()
    }

    /// Items counted on the wire: ArduPilot's mission list always has its home slot.
    pub fn wire_count(&self, kind: ListKind) -> u16 {
        let n = self.list(kind).len();
        let n = if kind == ListKind::Mission && self.flavor == Flavor::ArduPilot {
            n.max(1)
        } else {
            n
        };
        n as u16
    }

    fn ack(peer: MavHeader, kind: ListKind, result: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: peer.system_id as u8,
            target_component: peer.component_id,
            mavtype: result,
            mission_type: kind.wire(),
            ..Default::default()
        })
    }

    fn request(&self, up: &Upload, kind: ListKind) -> MavMessage {
        let target_system = up.peer.system_id as u8;
        let target_component = up.peer.component_id;
        if self.flavor == Flavor::Px4 && up.px4_got_int {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: up.next_seq,
                target_system,
                target_component,
                mission_type: kind.wire(),
            })
        } else {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq: up.next_seq,
                target_system,
                target_component,
                mission_type: kind.wire(),
            })
        }
    }

    /// MISSION_COUNT: start (or restart) an upload.
    pub fn on_count(
        &mut self,
        peer: MavHeader,
        m: &MISSION_COUNT_DATA,
        ctx: &Ctx,
        inject: Option<(MavMissionResult, RejectStage)>,
        out: &mut Vec<MavMessage>,
    ) -> Option<MissionEvent> {
        let Some(kind) = ListKind::from_wire(m.mission_type) else {
            out.push(Self::ack(
                peer,
                ListKind::Mission,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            ));
            return None;
        };
        if let Some(up) = &self.uploads[kind as usize]
            && (up.peer.system_id != peer.system_id || up.peer.component_id != peer.component_id)
        {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_DENIED));
            return None;
        }
        if let Some((code, RejectStage::Count)) = inject {
            out.push(Self::ack(peer, kind, code));
            return None;
        }
        if usize::from(m.count) > kind.capacity() {
            out.push(Self::ack(
                peer,
                kind,
                MavMissionResult::MAV_MISSION_NO_SPACE,
            ));
            return None;
        }
        let backup = self.list(kind).to_vec();
        if m.count == 0 {
            self.uploads[kind as usize] = None;
            if let Some((code, _)) = inject {
                out.push(Self::ack(peer, kind, code));
                return None;
            }
            self.list_mut(kind).clear();
            out.push(Self::ack(
                peer,
                kind,
                MavMissionResult::MAV_MISSION_ACCEPTED,
            ));
            return Some(MissionEvent::Cleared { kind });
        }
        // ArduPilot truncates the stored mission at once and overwrites it item by item.
        let progressive = self.flavor == Flavor::ArduPilot && kind != ListKind::Fence;
        if progressive {
            self.list_mut(kind).truncate(usize::from(m.count));
        }
        let up = Upload {
            count: m.count,
            next_seq: 0,
            staged: Vec::with_capacity(usize::from(m.count)),
            backup,
            peer,
            last_rx_ms: ctx.now_ms,
            last_request_ms: ctx.now_ms,
            px4_got_int: false,
            inject: inject.map(|(c, _)| c),
        };
        out.push(self.request(&up, kind));
        self.uploads[kind as usize] = Some(up);
        None
    }

    /// MISSION_ITEM_INT (or a converted MISSION_ITEM) during an upload.
    pub fn on_item(
        &mut self,
        peer: MavHeader,
        item: &Item,
        was_int: bool,
        ctx: &Ctx,
        out: &mut Vec<MavMessage>,
    ) -> Option<MissionEvent> {
        let kind = ListKind::from_wire(item.mission_type)?;
        let flavor = self.flavor;
        let progressive = flavor == Flavor::ArduPilot && kind != ListKind::Fence;
        let up = self.uploads[kind as usize].as_mut()?;
        if item.seq != up.next_seq {
            out.push(Self::ack(
                peer,
                kind,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
            ));
            return None;
        }
        if peer.system_id != up.peer.system_id || peer.component_id != up.peer.component_id {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_DENIED));
            return None;
        }
        let verdict = validate_item(kind, item);
        if verdict != MavMissionResult::MAV_MISSION_ACCEPTED {
            out.push(Self::ack(peer, kind, verdict));
            self.uploads[kind as usize] = None;
            return None;
        }
        if was_int {
            up.px4_got_int = true;
        }
        up.last_rx_ms = ctx.now_ms;
        let mut stored = item.clone();
        stored.current = 0;
        up.staged.push(stored.clone());
        up.next_seq += 1;
        let done = up.next_seq >= up.count;
        if progressive {
            let seq = usize::from(item.seq);
            let list = self.list_mut(kind);
            if seq < list.len() {
                list[seq] = stored;
            } else {
                list.push(stored);
            }
        }
        if !done {
            let up = self.uploads[kind as usize].as_ref()?;
            let req = self.request(up, kind);
            if let Some(up) = self.uploads[kind as usize].as_mut() {
                up.last_request_ms = ctx.now_ms;
            }
            out.push(req);
            return None;
        }
        let up = self.uploads[kind as usize].take()?;
        if let Some(code) = up.inject {
            *self.list_mut(kind) = up.backup;
            out.push(Self::ack(peer, kind, code));
            return None;
        }
        if kind == ListKind::Fence
            && let Err(_reason) = validate_fence(&up.staged)
        {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_ERROR));
            return None;
        }
        *self.list_mut(kind) = up.staged;
        out.push(Self::ack(
            peer,
            kind,
            MavMissionResult::MAV_MISSION_ACCEPTED,
        ));
        Some(MissionEvent::Uploaded {
            kind,
            count: up.count,
        })
    }

    /// Resends requests and times uploads out. Call every step.
    pub fn update(&mut self, ctx: &Ctx, out: &mut Vec<MavMessage>) {
        for kind in [ListKind::Mission, ListKind::Fence, ListKind::Rally] {
            let Some(up) = self.uploads[kind as usize].as_ref() else {
                continue;
            };
            if ctx.now_ms.saturating_sub(up.last_rx_ms) > UPLOAD_TIMEOUT_MS {
                out.push(Self::ack(
                    up.peer,
                    kind,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                ));
                self.uploads[kind as usize] = None;
            } else if ctx.now_ms.saturating_sub(up.last_request_ms) > REQUEST_RESEND_MS {
                out.push(self.request(up, kind));
                if let Some(up) = self.uploads[kind as usize].as_mut() {
                    up.last_request_ms = ctx.now_ms;
                }
            }
        }
    }

    /// MISSION_REQUEST_LIST: answer with the count.
    pub fn on_request_list(&self, peer: MavHeader, t: MavMissionType, out: &mut Vec<MavMessage>) {
        let Some(kind) = ListKind::from_wire(t) else {
            out.push(Self::ack(
                peer,
                ListKind::Mission,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            ));
            return;
        };
        if self.receiving(kind) {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_DENIED));
            return;
        }
        out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.wire_count(kind),
            target_system: peer.system_id as u8,
            target_component: peer.component_id,
            mission_type: kind.wire(),
            ..Default::default()
        }));
    }

    /// The stored item at `seq` as it downloads (ArduPilot: seq 0 is the real home).
    pub fn download_item(&self, kind: ListKind, seq: u16, home: &GeoPoint) -> Option<Item> {
        if kind == ListKind::Mission && self.flavor == Flavor::ArduPilot && seq == 0 {
            return Some(Item {
                x: deg_to_e7(home.lat_deg),
                y: deg_to_e7(home.lon_deg),
                z: home.alt_amsl_m as f32,
                seq: 0,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: MavFrame::MAV_FRAME_GLOBAL,
                autocontinue: 1,
                mission_type: kind.wire(),
                ..Default::default()
            });
        }
        self.list(kind).get(usize::from(seq)).cloned()
    }

    /// MISSION_REQUEST_INT / MISSION_REQUEST during a download.
    pub fn on_request_item(
        &self,
        peer: MavHeader,
        t: MavMissionType,
        seq: u16,
        want_int: bool,
        ctx: &Ctx,
        out: &mut Vec<MavMessage>,
    ) {
        let Some(kind) = ListKind::from_wire(t) else {
            out.push(Self::ack(
                peer,
                ListKind::Mission,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            ));
            return;
        };
        if self.receiving(kind) {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_DENIED));
            return;
        }
        let Some(mut item) = self.download_item(kind, seq, &ctx.home) else {
            out.push(Self::ack(
                peer,
                kind,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
            ));
            return;
        };
        item.seq = seq;
        item.target_system = peer.system_id as u8;
        item.target_component = peer.component_id;
        item.mission_type = kind.wire();
        if want_int {
            out.push(MavMessage::MISSION_ITEM_INT(item));
        } else {
            out.push(MavMessage::MISSION_ITEM(item_to_float(&item)));
        }
    }

    /// MISSION_CLEAR_ALL.
    pub fn on_clear_all(
        &mut self,
        peer: MavHeader,
        t: MavMissionType,
        ctx: &Ctx,
        out: &mut Vec<MavMessage>,
    ) -> Vec<MissionEvent> {
        let kinds: Vec<ListKind> = match t {
            MavMissionType::MAV_MISSION_TYPE_ALL => {
                vec![ListKind::Mission, ListKind::Fence, ListKind::Rally]
            }
            other => match ListKind::from_wire(other) {
                Some(k) => vec![k],
                None => return Vec::new(),
            },
        };
        let mut events = Vec::new();
        let ack_kind = kinds[0];
        let mut ok = true;
        for kind in kinds {
            let refused = self.receiving(kind)
                || (kind == ListKind::Mission
                    && ctx.mission_running
                    && self.flavor == Flavor::ArduPilot);
            if refused {
                ok = false;
                continue;
            }
            self.list_mut(kind).clear();
            events.push(MissionEvent::Cleared { kind });
        }
        let code = if ok {
            MavMissionResult::MAV_MISSION_ACCEPTED
        } else {
            MavMissionResult::MAV_MISSION_ERROR
        };
        out.push(Self::ack(peer, ack_kind, code));
        events
    }
}
