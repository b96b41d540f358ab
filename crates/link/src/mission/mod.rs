//! The mission protocol (mission_type MISSION, FENCE, RALLY): a pure state
//! machine per transfer, and the translation between `PlanItem`s and
//! MISSION_ITEM_INT.
//!
//! The protocol is a lossy request/response dance: the vehicle may ask for
//! items in any order, twice, or not at all, and may answer with a typed
//! MISSION_ACK error. Each machine is `(message, now) -> Step` with no socket
//! and no clock, so tests replay drops, duplicates and NACKs, and the link's
//! receive loop drives all three alike. They are separate machines because
//! they share no state and not even who leads: the vehicle drives an upload
//! (`upload`), we drive a download (`download`), and a clear is one request
//! and its ACK (`clear`). What an item looks like on each autopilot
//! (ArduPilot's HOME at seq 0, PX4's null island) is the codec's alone
//! (`codec`).

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavMessage, MavMissionResult, MavMissionType};
use thiserror::Error;

mod clear;
mod codec;
mod download;
#[cfg(test)]
mod fixtures;
mod upload;

pub use crate::identity::Endpoints;
pub use clear::Clear;
pub use codec::{
    SeqMap, decode_fences, decode_mission, encode_fences, encode_mission, encode_rally, same_item,
};
pub use download::Download;
pub use upload::{Upload, UploadConfirmation};

/// MISSION_REQUEST_LIST for `kind`, to the vehicle: how a download starts
/// and how an upload confirms a lost final ACK.
fn request_list(to: &Endpoints, kind: MissionKind) -> MavMessage {
    MavMessage::MISSION_REQUEST_LIST(
        mavlink::dialects::ardupilotmega::MISSION_REQUEST_LIST_DATA {
            target_system: to.vehicle_system,
            target_component: to.vehicle_component,
            mission_type: kind.wire(),
        },
    )
}

/// MISSION_REQUEST_INT for item `seq` of `kind`, to the vehicle.
fn request_item(to: &Endpoints, kind: MissionKind, seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(mavlink::dialects::ardupilotmega::MISSION_REQUEST_INT_DATA {
        seq,
        target_system: to.vehicle_system,
        target_component: to.vehicle_component,
        mission_type: kind.wire(),
    })
}

/// An ACCEPTED MISSION_ACK for `kind`, to the vehicle: a download's end,
/// and an upload's read-back count confirmed.
fn accepted_ack(to: &Endpoints, kind: MissionKind) -> MavMessage {
    MavMessage::MISSION_ACK(mavlink::dialects::ardupilotmega::MISSION_ACK_DATA {
        target_system: to.vehicle_system,
        target_component: to.vehicle_component,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: kind.wire(),
        opaque_id: 0,
    })
}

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
