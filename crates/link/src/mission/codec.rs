//! The mission protocol (mission_type MISSION, FENCE, RALLY) as pure state
//! machines, and the translation between `PlanItem`s and MISSION_ITEM_INT.
//!
//! The protocol is a lossy request/response dance driven by the vehicle:
//! it asks for items by seq, in any order, possibly twice, and may answer
//! with a typed MISSION_ACK error. Writing it as `(message, now) -> step`
//! lets tests replay drops, duplicates and NACKs without a socket. The
//! autopilot quirks live here too: ArduPilot keeps HOME at seq 0 (added on
//! upload, stripped on download, offset on every index), PX4 does not; and
//! ArduPilot asks with MISSION_REQUEST only, so both request kinds are
//! answered with MISSION_ITEM_INT.

// MISSION_REQUEST, MISSION_ITEM and the *_INT frame names are deprecated in
// the dialect, but ArduPilot still sends and expects them.
#![allow(deprecated)]

use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MISSION_ACK_DATA, MISSION_CLEAR_ALL_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA, MavCmd, MavFrame, MavMessage,
    MavMissionResult, MavMissionType,
};
use mxd_core::mission::item::MissionItem;
use mxd_core::mission::model::{Fence, FenceKind, FenceShape};
use mxd_core::mission::plan::{PlanItem, SpeedKind};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_core::telemetry::AutopilotKind;
use mxd_core::time::MonoTime;
use thiserror::Error;

pub use crate::identity::Endpoints;

/// Which of the three lists on the autopilot.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum MissionKind {
    Mission,
    Fence,
    Rally,
}

impl MissionKind {
    pub fn wire(self) -> MavMissionType {
        match self {
            MissionKind::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
            MissionKind::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
            MissionKind::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
        }
    }

    pub fn index(self) -> usize {
        match self {
            MissionKind::Mission => 0,
            MissionKind::Fence => 1,
            MissionKind::Rally => 2,
        }
    }
}

/// MISSION_ACK results other than ACCEPTED.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum MissionAckError {
    Error,
    UnsupportedFrame,
    Unsupported,
    NoSpace,
    Invalid,
    /// INVALID_PARAM1..7 (`param` is 1..=7; 5 and 6 are x/y).
    InvalidParam {
        param: u8,
    },
    InvalidSequence,
    Denied,
    OperationCancelled,
}

impl MissionAckError {
    pub fn from_wire(r: MavMissionResult) -> Option<MissionAckError> {
        use MavMissionResult::*;
        Some(match r {
            MAV_MISSION_ACCEPTED => return None,
            MAV_MISSION_ERROR => MissionAckError::Error,
            MAV_MISSION_UNSUPPORTED_FRAME => MissionAckError::UnsupportedFrame,
            MAV_MISSION_UNSUPPORTED => MissionAckError::Unsupported,
            MAV_MISSION_NO_SPACE => MissionAckError::NoSpace,
            MAV_MISSION_INVALID => MissionAckError::Invalid,
            MAV_MISSION_INVALID_PARAM1 => MissionAckError::InvalidParam { param: 1 },
            MAV_MISSION_INVALID_PARAM2 => MissionAckError::InvalidParam { param: 2 },
            MAV_MISSION_INVALID_PARAM3 => MissionAckError::InvalidParam { param: 3 },
            MAV_MISSION_INVALID_PARAM4 => MissionAckError::InvalidParam { param: 4 },
            MAV_MISSION_INVALID_PARAM5_X => MissionAckError::InvalidParam { param: 5 },
            MAV_MISSION_INVALID_PARAM6_Y => MissionAckError::InvalidParam { param: 6 },
            MAV_MISSION_INVALID_PARAM7 => MissionAckError::InvalidParam { param: 7 },
            MAV_MISSION_INVALID_SEQUENCE => MissionAckError::InvalidSequence,
            MAV_MISSION_DENIED => MissionAckError::Denied,
            MAV_MISSION_OPERATION_CANCELLED => MissionAckError::OperationCancelled,
        })
    }
}

/// Which step of a transfer went silent.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum MissionStage {
    /// Waiting for the first request after MISSION_COUNT.
    Count,
    /// Waiting for the vehicle's next request.
    Items,
    /// Waiting for the final ACK, or for the vehicle to say what it stored.
    Ack,
    /// The final ACK never came and what the vehicle reports (its count, its
    /// last item) is not our list: the transfer did not complete.
    Unconfirmed,
    /// Waiting for MISSION_COUNT after MISSION_REQUEST_LIST.
    List,
    /// Waiting for an ACK to MISSION_CLEAR_ALL.
    Clear,
}

#[derive(Clone, Debug, PartialEq, Error)]
pub enum MissionError {
    #[error("{kind:?}: vehicle refused with MISSION_ACK {code:?}")]
    Nack {
        kind: MissionKind,
        code: MissionAckError,
    },
    #[error("{kind:?}: no reply at stage {stage:?} after every retry")]
    TimedOut {
        kind: MissionKind,
        stage: MissionStage,
    },
    #[error("{kind:?}: item {seq} cannot be read back: {reason}")]
    Decode {
        kind: MissionKind,
        seq: u16,
        reason: String,
    },
    #[error("plan item {index}: {reason}")]
    Encode { index: usize, reason: String },
    #[error("{kind:?}: {count} items do not fit the protocol's u16 count")]
    TooManyItems { kind: MissionKind, count: usize },
    #[error("no vehicle heartbeat seen yet")]
    NoVehicle,
    #[error("the link task has stopped")]
    LinkClosed,
}

#[derive(Copy, Clone, Debug, PartialEq)]
pub struct MissionConfig {
    /// Wait for the vehicle's first reply (request after COUNT, COUNT after
    /// REQUEST_LIST, ACK after CLEAR, an answer to an upload's probe).
    pub first_reply_timeout: Duration,
    /// Download: wait for an item before asking again (the client drives downloads).
    pub item_timeout: Duration,
    /// Upload: the longest silence mid-transfer before this attempt gives up.
    /// The vehicle re-asks by itself (ArduPilot every 1 s, cancelling after
    /// 8 s without progress), so this covers several lost re-requests.
    pub request_silence: Duration,
    /// Upload: quiet after the last item before asking the vehicle what it
    /// stored. ArduPilot sends its final ACK once and never again.
    pub ack_grace: Duration,
    /// Consecutive unanswered resends or probes tolerated per step.
    pub retries: u8,
    /// Whole upload attempts `upload_plan` makes for one list.
    pub upload_attempts: u8,
    /// Download: item requests kept in flight at once. ArduPilot answers
    /// any request it gets, each in the scheduler pass that reads it, so a
    /// window reads a list several items per pass; PX4 answers only the
    /// request for its next item and aborts the transfer on any other, so
    /// the link asks it one at a time whatever this says.
    pub download_window: u16,
}

impl Default for MissionConfig {
    fn default() -> MissionConfig {
        MissionConfig {
            first_reply_timeout: Duration::from_millis(1500),
            item_timeout: Duration::from_millis(250),
            request_silence: Duration::from_millis(4500),
            ack_grace: Duration::from_millis(500),
            retries: 5,
            upload_attempts: 3,
            download_window: 8,
        }
    }
}

/// What the driver must do next.
#[allow(clippy::large_enum_variant)] // short-lived, handed straight to the driver
#[derive(Clone, Debug, PartialEq)]
pub enum Step<T> {
    Wait,
    Send(MavMessage),
    /// Send these, in order.
    SendAll(Vec<MavMessage>),
    /// Send, then finish with the value.
    SendAndFinish(MavMessage, T),
    Finish(T),
}

// ---------------------------------------------------------------------------
// Upload

/// Where an upload stands.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum UploadPhase {
    /// MISSION_COUNT sent, no request yet.
    Count,
    /// The vehicle asks for items and we answer; it re-asks on its own timer.
    Items,
    /// The last item went out; waiting for the final MISSION_ACK.
    Finishing,
    /// The vehicle went quiet after the last item: MISSION_REQUEST_LIST sent
    /// to learn whether it finished (it answers MISSION_COUNT) or is still
    /// receiving (ArduPilot answers DENIED, PX4 nothing).
    ConfirmCount,
    /// It reported our count; asking for the last item to be sure it is ours.
    ConfirmLastItem,
}

/// How an upload learned that the vehicle has the list.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum UploadConfirmation {
    /// The final MISSION_ACK ACCEPTED.
    Ack,
    /// The final ACK was lost: the vehicle reported our count and our last item.
    Readback,
}

/// One upload of one list, driven by the vehicle.
///
/// The vehicle asks for every item (MISSION_REQUEST or _INT) and re-asks on
/// its own timer (ArduPilot every second, PX4 faster), so this side answers
/// each request with the item asked for and sends nothing on its own while
/// items flow: a resend the vehicle did not ask for only earns a MISSION_ACK
/// INVALID_SEQUENCE from ArduPilot, which is why that code is not treated as
/// a rejection mid-transfer. ArduPilot never repeats a lost final ACK, so
/// when the vehicle stays quiet after the last item the upload asks it what
/// it stored (count, then the last item) instead of starting over.
#[derive(Debug)]
pub struct Upload {
    kind: MissionKind,
    items: Vec<MISSION_ITEM_INT_DATA>,
    peers: Endpoints,
    config: MissionConfig,
    phase: UploadPhase,
    /// Consecutive COUNT resends or probes without an answer that moved things on.
    tries: u8,
    /// Requests answered; bounded so a confused vehicle cannot keep us forever.
    answered: usize,
    /// How often the last item has gone out (the vehicle asked that often).
    last_item_answers: u8,
    /// A MISSION_REQUEST_LIST went out and its answer has not come back.
    probe_outstanding: bool,
    deadline: MonoTime,
    confirmation: Option<UploadConfirmation>,
}

impl Upload {
    pub fn new(
        kind: MissionKind,
        mut items: Vec<MISSION_ITEM_INT_DATA>,
        peers: Endpoints,
        config: MissionConfig,
    ) -> Result<Upload, MissionError> {
        if u16::try_from(items.len()).is_err() {
            return Err(MissionError::TooManyItems {
                kind,
                count: items.len(),
            });
        }
        for (seq, item) in items.iter_mut().enumerate() {
            item.seq = seq as u16;
            item.mission_type = kind.wire();
            item.target_system = peers.vehicle_system;
            item.target_component = peers.vehicle_component;
        }
        Ok(Upload {
            kind,
            items,
            peers,
            config,
            phase: UploadPhase::Count,
            tries: 0,
            answered: 0,
            last_item_answers: 0,
            probe_outstanding: false,
            deadline: MonoTime::ZERO,
            confirmation: None,
        })
    }

    fn count(&self) -> u16 {
        self.items.len() as u16
    }

    fn count_message(&self) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
            opaque_id: 0,
        })
    }

    fn list_message(&self) -> MavMessage {
        MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
        })
    }

    fn last_item_request(&self) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: self.count().saturating_sub(1),
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
        })
    }

    fn accepted_ack(&self) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: self.kind.wire(),
            opaque_id: 0,
        })
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.phase = UploadPhase::Count;
        self.deadline = now + self.config.first_reply_timeout;
        self.count_message()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    /// How the vehicle confirmed the list, once the upload has succeeded.
    pub fn confirmation(&self) -> Option<UploadConfirmation> {
        self.confirmation
    }

    fn done(&mut self, how: UploadConfirmation) -> Result<(), MissionError> {
        self.confirmation = Some(how);
        Ok(())
    }

    fn probe(&mut self, now: MonoTime) -> Step<Result<(), MissionError>> {
        self.tries = self.tries.saturating_add(1);
        if self.tries > self.config.retries {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Ack,
            }));
        }
        self.phase = UploadPhase::ConfirmCount;
        self.probe_outstanding = true;
        self.deadline = now + self.config.first_reply_timeout;
        Step::Send(self.list_message())
    }

    fn on_request(&mut self, seq: u16, now: MonoTime) -> Step<Result<(), MissionError>> {
        let Some(item) = self.items.get(usize::from(seq)) else {
            // Beyond our count: the vehicle's confusion; its ACK or our bound ends it.
            return Step::Wait;
        };
        let item = item.clone();
        self.answered += 1;
        if self.answered > self.request_budget() {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Items,
            }));
        }
        self.tries = 0;
        if seq.checked_add(1) == Some(self.count()) {
            self.last_item_answers = self.last_item_answers.saturating_add(1);
            self.phase = UploadPhase::Finishing;
            self.deadline = now + self.config.ack_grace;
        } else {
            self.phase = UploadPhase::Items;
            self.deadline = now + self.config.request_silence;
        }
        Step::Send(MavMessage::MISSION_ITEM_INT(item))
    }

    /// Generous: every item asked for four times, plus the retry budget.
    fn request_budget(&self) -> usize {
        4 * self.items.len() + 4 * usize::from(self.config.retries) + 8
    }

    fn on_ack(
        &mut self,
        result: MavMissionResult,
        now: MonoTime,
    ) -> Step<Result<(), MissionError>> {
        let code = match MissionAckError::from_wire(result) {
            None if self.last_item_answers > 0 || self.items.is_empty() => {
                return Step::Finish(self.done(UploadConfirmation::Ack));
            }
            // An acceptance before the vehicle had our last item belongs to an
            // earlier exchange.
            None => return Step::Wait,
            Some(code) => code,
        };
        match (code, self.phase) {
            // ArduPilot's answer to an item it did not ask for (a duplicate, or
            // one from an earlier attempt); it goes on asking, so this never
            // ends the upload. A vehicle that means it runs into our bounds.
            (MissionAckError::InvalidSequence, _) => Step::Wait,
            // ArduPilot answers MISSION_REQUEST_LIST with DENIED while it is
            // still receiving: it has not got the last item and will ask again
            // (possibly before this answer arrives).
            (MissionAckError::Denied, phase) if self.probe_outstanding => {
                self.probe_outstanding = false;
                if phase == UploadPhase::ConfirmCount {
                    self.phase = UploadPhase::Finishing;
                    self.deadline = now + self.config.ack_grace;
                }
                Step::Wait
            }
            // ERROR after the last item is ArduPilot refusing the list (its
            // `complete()` or storing failed), unless the vehicle asked for
            // the last item twice: then it may be the answer to the second
            // copy once it had finished (no longer receiving), with the
            // ACCEPTED for the first lost. The probe tells which.
            (MissionAckError::Error, UploadPhase::Finishing) if self.last_item_answers > 1 => {
                self.probe(now)
            }
            (MissionAckError::Error, UploadPhase::ConfirmCount | UploadPhase::ConfirmLastItem)
                if self.last_item_answers > 1 =>
            {
                Step::Wait
            }
            (code, _) => Step::Finish(Err(MissionError::Nack {
                kind: self.kind,
                code,
            })),
        }
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Step<Result<(), MissionError>> {
        let ours = |mission_type: MavMissionType, ts: u8, tc: u8| {
            mission_type == self.kind.wire() && self.peers.is_reply(header, ts, tc)
        };
        match msg {
            MavMessage::MISSION_REQUEST_INT(r)
                if ours(r.mission_type, r.target_system, r.target_component) =>
            {
                self.on_request(r.seq, now)
            }
            MavMessage::MISSION_REQUEST(r)
                if ours(r.mission_type, r.target_system, r.target_component) =>
            {
                self.on_request(r.seq, now)
            }
            MavMessage::MISSION_ACK(a)
                if ours(a.mission_type, a.target_system, a.target_component) =>
            {
                self.on_ack(a.mavtype, now)
            }
            MavMessage::MISSION_COUNT(c)
                if self.phase == UploadPhase::ConfirmCount
                    && ours(c.mission_type, c.target_system, c.target_component) =>
            {
                self.probe_outstanding = false;
                if c.count != self.count() {
                    return Step::Finish(Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Unconfirmed,
                    }));
                }
                if self.items.len() <= 1 {
                    // Nothing to read back that the vehicle keeps as sent
                    // (ArduPilot reports its own home at seq 0).
                    return Step::Finish(self.done(UploadConfirmation::Readback));
                }
                self.phase = UploadPhase::ConfirmLastItem;
                self.deadline = now + self.config.first_reply_timeout;
                Step::Send(self.last_item_request())
            }
            MavMessage::MISSION_ITEM_INT(it)
                if self.phase == UploadPhase::ConfirmLastItem
                    && it.seq.checked_add(1) == Some(self.count())
                    && ours(it.mission_type, it.target_system, it.target_component) =>
            {
                let sent = &self.items[self.items.len() - 1];
                let same = it.command == sent.command && it.x == sent.x && it.y == sent.y;
                let result = if same {
                    self.done(UploadConfirmation::Readback)
                } else {
                    Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Unconfirmed,
                    })
                };
                Step::SendAndFinish(self.accepted_ack(), result)
            }
            _ => Step::Wait,
        }
    }

    pub fn on_timeout(&mut self, now: MonoTime) -> Step<Result<(), MissionError>> {
        match self.phase {
            UploadPhase::Count => {
                self.tries = self.tries.saturating_add(1);
                if self.tries > self.config.retries {
                    return Step::Finish(Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Count,
                    }));
                }
                self.deadline = now + self.config.first_reply_timeout;
                Step::Send(self.count_message())
            }
            // A vehicle asking out of order may have finished after an earlier seq.
            UploadPhase::Items if self.last_item_answers > 0 => self.probe(now),
            // The vehicle re-asks on its own; this long a silence means it
            // gave up (its OPERATION_CANCELLED lost) or the link is gone.
            UploadPhase::Items => Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Items,
            })),
            UploadPhase::Finishing | UploadPhase::ConfirmCount => self.probe(now),
            UploadPhase::ConfirmLastItem => {
                self.tries = self.tries.saturating_add(1);
                if self.tries > self.config.retries {
                    return Step::Finish(Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Ack,
                    }));
                }
                self.deadline = now + self.config.first_reply_timeout;
                Step::Send(self.last_item_request())
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Download

type DownloadStep = Step<Result<Vec<MISSION_ITEM_INT_DATA>, MissionError>>;

#[derive(Debug)]
pub struct Download {
    kind: MissionKind,
    peers: Endpoints,
    config: MissionConfig,
    count: Option<u16>,
    items: Vec<MISSION_ITEM_INT_DATA>,
    /// Items that arrived ahead of the next one expected, by seq.
    ahead: std::collections::BTreeMap<u16, MISSION_ITEM_INT_DATA>,
    /// Every seq below this has been requested since the last timeout.
    requested: u16,
    timeouts_in_a_row: u8,
    deadline: MonoTime,
}

impl Download {
    /// `config.download_window` requests in flight at once (at least one).
    pub fn new(kind: MissionKind, peers: Endpoints, config: MissionConfig) -> Download {
        Download {
            kind,
            peers,
            config,
            count: None,
            items: Vec::new(),
            ahead: std::collections::BTreeMap::new(),
            requested: 0,
            timeouts_in_a_row: 0,
            deadline: MonoTime::ZERO,
        }
    }

    fn window(&self) -> u16 {
        self.config.download_window.max(1)
    }

    /// Requests for the seqs not yet asked for within the window.
    fn fill_window(&mut self, from: u16) -> Vec<MavMessage> {
        let count = self.count.unwrap_or(0);
        let have = self.items.len() as u16;
        let end = have.saturating_add(self.window()).min(count);
        let start = from.max(have);
        let asks = (start..end)
            .filter(|seq| !self.ahead.contains_key(seq))
            .map(|seq| self.request(seq))
            .collect();
        self.requested = self.requested.max(end);
        asks
    }

    fn take(&mut self, item: MISSION_ITEM_INT_DATA, now: MonoTime) -> DownloadStep {
        let count = self.count.unwrap_or(0);
        let have = self.items.len() as u16;
        if item.seq < have || item.seq >= count {
            return Step::Wait;
        }
        self.ahead.insert(item.seq, item);
        if !self.ahead.contains_key(&have) {
            return Step::Wait;
        }
        while let Some(next) = self.ahead.remove(&(self.items.len() as u16)) {
            self.items.push(next);
        }
        self.next_or_finish(now)
    }

    fn list_message(&self) -> MavMessage {
        MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
        })
    }

    fn request(&self, seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
        })
    }

    fn ack(&self) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: self.kind.wire(),
            opaque_id: 0,
        })
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.deadline = now + self.config.first_reply_timeout;
        self.list_message()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    fn next_or_finish(&mut self, now: MonoTime) -> DownloadStep {
        let count = self.count.unwrap_or(0);
        let have = self.items.len() as u16;
        if have >= count {
            return Step::SendAndFinish(self.ack(), Ok(std::mem::take(&mut self.items)));
        }
        self.timeouts_in_a_row = 0;
        self.deadline = now + self.config.item_timeout;
        let mut asks = self.fill_window(self.requested);
        match asks.len() {
            0 => Step::Wait,
            1 => Step::Send(asks.remove(0)),
            _ => Step::SendAll(asks),
        }
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Step<Result<Vec<MISSION_ITEM_INT_DATA>, MissionError>> {
        let kind = self.kind.wire();
        let peers = self.peers;
        let ours = |mission_type: MavMissionType, ts: u8, tc: u8| {
            mission_type == kind && peers.is_reply(header, ts, tc)
        };
        match msg {
            MavMessage::MISSION_COUNT(c)
                if ours(c.mission_type, c.target_system, c.target_component) =>
            {
                if self.count.is_none() {
                    self.count = Some(c.count);
                    return self.next_or_finish(now);
                }
                Step::Wait
            }
            MavMessage::MISSION_ITEM_INT(item)
                if ours(item.mission_type, item.target_system, item.target_component) =>
            {
                if self.count.is_some() {
                    return self.take(item.clone(), now);
                }
                Step::Wait
            }
            MavMessage::MISSION_ITEM(item)
                if ours(item.mission_type, item.target_system, item.target_component) =>
            {
                if self.count.is_some() {
                    return self.take(
                        MISSION_ITEM_INT_DATA {
                            param1: item.param1,
                            param2: item.param2,
                            param3: item.param3,
                            param4: item.param4,
                            x: (f64::from(item.x) * 1e7).round() as i32,
                            y: (f64::from(item.y) * 1e7).round() as i32,
                            z: item.z,
                            seq: item.seq,
                            command: item.command,
                            target_system: item.target_system,
                            target_component: item.target_component,
                            frame: item.frame,
                            current: item.current,
                            autocontinue: item.autocontinue,
                            mission_type: item.mission_type,
                        },
                        now,
                    );
                }
                Step::Wait
            }
            MavMessage::MISSION_ACK(a)
                if ours(a.mission_type, a.target_system, a.target_component) =>
            {
                match MissionAckError::from_wire(a.mavtype) {
                    Some(code) => Step::Finish(Err(MissionError::Nack {
                        kind: self.kind,
                        code,
                    })),
                    None => Step::Wait,
                }
            }
            _ => Step::Wait,
        }
    }

    pub fn on_timeout(
        &mut self,
        now: MonoTime,
    ) -> Step<Result<Vec<MISSION_ITEM_INT_DATA>, MissionError>> {
        self.timeouts_in_a_row = self.timeouts_in_a_row.saturating_add(1);
        let stage = if self.count.is_some() {
            MissionStage::Items
        } else {
            MissionStage::List
        };
        if self.timeouts_in_a_row > self.config.retries {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage,
            }));
        }
        if self.count.is_some() {
            // Ask again for every outstanding item of the window.
            self.deadline = now + self.config.item_timeout;
            self.requested = 0;
            let mut asks = self.fill_window(0);
            if asks.len() == 1 {
                Step::Send(asks.remove(0))
            } else {
                Step::SendAll(asks)
            }
        } else {
            self.deadline = now + self.config.first_reply_timeout;
            Step::Send(self.list_message())
        }
    }
}

// ---------------------------------------------------------------------------
// Clear

#[derive(Debug)]
pub struct Clear {
    kind: MissionKind,
    peers: Endpoints,
    config: MissionConfig,
    timeouts_in_a_row: u8,
    deadline: MonoTime,
}

impl Clear {
    pub fn new(kind: MissionKind, peers: Endpoints, config: MissionConfig) -> Clear {
        Clear {
            kind,
            peers,
            config,
            timeouts_in_a_row: 0,
            deadline: MonoTime::ZERO,
        }
    }

    fn message(&self) -> MavMessage {
        MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
        })
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.deadline = now + self.config.first_reply_timeout;
        self.message()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        _now: MonoTime,
    ) -> Step<Result<(), MissionError>> {
        match msg {
            MavMessage::MISSION_ACK(a)
                if a.mission_type == self.kind.wire()
                    && self
                        .peers
                        .is_reply(header, a.target_system, a.target_component) =>
            {
                match MissionAckError::from_wire(a.mavtype) {
                    None => Step::Finish(Ok(())),
                    Some(code) => Step::Finish(Err(MissionError::Nack {
                        kind: self.kind,
                        code,
                    })),
                }
            }
            _ => Step::Wait,
        }
    }

    pub fn on_timeout(&mut self, now: MonoTime) -> Step<Result<(), MissionError>> {
        self.timeouts_in_a_row = self.timeouts_in_a_row.saturating_add(1);
        if self.timeouts_in_a_row > self.config.retries {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Clear,
            }));
        }
        self.deadline = now + self.config.first_reply_timeout;
        Step::Send(self.message())
    }
}

// ---------------------------------------------------------------------------
// Plan index <-> wire seq

/// Where plan items sit in the vehicle's mission list.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct SeqMap {
    /// 1 on ArduPilot (HOME at seq 0), 0 on PX4.
    pub home_offset: u16,
}

impl SeqMap {
    pub fn for_autopilot(autopilot: AutopilotKind) -> SeqMap {
        SeqMap {
            home_offset: u16::from(autopilot == AutopilotKind::ArduPilot),
        }
    }

    pub fn to_wire(self, plan_index: u16) -> u16 {
        plan_index.saturating_add(self.home_offset)
    }

    /// `None` for ArduPilot's HOME item.
    pub fn to_plan(self, seq: u16) -> Option<u16> {
        seq.checked_sub(self.home_offset)
    }
}

// ---------------------------------------------------------------------------
// PlanItem <-> MISSION_ITEM_INT

fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

fn e7_deg(v: i32) -> f64 {
    f64::from(v) / 1e7
}

#[allow(deprecated)]
fn wire_frame(frame: AltFrame) -> MavFrame {
    match frame {
        AltFrame::Relative => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        AltFrame::Amsl => MavFrame::MAV_FRAME_GLOBAL_INT,
        AltFrame::Terrain => MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
}

#[allow(deprecated)]
fn alt_frame(frame: MavFrame) -> Option<AltFrame> {
    match frame {
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT => {
            Some(AltFrame::Relative)
        }
        MavFrame::MAV_FRAME_GLOBAL_INT | MavFrame::MAV_FRAME_GLOBAL => Some(AltFrame::Amsl),
        MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT => {
            Some(AltFrame::Terrain)
        }
        _ => None,
    }
}

fn item(
    command: MavCmd,
    frame: MavFrame,
    params: [f32; 4],
    x: i32,
    y: i32,
    z: f32,
) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        x,
        y,
        z,
        command,
        frame,
        autocontinue: 1,
        ..MISSION_ITEM_INT_DATA::default()
    }
}

fn located(command: MavCmd, params: [f32; 4], loc: &Location) -> MISSION_ITEM_INT_DATA {
    item(
        command,
        wire_frame(loc.frame),
        params,
        deg_e7(loc.lat_deg),
        deg_e7(loc.lon_deg),
        loc.alt_m as f32,
    )
}

fn first_location(items: &[PlanItem]) -> Option<Location> {
    items.iter().find_map(|i| match i {
        PlanItem::Waypoint { location, .. }
        | PlanItem::LoiterTime { location, .. }
        | PlanItem::Land { location } => Some(*location),
        PlanItem::Planned { item, .. } if item.is_navigation() => item.location(),
        _ => None,
    })
}

/// A planned item on the wire, as planned: its command and params, its
/// frame (a global frame as its `_INT` twin, which is what MISSION_ITEM_INT
/// carries; frame MISSION for a command the autopilot keeps no position
/// for, `stored::stores_position`, since PX4 refuses a DO item in a global
/// frame and ArduPilot ignores its frame), its position in 1e-7 degrees,
/// its autocontinue flag. A null
/// (NaN) latitude or longitude is "here" and goes out as 0. PX4 counts a
/// DO_JUMP's target from 0 (it has no home item), ArduPilot from 1 like the plan.
fn planned_item(
    index: usize,
    it: &MissionItem,
    autopilot: AutopilotKind,
) -> Result<MISSION_ITEM_INT_DATA, MissionError> {
    use num_traits::FromPrimitive;
    let command = MavCmd::from_u16(it.command).ok_or_else(|| MissionError::Encode {
        index,
        reason: format!(
            "command {} is not in the MAVLink dialect mxd speaks",
            it.command
        ),
    })?;
    let positioned = crate::stored::stores_position(autopilot, it.command, it.params[0]);
    let wire_frame = match it.frame {
        _ if positioned == Some(false) => mxd_core::mission::item::frame::MISSION,
        mxd_core::mission::item::frame::GLOBAL => mxd_core::mission::item::frame::GLOBAL_INT,
        mxd_core::mission::item::frame::GLOBAL_RELATIVE_ALT => {
            mxd_core::mission::item::frame::GLOBAL_RELATIVE_ALT_INT
        }
        mxd_core::mission::item::frame::GLOBAL_TERRAIN_ALT => {
            mxd_core::mission::item::frame::GLOBAL_TERRAIN_ALT_INT
        }
        other => other,
    };
    let frame = MavFrame::from_u8(wire_frame).ok_or_else(|| MissionError::Encode {
        index,
        reason: format!("frame {} is not a MAVLink frame", it.frame),
    })?;
    let global = alt_frame(frame).is_some();
    let int_param = |x: f64| if x.is_finite() { x.round() as i32 } else { 0 };
    let (x, y) = if global {
        let e7 = |d: f64| if d.is_finite() { deg_e7(d) } else { 0 };
        (e7(it.params[4]), e7(it.params[5]))
    } else {
        (int_param(it.params[4]), int_param(it.params[5]))
    };
    let mut p = [
        it.params[0] as f32,
        it.params[1] as f32,
        it.params[2] as f32,
        it.params[3] as f32,
    ];
    if it.command == mxd_core::mission::item::cmd::DO_JUMP && autopilot == AutopilotKind::Px4 {
        p[0] -= 1.0;
    }
    let mut out = item(command, frame, p, x, y, it.params[6] as f32);
    out.autocontinue = u8::from(it.autocontinue);
    Ok(out)
}

/// A downloaded item the typed plan items do not cover, as a planned item.
fn decoded_planned(it: &MISSION_ITEM_INT_DATA, autopilot: AutopilotKind) -> PlanItem {
    let global = alt_frame(it.frame).is_some();
    let (lat, lon) = if global {
        (e7_deg(it.x), e7_deg(it.y))
    } else {
        (f64::from(it.x), f64::from(it.y))
    };
    let mut params = [
        f64::from(it.param1),
        f64::from(it.param2),
        f64::from(it.param3),
        f64::from(it.param4),
        lat,
        lon,
        f64::from(it.z),
    ];
    if it.command == MavCmd::MAV_CMD_DO_JUMP && autopilot == AutopilotKind::Px4 {
        params[0] += 1.0;
    }
    PlanItem::Planned {
        waypoint_id: None,
        item: MissionItem {
            command: it.command as u16,
            frame: it.frame as u8,
            params,
            autocontinue: it.autocontinue != 0,
        },
    }
}

/// The wire items for a plan: ArduPilot gets a HOME item at seq 0 (the
/// current home if known, else the first located item).
pub fn encode_mission(
    items: &[PlanItem],
    autopilot: AutopilotKind,
    home: Option<Location>,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionError> {
    let px4 = autopilot == AutopilotKind::Px4;
    // PX4 reads a 0 yaw as "face north"; NaN keeps its own heading logic.
    let yaw = if px4 { f32::NAN } else { 0.0 };
    let mut out = Vec::with_capacity(items.len() + 1);
    if autopilot == AutopilotKind::ArduPilot {
        let h = home
            .or_else(|| first_location(items))
            .unwrap_or(Location::new(0.0, 0.0, 0.0, AltFrame::Amsl));
        #[allow(deprecated)]
        let home_frame = MavFrame::MAV_FRAME_GLOBAL_INT;
        out.push(item(
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            home_frame,
            [0.0; 4],
            deg_e7(h.lat_deg),
            deg_e7(h.lon_deg),
            h.alt_m as f32,
        ));
    }
    #[allow(deprecated)]
    let mission_frame = MavFrame::MAV_FRAME_MISSION;
    // Where the vehicle is when an item planned "here" comes up. PX4 flies
    // on to a take-off's position: before home is known, the first place
    // the plan goes, never 0, 0.
    let mut last_position = home.map(|h| (h.lat_deg, h.lon_deg));
    let takeoff_here = home.or_else(|| first_location(items));
    for (index, plan_item) in items.iter().enumerate() {
        out.push(match plan_item {
            PlanItem::Planned { item, .. } => {
                let mut wire = planned_item(index, item, autopilot)?;
                // PX4 reads 0, 0 as null island, not "here": a take-off
                // planned here (null or 0, 0) took real PX4 towards it after
                // the climb, and a landing planned here made it refuse a
                // fenced mission ("Geofence violation for waypoint"). Here
                // is home for a take-off, the position before for a landing.
                use mxd_core::mission::item::cmd;
                let here = match item.command {
                    cmd::NAV_TAKEOFF | cmd::NAV_VTOL_TAKEOFF => {
                        takeoff_here.map(|h| (h.lat_deg, h.lon_deg))
                    }
                    cmd::NAV_LAND | cmd::NAV_VTOL_LAND => last_position,
                    _ => None,
                };
                if px4
                    && (wire.x, wire.y) == (0, 0)
                    && alt_frame(wire.frame).is_some()
                    && let Some((lat, lon)) = here
                {
                    (wire.x, wire.y) = (deg_e7(lat), deg_e7(lon));
                }
                wire
            }
            PlanItem::Takeoff { alt_m } => {
                let at = if px4 { takeoff_here } else { home };
                let (x, y) = at.map_or((0, 0), |h| (deg_e7(h.lat_deg), deg_e7(h.lon_deg)));
                #[allow(deprecated)]
                let f = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
                item(
                    MavCmd::MAV_CMD_NAV_TAKEOFF,
                    f,
                    [0.0, 0.0, 0.0, yaw],
                    x,
                    y,
                    *alt_m as f32,
                )
            }
            PlanItem::Waypoint {
                location,
                hold,
                acceptance_radius_m,
                ..
            } => located(
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                [hold.as_secs_f32(), *acceptance_radius_m as f32, 0.0, yaw],
                location,
            ),
            PlanItem::LoiterTime { location, hold, .. } => located(
                MavCmd::MAV_CMD_NAV_LOITER_TIME,
                [hold.as_secs_f32(), 0.0, 0.0, 0.0],
                location,
            ),
            PlanItem::ChangeSpeed { speed_m_s, kind } => item(
                MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                mission_frame,
                [
                    match kind {
                        SpeedKind::Airspeed => 0.0,
                        SpeedKind::Groundspeed => 1.0,
                    },
                    *speed_m_s as f32,
                    -1.0,
                    0.0,
                ],
                0,
                0,
                0.0,
            ),
            PlanItem::LandStart => item(
                MavCmd::MAV_CMD_DO_LAND_START,
                mission_frame,
                [0.0; 4],
                0,
                0,
                0.0,
            ),
            PlanItem::Land { location } => {
                located(MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, yaw], location)
            }
            PlanItem::ReturnToLaunch => item(
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                mission_frame,
                [0.0; 4],
                0,
                0,
                0.0,
            ),
        });
        if let Some(p) = out
            .last()
            .filter(|p| alt_frame(p.frame).is_some() && (p.x, p.y) != (0, 0))
        {
            last_position = Some((e7_deg(p.x), e7_deg(p.y)));
        }
    }
    Ok(out)
}

fn secs_to_duration(secs: f32) -> Duration {
    Duration::from_millis((f64::from(secs.max(0.0)) * 1000.0).round() as u64)
}

fn location_of(kind: MissionKind, item: &MISSION_ITEM_INT_DATA) -> Result<Location, MissionError> {
    let frame = alt_frame(item.frame).ok_or_else(|| MissionError::Decode {
        kind,
        seq: item.seq,
        reason: format!("frame {:?} is not a global frame", item.frame),
    })?;
    Ok(Location::new(
        e7_deg(item.x),
        e7_deg(item.y),
        f64::from(item.z),
        frame,
    ))
}

/// Downloaded wire items back to a plan (ArduPilot's HOME stripped).
pub fn decode_mission(
    items: &[MISSION_ITEM_INT_DATA],
    autopilot: AutopilotKind,
) -> Result<Vec<PlanItem>, MissionError> {
    let kind = MissionKind::Mission;
    let skip = usize::from(SeqMap::for_autopilot(autopilot).home_offset).min(items.len());
    items[skip..]
        .iter()
        .map(|it| {
            Ok(match it.command {
                MavCmd::MAV_CMD_NAV_TAKEOFF => PlanItem::Takeoff {
                    alt_m: f64::from(it.z),
                },
                MavCmd::MAV_CMD_NAV_WAYPOINT => PlanItem::Waypoint {
                    waypoint_id: None,
                    location: location_of(kind, it)?,
                    hold: secs_to_duration(it.param1),
                    acceptance_radius_m: f64::from(it.param2),
                },
                MavCmd::MAV_CMD_NAV_LOITER_TIME => PlanItem::LoiterTime {
                    waypoint_id: None,
                    location: location_of(kind, it)?,
                    hold: secs_to_duration(it.param1),
                },
                MavCmd::MAV_CMD_DO_CHANGE_SPEED => PlanItem::ChangeSpeed {
                    speed_m_s: f64::from(it.param2),
                    kind: if it.param1 == 0.0 {
                        SpeedKind::Airspeed
                    } else {
                        SpeedKind::Groundspeed
                    },
                },
                MavCmd::MAV_CMD_DO_LAND_START => PlanItem::LandStart,
                MavCmd::MAV_CMD_NAV_LAND => PlanItem::Land {
                    location: location_of(kind, it)?,
                },
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => PlanItem::ReturnToLaunch,
                _ => decoded_planned(it, autopilot),
            })
        })
        .collect()
}

/// Fence items: one per polygon vertex (param1 = vertex count), one per circle (param1 = radius).
pub fn encode_fences(fences: &[Fence]) -> Vec<MISSION_ITEM_INT_DATA> {
    #[allow(deprecated)]
    let frame = MavFrame::MAV_FRAME_GLOBAL_INT;
    let mut out = Vec::new();
    for fence in fences {
        match &fence.shape {
            FenceShape::Polygon { vertices } => {
                let command = match fence.kind {
                    FenceKind::Inclusion => MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                    FenceKind::Exclusion => MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                };
                for v in vertices {
                    out.push(item(
                        command,
                        frame,
                        [vertices.len() as f32, 0.0, 0.0, 0.0],
                        deg_e7(v.lat_deg),
                        deg_e7(v.lon_deg),
                        0.0,
                    ));
                }
            }
            FenceShape::Circle { center, radius_m } => {
                let command = match fence.kind {
                    FenceKind::Inclusion => MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                    FenceKind::Exclusion => MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                };
                out.push(item(
                    command,
                    frame,
                    [*radius_m as f32, 0.0, 0.0, 0.0],
                    deg_e7(center.lat_deg),
                    deg_e7(center.lon_deg),
                    0.0,
                ));
            }
        }
    }
    out
}

/// Downloaded fence items back to fences.
pub fn decode_fences(items: &[MISSION_ITEM_INT_DATA]) -> Result<Vec<Fence>, MissionError> {
    let kind = MissionKind::Fence;
    let mut out = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let it = &items[i];
        let at = LatLon::new(e7_deg(it.x), e7_deg(it.y));
        let polygon_kind = match it.command {
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION => Some(FenceKind::Inclusion),
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => Some(FenceKind::Exclusion),
            _ => None,
        };
        if let Some(fk) = polygon_kind {
            let n = it.param1.max(0.0) as usize;
            if n < 3
                || i.checked_add(n).is_none_or(|end| end > items.len())
                || items[i..i + n].iter().any(|v| v.command != it.command)
            {
                return Err(MissionError::Decode {
                    kind,
                    seq: it.seq,
                    reason: format!("polygon of {n} vertices is incomplete"),
                });
            }
            let vertices = items[i..i + n]
                .iter()
                .map(|v| LatLon::new(e7_deg(v.x), e7_deg(v.y)))
                .collect();
            out.push(Fence {
                kind: fk,
                shape: FenceShape::Polygon { vertices },
            });
            i += n;
            continue;
        }
        let circle_kind = match it.command {
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION => FenceKind::Inclusion,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => FenceKind::Exclusion,
            other => {
                return Err(MissionError::Decode {
                    kind,
                    seq: it.seq,
                    reason: format!("command {other:?} is no fence item"),
                });
            }
        };
        out.push(Fence {
            kind: circle_kind,
            shape: FenceShape::Circle {
                center: at,
                radius_m: f64::from(it.param1),
            },
        });
        i += 1;
    }
    Ok(out)
}

/// Rally points in the float frames (GLOBAL_RELATIVE_ALT 3, GLOBAL 0), in
/// MISSION_ITEM_INT: PX4 keeps a rally point's frame as sent and its RTL
/// reads only frames 0 and 3; with any other ("RTL: unsupported MAV_FRAME")
/// it flies to a destination it never set. ArduPilot's AP_Rally takes 0, 3
/// and 10 alike. A terrain-relative rally point has no form PX4's RTL
/// reads, so it is refused before anything is sent.
pub fn encode_rally(
    points: &[Location],
    autopilot: AutopilotKind,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionError> {
    #[allow(deprecated)]
    points
        .iter()
        .enumerate()
        .map(|(index, p)| {
            let frame = match p.frame {
                AltFrame::Relative => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                AltFrame::Amsl => MavFrame::MAV_FRAME_GLOBAL,
                AltFrame::Terrain if autopilot != AutopilotKind::Px4 => {
                    MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
                }
                AltFrame::Terrain => {
                    return Err(MissionError::Encode {
                        index,
                        reason: "PX4's RTL reads a rally point only relative to home \
                                 or above sea level, not above terrain"
                            .into(),
                    });
                }
            };
            Ok(MISSION_ITEM_INT_DATA {
                frame,
                ..located(MavCmd::MAV_CMD_NAV_RALLY_POINT, [0.0; 4], p)
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------
// Verification

/// Lat/lon tolerance after the 1e-7 degree integer round trip.
const LATLON_TOLERANCE_DEG: f64 = 1.5e-7;
/// Altitude, speed and radius tolerance after the f32 round trip.
const F32_TOLERANCE: f64 = 1e-3;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(1.0)
}

fn same_location(a: &Location, b: &Location) -> bool {
    a.frame == b.frame
        && (a.lat_deg - b.lat_deg).abs() <= LATLON_TOLERANCE_DEG
        && (a.lon_deg - b.lon_deg).abs() <= LATLON_TOLERANCE_DEG
        && close(a.alt_m, b.alt_m, F32_TOLERANCE)
}

fn same_duration(a: Duration, b: Duration) -> bool {
    a.abs_diff(b) <= Duration::from_millis(1)
}

/// Whether a downloaded item is the uploaded one, up to wire precision: for
/// a caller of [`crate::LinkHandle::download_mission`] comparing what came
/// back with what it sent (upload verification itself compares the wire
/// items as the autopilot stores them, `crate::stored`).
pub fn same_item(uploaded: &PlanItem, downloaded: &PlanItem) -> bool {
    match (uploaded.without_labels(), downloaded.without_labels()) {
        (PlanItem::Takeoff { alt_m: a }, PlanItem::Takeoff { alt_m: b }) => {
            close(a, b, F32_TOLERANCE)
        }
        (
            PlanItem::Waypoint {
                location: la,
                hold: ha,
                acceptance_radius_m: ra,
                ..
            },
            PlanItem::Waypoint {
                location: lb,
                hold: hb,
                acceptance_radius_m: rb,
                ..
            },
        ) => same_location(&la, &lb) && same_duration(ha, hb) && close(ra, rb, F32_TOLERANCE),
        (
            PlanItem::LoiterTime {
                location: la,
                hold: ha,
                ..
            },
            PlanItem::LoiterTime {
                location: lb,
                hold: hb,
                ..
            },
        ) => same_location(&la, &lb) && same_duration(ha, hb),
        (
            PlanItem::ChangeSpeed {
                speed_m_s: a,
                kind: ka,
            },
            PlanItem::ChangeSpeed {
                speed_m_s: b,
                kind: kb,
            },
        ) => ka == kb && close(a, b, F32_TOLERANCE),
        (PlanItem::Land { location: a }, PlanItem::Land { location: b }) => same_location(&a, &b),
        (a, b) => a == b,
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{MISSION_REQUEST_DATA, MavMissionResult};

    use super::*;

    /// The first plan index where the vehicle's mission differs from ours.
    #[derive(Clone, Debug, PartialEq)]
    struct PlanMismatch {
        plan_index: usize,
        expected: Option<PlanItem>,
        found: Option<PlanItem>,
    }

    fn compare_plans(
        uploaded: &[PlanItem],
        downloaded: &[PlanItem],
    ) -> Result<(), Box<PlanMismatch>> {
        let n = uploaded.len().max(downloaded.len());
        for i in 0..n {
            let (a, b) = (uploaded.get(i), downloaded.get(i));
            let same = match (a, b) {
                (Some(a), Some(b)) => same_item(a, b),
                _ => false,
            };
            if !same {
                return Err(Box::new(PlanMismatch {
                    plan_index: i,
                    expected: a.cloned(),
                    found: b.cloned(),
                }));
            }
        }
        Ok(())
    }

    fn plan() -> Vec<PlanItem> {
        let loc = |lat: f64, lon: f64| Location::new(lat, lon, 30.0, AltFrame::Relative);
        vec![
            PlanItem::Takeoff { alt_m: 30.0 },
            PlanItem::ChangeSpeed {
                speed_m_s: 8.5,
                kind: SpeedKind::Groundspeed,
            },
            PlanItem::Waypoint {
                waypoint_id: Some(7),
                location: loc(-35.3632621, 149.1652374),
                hold: Duration::from_millis(2500),
                acceptance_radius_m: 2.0,
            },
            PlanItem::LoiterTime {
                waypoint_id: Some(8),
                location: loc(-35.364, 149.166),
                hold: Duration::from_secs(10),
            },
            PlanItem::LandStart,
            PlanItem::Land {
                location: Location::new(-35.3633, 149.1652, 0.0, AltFrame::Amsl),
            },
            PlanItem::ReturnToLaunch,
        ]
    }

    fn h() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        }
    }

    fn req(seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        })
    }

    fn req_int(seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        })
    }

    fn ack(r: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            mavtype: r,
            ..Default::default()
        })
    }

    fn peers() -> Endpoints {
        Endpoints::new((1, 1), (1, 191))
    }

    fn sent_seq(step: &Step<Result<(), MissionError>>) -> u16 {
        match step {
            Step::Send(MavMessage::MISSION_ITEM_INT(i)) => i.seq,
            other => panic!("expected an item, got {other:?}"),
        }
    }

    /// A take-off planned "here" goes to PX4 at home, a landing at the
    /// position before it: PX4 reads 0, 0 as null island.
    #[test]
    fn a_takeoff_or_landing_planned_here_goes_to_px4_where_here_is() {
        use mxd_core::mission::item::{MissionItem, cmd, frame};
        let home = Location::new(-35.363261, 149.16523, 584.0, AltFrame::Amsl);
        for (lat, lon) in [(0.0, 0.0), (f64::NAN, f64::NAN)] {
            let mut takeoff = MissionItem::new(cmd::NAV_TAKEOFF, frame::GLOBAL_RELATIVE_ALT);
            takeoff.params = [0.0, 0.0, 0.0, f64::NAN, lat, lon, 20.0];
            let items = [PlanItem::Planned {
                waypoint_id: None,
                item: takeoff,
            }];
            let px4 = encode_mission(&items, AutopilotKind::Px4, Some(home)).unwrap();
            assert_eq!((px4[0].x, px4[0].y), (-353_632_610, 1_491_652_300));
            let ap = encode_mission(&items, AutopilotKind::ArduPilot, Some(home)).unwrap();
            assert_eq!(
                (ap[1].x, ap[1].y),
                (0, 0),
                "ArduPilot takes off where it is"
            );
        }
        // A landing planned here lands where the item before it is.
        let mut wp = MissionItem::new(cmd::NAV_WAYPOINT, frame::GLOBAL_RELATIVE_ALT);
        wp.params = [0.0, 0.0, 0.0, 0.0, -35.3618, 149.1686, 20.0];
        let mut speed = MissionItem::new(cmd::DO_CHANGE_SPEED, frame::MISSION);
        speed.params[1] = 5.0;
        let mut land = MissionItem::new(cmd::NAV_LAND, frame::GLOBAL_RELATIVE_ALT);
        (land.params[4], land.params[5]) = (f64::NAN, f64::NAN);
        let items: Vec<PlanItem> = [wp, speed, land]
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect();
        let px4 = encode_mission(&items, AutopilotKind::Px4, Some(home)).unwrap();
        assert_eq!((px4[2].x, px4[2].y), (-353_618_000, 1_491_686_000));
        let ap = encode_mission(&items, AutopilotKind::ArduPilot, Some(home)).unwrap();
        assert_eq!((ap[3].x, ap[3].y), (0, 0), "ArduPilot lands where it is");
    }

    /// A Mission Planner file gives DO items a global frame; PX4 refuses a
    /// DO item in one, so it goes out in frame MISSION to both autopilots.
    #[test]
    fn a_do_item_planned_in_a_global_frame_goes_out_in_frame_mission() {
        use mxd_core::mission::item::{MissionItem, cmd, frame};
        let mut speed = MissionItem::new(cmd::DO_CHANGE_SPEED, frame::GLOBAL_RELATIVE_ALT);
        speed.params = [1.0, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut wp = MissionItem::new(cmd::NAV_WAYPOINT, frame::GLOBAL_RELATIVE_ALT);
        wp.params = [0.0, 0.0, 0.0, 0.0, -35.3627, 149.1658, 20.0];
        let mut land_start = MissionItem::new(cmd::DO_LAND_START, frame::GLOBAL_RELATIVE_ALT);
        land_start.params = [0.0, 0.0, 0.0, 0.0, -35.3627, 149.1658, 0.0];
        let items: Vec<PlanItem> = [speed, wp, land_start]
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect();
        let ap = encode_mission(&items, AutopilotKind::ArduPilot, None).unwrap();
        let px4 = encode_mission(&items, AutopilotKind::Px4, None).unwrap();
        for wire in [&ap[1..], &px4[..]] {
            assert_eq!(wire[0].frame, MavFrame::MAV_FRAME_MISSION);
            assert_eq!((wire[0].param1, wire[0].param2), (1.0, 15.0));
            assert_eq!(wire[1].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        }
        // ArduPilot keeps DO_LAND_START's position, PX4 takes it only in frame MISSION.
        assert_eq!(ap[3].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        assert_eq!(px4[2].frame, MavFrame::MAV_FRAME_MISSION);
    }

    /// PX4's RTL reads a rally point only in frame 0 or 3 (it flew away from
    /// a frame 6 one); ArduPilot reads those too.
    #[test]
    fn rally_points_go_out_in_the_frames_an_rtl_reads() {
        let rel = Location::new(-35.3625, 149.1650, 30.0, AltFrame::Relative);
        let amsl = Location::new(-35.3625, 149.1650, 614.0, AltFrame::Amsl);
        let terrain = Location::new(-35.3625, 149.1650, 30.0, AltFrame::Terrain);
        for autopilot in [AutopilotKind::ArduPilot, AutopilotKind::Px4] {
            let wire = encode_rally(&[rel, amsl], autopilot).unwrap();
            assert_eq!(wire[0].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
            assert_eq!(wire[1].frame, MavFrame::MAV_FRAME_GLOBAL);
            assert_eq!(
                (wire[0].x, wire[0].y, wire[0].z),
                (-353_625_000, 1_491_650_000, 30.0)
            );
            assert_eq!(wire[0].command, MavCmd::MAV_CMD_NAV_RALLY_POINT);
        }
        let ap = encode_rally(&[terrain], AutopilotKind::ArduPilot).unwrap();
        assert_eq!(ap[0].frame, MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT);
        let err = encode_rally(&[rel, terrain], AutopilotKind::Px4).unwrap_err();
        assert!(
            matches!(err, MissionError::Encode { index: 1, .. }),
            "{err}"
        );
    }

    #[test]
    fn planned_items_go_out_as_planned_and_come_back_the_same() {
        use mxd_core::mission::item::{MissionItem, cmd, frame};
        let mut wp = MissionItem::new(cmd::NAV_WAYPOINT, frame::GLOBAL_RELATIVE_ALT);
        wp.params = [2.0, 1.0, 0.0, f64::NAN, -35.3627, 149.1658, 30.5];
        let mut land = MissionItem::new(cmd::NAV_LAND, frame::GLOBAL_RELATIVE_ALT);
        land.params[4] = f64::NAN;
        land.params[5] = f64::NAN;
        let mut jump = MissionItem::new(cmd::DO_JUMP, frame::MISSION);
        jump.params[0] = 1.0;
        jump.params[1] = 3.0;
        jump.autocontinue = false;
        let items: Vec<PlanItem> = [wp, jump, land]
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect();
        let ap = encode_mission(&items, AutopilotKind::ArduPilot, None).unwrap();
        let w = &ap[1];
        assert_eq!(w.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        assert_eq!((w.param1, w.param2), (2.0, 1.0));
        assert!(w.param4.is_nan(), "a null yaw goes out as NaN");
        assert_eq!((w.x, w.y, w.z), (-353_627_000, 1_491_658_000, 30.5));
        assert_eq!(
            (ap[2].param1, ap[2].param2, ap[2].autocontinue),
            (1.0, 3.0, 0)
        );
        assert_eq!((ap[3].x, ap[3].y), (0, 0), "a null position is here");
        // PX4 has no home item: the jump's target counts from 0.
        let px4 = encode_mission(&items, AutopilotKind::Px4, None).unwrap();
        assert_eq!(px4[1].param1, 0.0);
        for (wire, autopilot) in [(ap, AutopilotKind::ArduPilot), (px4, AutopilotKind::Px4)] {
            let back = decode_mission(&wire, autopilot).unwrap();
            let PlanItem::Planned { item, .. } = &back[1] else {
                panic!("{:?}", back[1]);
            };
            assert_eq!(
                (item.command, item.params[0], item.autocontinue),
                (177, 1.0, false)
            );
        }
        // A command outside the dialect cannot go on the wire.
        let unknown = vec![PlanItem::Planned {
            waypoint_id: None,
            item: MissionItem::new(31_999, frame::MISSION),
        }];
        assert!(matches!(
            encode_mission(&unknown, AutopilotKind::ArduPilot, None),
            Err(MissionError::Encode { index: 0, .. })
        ));
    }

    #[test]
    fn plan_survives_the_wire_round_trip_on_both_autopilots() {
        let home = Location::new(-35.3632, 149.1652, 584.0, AltFrame::Amsl);
        for ap in [AutopilotKind::ArduPilot, AutopilotKind::Px4] {
            let wire = encode_mission(&plan(), ap, Some(home)).unwrap();
            let offset = usize::from(SeqMap::for_autopilot(ap).home_offset);
            assert_eq!(wire.len(), plan().len() + offset);
            let back = decode_mission(&wire, ap).unwrap();
            assert_eq!(compare_plans(&plan(), &back), Ok(()), "{ap:?}");
        }
        let ap_wire = encode_mission(&plan(), AutopilotKind::ArduPilot, Some(home)).unwrap();
        assert_eq!(
            (ap_wire[0].x, ap_wire[0].z),
            (-353_632_000, 584.0),
            "seq 0 is home"
        );
        assert_eq!(ap_wire[1].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
        assert_eq!(ap_wire[3].param1, 2.5);
    }

    #[test]
    fn ardupilot_home_falls_back_to_first_location() {
        let wire = encode_mission(&plan(), AutopilotKind::ArduPilot, None).unwrap();
        assert_eq!(wire[0].x, deg_e7(-35.3632621));
    }

    #[test]
    fn compare_reports_the_first_different_item() {
        let mut other = plan();
        other[2] = PlanItem::ReturnToLaunch;
        let err = compare_plans(&plan(), &other).unwrap_err();
        assert_eq!(err.plan_index, 2);
        assert_eq!(
            compare_plans(&plan(), &plan()[..3]).unwrap_err().plan_index,
            3
        );
    }

    #[test]
    fn seq_map_translates_both_ways() {
        let ap = SeqMap::for_autopilot(AutopilotKind::ArduPilot);
        assert_eq!(
            (ap.to_wire(0), ap.to_plan(1), ap.to_plan(0)),
            (1, Some(0), None)
        );
        let px = SeqMap::for_autopilot(AutopilotKind::Px4);
        assert_eq!((px.to_wire(0), px.to_plan(0)), (0, Some(0)));
    }

    #[test]
    fn fences_round_trip() {
        let fences = vec![
            Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Polygon {
                    vertices: vec![
                        LatLon::new(-35.0, 149.0),
                        LatLon::new(-35.0, 149.1),
                        LatLon::new(-35.1, 149.1),
                    ],
                },
            },
            Fence {
                kind: FenceKind::Exclusion,
                shape: FenceShape::Circle {
                    center: LatLon::new(-35.05, 149.05),
                    radius_m: 50.0,
                },
            },
        ];
        let wire = encode_fences(&fences);
        assert_eq!(wire.len(), 4);
        assert_eq!(wire[0].param1, 3.0);
        assert_eq!(wire[3].command, MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION);
        assert_eq!(decode_fences(&wire).unwrap(), fences);
    }

    #[test]
    fn upload_answers_any_requested_seq_in_any_order_and_twice() {
        let wire = encode_mission(&plan(), AutopilotKind::Px4, None).unwrap();
        let mut up = Upload::new(
            MissionKind::Mission,
            wire,
            peers(),
            MissionConfig::default(),
        )
        .unwrap();
        let count = up.start(MonoTime::ZERO);
        assert!(matches!(count, MavMessage::MISSION_COUNT(c) if c.count == 7));
        let t = MonoTime::from_ms(10);
        assert_eq!(sent_seq(&up.on_message(&h(), &req(0), t)), 0);
        assert_eq!(sent_seq(&up.on_message(&h(), &req_int(2), t)), 2);
        assert_eq!(sent_seq(&up.on_message(&h(), &req_int(1), t)), 1);
        assert_eq!(sent_seq(&up.on_message(&h(), &req_int(1), t)), 1);
        assert_eq!(up.on_message(&h(), &req_int(99), t), Step::Wait);
        assert_eq!(sent_seq(&up.on_message(&h(), &req(6), t)), 6);
        assert_eq!(
            up.on_message(&h(), &ack(MavMissionResult::MAV_MISSION_ACCEPTED), t),
            Step::Finish(Ok(()))
        );
    }

    #[test]
    fn upload_nack_is_typed() {
        let codes = [
            (MavMissionResult::MAV_MISSION_ERROR, MissionAckError::Error),
            (
                MavMissionResult::MAV_MISSION_NO_SPACE,
                MissionAckError::NoSpace,
            ),
            (
                MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
                MissionAckError::InvalidParam { param: 5 },
            ),
            (
                MavMissionResult::MAV_MISSION_DENIED,
                MissionAckError::Denied,
            ),
            (
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                MissionAckError::OperationCancelled,
            ),
        ];
        for (wire, code) in codes {
            let mut up = Upload::new(
                MissionKind::Mission,
                vec![],
                peers(),
                MissionConfig::default(),
            )
            .unwrap();
            up.start(MonoTime::ZERO);
            assert_eq!(
                up.on_message(&h(), &ack(wire), MonoTime::ZERO),
                Step::Finish(Err(MissionError::Nack {
                    kind: MissionKind::Mission,
                    code
                }))
            );
        }
        let mut up = Upload::new(
            MissionKind::Mission,
            vec![],
            peers(),
            MissionConfig::default(),
        )
        .unwrap();
        up.start(MonoTime::ZERO);
        let invalid_sequence = ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
        assert_eq!(
            up.on_message(&h(), &invalid_sequence, MonoTime::ZERO),
            Step::Wait,
            "INVALID_SEQUENCE never ends an upload"
        );
    }

    #[test]
    fn silent_vehicle_gets_count_resent_then_times_out() {
        let cfg = MissionConfig::default();
        let mut up = Upload::new(MissionKind::Fence, vec![], peers(), cfg).unwrap();
        up.start(MonoTime::ZERO);
        assert_eq!(up.deadline(), MonoTime::from_ms(1500));
        for _ in 0..cfg.retries {
            let at = up.deadline();
            assert!(matches!(
                up.on_timeout(at),
                Step::Send(MavMessage::MISSION_COUNT(_))
            ));
        }
        assert_eq!(
            up.on_timeout(up.deadline()),
            Step::Finish(Err(MissionError::TimedOut {
                kind: MissionKind::Fence,
                stage: MissionStage::Count
            }))
        );
    }

    #[test]
    fn download_keeps_a_window_of_requests_in_flight_and_reorders() {
        let wire = encode_mission(&plan(), AutopilotKind::ArduPilot, None).unwrap();
        let n = wire.len() as u16;
        assert!(n > 5, "the plan is long enough to show the window");
        let cfg = MissionConfig {
            download_window: 3,
            ..MissionConfig::default()
        };
        let mut dl = Download::new(MissionKind::Mission, peers(), cfg);
        dl.start(MonoTime::ZERO);
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            ..Default::default()
        });
        let seqs = |step: &DownloadStep| -> Vec<u16> {
            let one = |m: &MavMessage| match m {
                MavMessage::MISSION_REQUEST_INT(r) => r.seq,
                other => panic!("{other:?}"),
            };
            match step {
                Step::Send(m) => vec![one(m)],
                Step::SendAll(ms) => ms.iter().map(one).collect(),
                Step::Wait => vec![],
                other => panic!("{other:?}"),
            }
        };
        let item = |seq: u16| {
            let mut it = wire[usize::from(seq)].clone();
            it.seq = seq;
            MavMessage::MISSION_ITEM_INT(it)
        };
        let step = dl.on_message(&h(), &count, MonoTime::ZERO);
        assert_eq!(seqs(&step), vec![0, 1, 2], "three asked at once");
        // 1 arrives before 0: kept, nothing new asked until 0 is in.
        assert_eq!(
            seqs(&dl.on_message(&h(), &item(1), MonoTime::ZERO)),
            Vec::<u16>::new()
        );
        assert_eq!(
            seqs(&dl.on_message(&h(), &item(0), MonoTime::ZERO)),
            vec![3, 4]
        );
        // 2 is lost: the timeout asks again for all of the window not in.
        let at = dl.deadline();
        assert_eq!(seqs(&dl.on_timeout(at)), vec![2, 3, 4]);
        let mut step = dl.on_message(&h(), &item(2), at);
        for seq in 3..n {
            step = dl.on_message(&h(), &item(seq), at);
        }
        let Step::SendAndFinish(MavMessage::MISSION_ACK(_), Ok(items)) = step else {
            panic!("{step:?}")
        };
        assert_eq!(
            items.iter().map(|i| i.seq).collect::<Vec<_>>(),
            (0..n).collect::<Vec<_>>()
        );
        assert_eq!(
            compare_plans(
                &plan(),
                &decode_mission(&items, AutopilotKind::ArduPilot).unwrap()
            ),
            Ok(())
        );
    }

    #[test]
    fn download_one_at_a_time_requests_each_item_and_acks() {
        let wire = encode_mission(&plan(), AutopilotKind::ArduPilot, None).unwrap();
        let cfg = MissionConfig {
            download_window: 1,
            ..MissionConfig::default()
        };
        let mut dl = Download::new(MissionKind::Mission, peers(), cfg);
        assert!(matches!(
            dl.start(MonoTime::ZERO),
            MavMessage::MISSION_REQUEST_LIST(_)
        ));
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: wire.len() as u16,
            ..Default::default()
        });
        let mut step = dl.on_message(&h(), &count, MonoTime::ZERO);
        for (i, it) in wire.iter().enumerate() {
            assert!(
                matches!(&step, Step::Send(MavMessage::MISSION_REQUEST_INT(r)) if usize::from(r.seq) == i),
                "{step:?}"
            );
            let mut it = it.clone();
            it.seq = i as u16;
            if i == 2 {
                // A lost item: the timeout re-asks for the same seq.
                assert!(
                    matches!(dl.on_timeout(dl.deadline()), Step::Send(MavMessage::MISSION_REQUEST_INT(r)) if r.seq == 2)
                );
            }
            step = dl.on_message(&h(), &MavMessage::MISSION_ITEM_INT(it), MonoTime::ZERO);
        }
        let Step::SendAndFinish(MavMessage::MISSION_ACK(_), Ok(items)) = step else {
            panic!("{step:?}")
        };
        assert_eq!(
            compare_plans(
                &plan(),
                &decode_mission(&items, AutopilotKind::ArduPilot).unwrap()
            ),
            Ok(())
        );
    }
}
