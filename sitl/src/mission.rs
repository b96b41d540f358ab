//! The mission item protocol server (MAVLink "mission microservice") for the mission, fence and
//! rally lists, the way each autopilot runs it: ArduPilot (`MissionItemProtocol`) asks with
//! MISSION_REQUEST, resends after 1 s, gives up after 8 s with OPERATION_CANCELLED, answers a
//! wrong seq with INVALID_SEQUENCE and overwrites its stored list as items arrive; PX4
//! (`MavlinkMissionManager`) asks in whatever form the peer last used, resends every 250 ms,
//! gives up after 5 s with only a STATUSTEXT, ignores a wrong seq, keeps the old list until an
//! upload completes, and runs one transfer at a time, downloads included. What is stored of each
//! item is [`crate::storage`]'s business. Pure: time is passed in.

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA, MavCmd, MavMessage, MavMissionResult,
    MavMissionType, MavSeverity, STATUSTEXT_DATA,
};

use crate::config::Profile;
use crate::geo::{GeoPoint, deg_to_e7};
use crate::scenario::RejectStage;
use crate::storage;
pub use crate::storage::ListKind;

pub type Item = MISSION_ITEM_INT_DATA;

/// ArduPilot: resend the current request after this long without an answer.
pub const AP_REQUEST_RESEND_MS: u64 = 1000;
/// ArduPilot: give an upload up after this long without an item (`upload_timeout_ms`).
pub const AP_UPLOAD_TIMEOUT_MS: u64 = 8000;
/// PX4: `MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT`.
pub const PX4_REQUEST_RESEND_MS: u64 = 250;
/// PX4: `MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT`, for uploads and downloads alike.
pub const PX4_PROTOCOL_TIMEOUT_MS: u64 = 5000;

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

/// An uploaded item in either encoding.
#[derive(Debug, Clone, Copy)]
pub enum ItemMsg<'a> {
    Int(&'a Item),
    Float(&'a MISSION_ITEM_DATA),
}

impl ItemMsg<'_> {
    fn seq(&self) -> u16 {
        match self {
            ItemMsg::Int(i) => i.seq,
            ItemMsg::Float(i) => i.seq,
        }
    }
    fn mission_type(&self) -> MavMissionType {
        match self {
            ItemMsg::Int(i) => i.mission_type,
            ItemMsg::Float(i) => i.mission_type,
        }
    }
}

#[derive(Debug, Clone)]
struct Upload {
    kind: ListKind,
    count: u16,
    next_seq: u16,
    staged: Vec<Item>,
    backup: Vec<Item>,
    peer: MavHeader,
    last_rx_ms: u64,
    last_request_ms: u64,
    inject: Option<MavMissionResult>,
    /// Scenario: the seqs to ask for, in this order (empty: 0, 1, 2, …), and how many were
    /// received; `slots` holds the items by seq meanwhile.
    order: Vec<u16>,
    asked: usize,
    slots: Vec<Option<Item>>,
}

impl Upload {
    /// The seq asked for now.
    fn expected(&self) -> u16 {
        if self.order.is_empty() {
            self.next_seq
        } else {
            self.order[self.asked.min(self.order.len() - 1)]
        }
    }
}

/// PX4's SENDLIST state: a download in progress.
#[derive(Debug, Clone, Copy)]
struct Download {
    kind: ListKind,
    peer: MavHeader,
    next_seq: u16,
    count: u16,
    last_rx_ms: u64,
}

#[derive(Debug, Clone)]
pub struct MissionServer {
    profile: Profile,
    /// Mission list. On ArduPilot index 0 is the home slot.
    pub mission: Vec<Item>,
    pub fence: Vec<Item>,
    pub rally: Vec<Item>,
    uploads: [Option<Upload>; 3],
    download: Option<Download>,
    /// PX4: whether the peer speaks MISSION_ITEM_INT (follows the last item or request it sent).
    int_mode: bool,
    /// PX4: the last completed upload, so a repeated final item gets its ACK again.
    last_completed: Option<(ListKind, u16)>,
    /// Scenario: the order to ask for items in, per list and item count.
    request_orders: Vec<(ListKind, Vec<u16>)>,
}

fn same_peer(a: &MavHeader, b: &MavHeader) -> bool {
    a.system_id == b.system_id && a.component_id == b.component_id
}

fn text(severity: MavSeverity, s: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: s.into(),
        ..Default::default()
    })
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

impl MissionServer {
    pub fn new(profile: Profile) -> Self {
        MissionServer {
            profile,
            mission: Vec::new(),
            fence: Vec::new(),
            rally: Vec::new(),
            uploads: [None, None, None],
            download: None,
            int_mode: true,
            last_completed: None,
            request_orders: Vec::new(),
        }
    }

    /// Uploads of `kind` with `max(order) + 1` items ask for them in `order` (see
    /// [`crate::scenario::MissionRequestOrder`]).
    pub fn set_request_order(&mut self, kind: ListKind, order: Vec<u16>) {
        self.request_orders.push((kind, order));
    }

    fn px4(&self) -> bool {
        self.profile == Profile::Px4Quad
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

    fn any_upload(&self) -> Option<&Upload> {
        self.uploads.iter().flatten().next()
    }

    /// Items counted on the wire. ArduPlane writes its home back into slot 0 whenever it updates
    /// home (so a cleared plane mission still counts 1); ArduCopter's cleared list counts 0.
    pub fn wire_count(&self, kind: ListKind) -> u16 {
        let n = self.list(kind).len();
        let n = if kind == ListKind::Mission && self.profile == Profile::ArduPlane {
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

    fn request(&self, up: &Upload) -> MavMessage {
        let target_system = up.peer.system_id as u8;
        let target_component = up.peer.component_id;
        if self.px4() && self.int_mode {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: up.expected(),
                target_system,
                target_component,
                mission_type: up.kind.wire(),
            })
        } else {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq: up.expected(),
                target_system,
                target_component,
                mission_type: up.kind.wire(),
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
        if self.px4() {
            if let Some(d) = self.download {
                out.push(text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "WPM: IGN MISSION_COUNT: Busy",
                ));
                out.push(Self::ack(d.peer, kind, MavMissionResult::MAV_MISSION_ERROR));
                return None;
            }
            if let Some(up) = self.any_upload().cloned() {
                if up.next_seq == 0 && up.kind == kind {
                    // Our request was lost, says PX4: ask again.
                    out.push(self.request(&up));
                    if let Some(u) = self.uploads[kind as usize].as_mut() {
                        u.last_rx_ms = ctx.now_ms;
                        u.last_request_ms = ctx.now_ms;
                    }
                } else {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "WPM: REJ. CMD: Busy",
                    ));
                    out.push(Self::ack(
                        up.peer,
                        kind,
                        MavMissionResult::MAV_MISSION_ERROR,
                    ));
                }
                return None;
            }
        } else if let Some(up) = &self.uploads[kind as usize]
            && !same_peer(&up.peer, &peer)
        {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_DENIED));
            return None;
        }
        if let Some((code, RejectStage::Count)) = inject {
            out.push(Self::ack(peer, kind, code));
            return None;
        }
        if usize::from(m.count) > kind.capacity(self.profile) {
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
        if self.progressive(kind) {
            self.list_mut(kind).truncate(usize::from(m.count));
        }
        let order = self
            .request_orders
            .iter()
            .find(|(k, o)| *k == kind && o.iter().max().map(|s| s + 1) == Some(m.count))
            .map(|(_, o)| o.clone())
            .unwrap_or_default();
        let up = Upload {
            slots: if order.is_empty() {
                Vec::new()
            } else {
                vec![None; usize::from(m.count)]
            },
            order,
            asked: 0,
            kind,
            count: m.count,
            next_seq: 0,
            staged: Vec::with_capacity(usize::from(m.count)),
            backup,
            peer,
            last_rx_ms: ctx.now_ms,
            last_request_ms: ctx.now_ms,
            inject: inject.map(|(c, _)| c),
        };
        out.push(self.request(&up));
        self.uploads[kind as usize] = Some(up);
        None
    }

    fn progressive(&self, kind: ListKind) -> bool {
        !self.px4() && kind != ListKind::Fence
    }

    /// MISSION_ITEM_INT or MISSION_ITEM during an upload.
    pub fn on_item(
        &mut self,
        peer: MavHeader,
        msg: ItemMsg,
        ctx: &Ctx,
        out: &mut Vec<MavMessage>,
    ) -> Option<MissionEvent> {
        let kind = ListKind::from_wire(msg.mission_type())?;
        if self.px4() {
            self.int_mode = matches!(msg, ItemMsg::Int(_));
            if self.download.is_some() {
                out.push(text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "IGN MISSION_ITEM: Busy",
                ));
                out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_ERROR));
                return None;
            }
            if let Some(up) = self.any_upload()
                && up.kind != kind
            {
                out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_ERROR));
                return None;
            }
        }
        let Some(up) = self.uploads[kind as usize].as_mut() else {
            if self.px4() {
                if self.last_completed == Some((kind, msg.seq() + 1)) {
                    out.push(Self::ack(
                        peer,
                        kind,
                        MavMissionResult::MAV_MISSION_ACCEPTED,
                    ));
                } else {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "IGN MISSION_ITEM: No transfer",
                    ));
                    out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_ERROR));
                }
            }
            return None;
        };
        if msg.seq() != up.expected() {
            if self.profile == Profile::Px4Quad {
                // Not the item PX4 asked for: ignored, the request timer asks again.
                up.last_rx_ms = ctx.now_ms;
            } else {
                out.push(Self::ack(
                    peer,
                    kind,
                    MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                ));
            }
            return None;
        }
        if !same_peer(&peer, &up.peer) {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_DENIED));
            return None;
        }
        let converted = match msg {
            ItemMsg::Int(i) => Ok(i.clone()),
            ItemMsg::Float(f) => storage::from_float(self.profile, f),
        };
        let stored = converted.and_then(|i| storage::accept(self.profile, kind, &i, self.int_mode));
        let stored = match stored {
            Ok(s) => s,
            Err(code) => {
                if self.px4() {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "IGN MISSION_ITEM: Invalid item",
                    ));
                }
                out.push(Self::ack(peer, kind, code));
                self.uploads[kind as usize] = None;
                return None;
            }
        };
        let up = self.uploads[kind as usize].as_mut()?;
        up.last_rx_ms = ctx.now_ms;
        let seq = usize::from(msg.seq());
        let done = if up.order.is_empty() {
            up.staged.push(stored.clone());
            up.next_seq += 1;
            up.next_seq >= up.count
        } else {
            if up.slots[seq].is_none() {
                up.next_seq += 1;
            }
            up.slots[seq] = Some(stored.clone());
            up.asked += 1;
            if up.asked >= up.order.len() {
                up.staged = up.slots.iter().flatten().cloned().collect();
                true
            } else {
                false
            }
        };
        if self.progressive(kind) {
            let list = self.list_mut(kind);
            if seq < list.len() {
                list[seq] = stored;
            } else if seq == list.len() {
                list.push(stored);
            }
        }
        if !done {
            let up = self.uploads[kind as usize].as_ref()?;
            let req = self.request(up);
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
        if !self.px4()
            && kind == ListKind::Fence
            && let Err(_reason) = validate_fence(&up.staged)
        {
            out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_ERROR));
            return None;
        }
        *self.list_mut(kind) = up.staged;
        self.last_completed = Some((kind, up.count));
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

    /// MISSION_ACK from the peer: PX4 ends a download with it, or cancels an upload.
    pub fn on_ack(&mut self, peer: MavHeader, m: &MISSION_ACK_DATA) {
        if !self.px4() {
            return;
        }
        let Some(kind) = ListKind::from_wire(m.mission_type) else {
            return;
        };
        if let Some(d) = self.download
            && same_peer(&d.peer, &peer)
            && d.kind == kind
        {
            self.download = None;
        }
        if let Some(up) = &self.uploads[kind as usize]
            && same_peer(&up.peer, &peer)
            && m.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
        {
            self.uploads[kind as usize] = None;
        }
    }

    /// Resends requests and times transfers out. Call every step.
    pub fn update(&mut self, ctx: &Ctx, out: &mut Vec<MavMessage>) {
        let (resend_ms, timeout_ms) = if self.px4() {
            (PX4_REQUEST_RESEND_MS, PX4_PROTOCOL_TIMEOUT_MS)
        } else {
            (AP_REQUEST_RESEND_MS, AP_UPLOAD_TIMEOUT_MS)
        };
        for kind in [ListKind::Mission, ListKind::Fence, ListKind::Rally] {
            let Some(up) = self.uploads[kind as usize].as_ref() else {
                continue;
            };
            if ctx.now_ms.saturating_sub(up.last_rx_ms) > timeout_ms {
                if self.px4() {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Operation timeout",
                    ));
                } else {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Mission upload timeout",
                    ));
                    out.push(Self::ack(
                        up.peer,
                        kind,
                        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                    ));
                }
                self.uploads[kind as usize] = None;
            } else if ctx.now_ms.saturating_sub(up.last_request_ms) >= resend_ms {
                out.push(self.request(up));
                if let Some(up) = self.uploads[kind as usize].as_mut() {
                    up.last_request_ms = ctx.now_ms;
                }
            }
        }
        if let Some(d) = self.download
            && ctx.now_ms.saturating_sub(d.last_rx_ms) > PX4_PROTOCOL_TIMEOUT_MS
        {
            out.push(text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Operation timeout",
            ));
            self.download = None;
        }
    }

    /// MISSION_REQUEST_LIST: answer with the count.
    pub fn on_request_list(
        &mut self,
        peer: MavHeader,
        t: MavMissionType,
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
        if self.px4() {
            if let Some(up) = self.any_upload().cloned() {
                if usize::from(up.next_seq) == self.list(kind).len() {
                    // PX4 takes a transfer whose seq equals the stored count as finished.
                    self.uploads = [None, None, None];
                } else {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Mission download request ignored, already active",
                    ));
                    return;
                }
            }
            if let Some(d) = self.download
                && d.kind != kind
            {
                out.push(text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Mission download request ignored, already active",
                ));
                return;
            }
            self.download = Some(Download {
                kind,
                peer,
                next_seq: 0,
                count: self.wire_count(kind),
                last_rx_ms: ctx.now_ms,
            });
        } else if self.receiving(kind) {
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
        if kind == ListKind::Mission && !self.px4() && seq == 0 {
            if usize::from(seq) >= usize::from(self.wire_count(kind)) {
                return None;
            }
            let mut h = storage::ap_home_item(
                deg_to_e7(home.lat_deg),
                deg_to_e7(home.lon_deg),
                home.alt_amsl_m,
            );
            h.mission_type = kind.wire();
            return Some(h);
        }
        self.list(kind).get(usize::from(seq)).cloned()
    }

    /// MISSION_REQUEST_INT / MISSION_REQUEST during a download.
    pub fn on_request_item(
        &mut self,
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
        if self.px4() {
            self.int_mode = want_int;
            let Some(mut d) = self.download else {
                if self.any_upload().is_some() {
                    out.push(text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "WPM: REJ. CMD: Busy",
                    ));
                }
                // Outside a download PX4 ignores requests silently.
                return;
            };
            if !same_peer(&d.peer, &peer) || d.kind != kind {
                return;
            }
            d.last_rx_ms = ctx.now_ms;
            if seq == d.next_seq && seq < d.count {
                d.next_seq += 1;
            } else if seq + 1 != d.next_seq || seq >= d.count {
                self.download = None;
                out.push(Self::ack(peer, kind, MavMissionResult::MAV_MISSION_ERROR));
                out.push(text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "WPM: REJ. CMD: Req. WP was unexpected",
                ));
                return;
            }
            self.download = Some(d);
        } else if self.receiving(kind) {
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
            out.push(MavMessage::MISSION_ITEM_INT(storage::download_int(
                self.profile,
                &item,
            )));
        } else {
            out.push(MavMessage::MISSION_ITEM(storage::download_float(
                self.profile,
                &item,
            )));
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
        if self.px4() && (self.download.is_some() || self.any_upload().is_some()) {
            out.push(text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "WPM: IGN CLEAR CMD: Busy",
            ));
            return Vec::new();
        }
        let mut events = Vec::new();
        let ack_kind = kinds[0];
        let mut ok = true;
        for kind in kinds {
            let refused = self.receiving(kind)
                || (kind == ListKind::Mission && ctx.mission_running && !self.px4());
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
