//! Everything that can happen to the executor, as one closed enum.
//!
//! Shells translate MAVLink frames, operator messages, scan-controller
//! decisions and timer ticks into these events; the executor never sees a
//! wire format. The outcome of an operation echoes the id of the attempt it
//! answers (see [`crate::intent`]). Operator commands arrive here already verified (signature,
//! replay, staleness) by the operator bridge, so the executor only decides
//! whether they make sense in the current state, and audits either way.

use serde::{Deserialize, Serialize};

use crate::bit::BitEnvironment;
use crate::health::ComponentHealth;
use crate::intent::OpId;
use crate::position::Location;
use crate::telemetry::{AutopilotKind, Telemetry};

/// One input to [`Executor::step`](crate::executor::Executor::step).
#[derive(Clone, Debug)]
pub enum Event {
    /// Periodic wake-up (the shell sends one at about 10 Hz) so deadlines are
    /// checked against `now` even when nothing else happens.
    Tick,
    /// The MAVLink link to the flight controller came up (first heartbeat).
    AutopilotLinkUp { autopilot: AutopilotKind },
    /// The flight controller's heartbeat timed out.
    AutopilotLinkLost,
    /// The link refused something that claimed to be the autopilot (a
    /// datagram from another address than the pinned one, another vehicle's
    /// heartbeat, an unsigned or badly signed frame once signing is on);
    /// said once per source. Nothing changes but the operator is told.
    AutopilotLinkRefused { what: String },
    /// A fresh telemetry snapshot.
    Telemetry(Box<Telemetry>),
    /// MISSION_ITEM_REACHED, as a plan index; the link drops PX4's repeats.
    WaypointReached { plan_index: u16 },
    /// The autopilot answered (or did not answer) the command sent as `id`.
    CommandFinished { id: OpId, outcome: CommandOutcome },
    /// The link finished uploading and verifying the plan sent as `id`.
    MissionUploadFinished { id: OpId, outcome: UploadOutcome },
    /// A peer component's health changed.
    PeerHealth(ComponentHealth),
    /// The facts the pre-flight BIT needs, answering `RequestBitEnvironment`
    /// `id`.
    BitEnvironment { id: OpId, env: Box<BitEnvironment> },
    /// A heartbeat from the ground station (drives the lost-link ladder).
    OperatorHeartbeat,
    /// A verified operator command.
    Operator(OperatorCommand),
    /// The operator confirmed a target: fly there, then resume the route.
    MiddleWaypointHint { hint_id: u64, target: Location },
    /// Target-follow changes from the scan controller.
    TargetFollow(TargetFollowEvent),
    /// While following: the scan controller's latest position of the
    /// target (already throttled to its update interval and distance).
    FollowTarget { target: Location },
    /// The vehicle's mission was read for `IdentifyMission` `id`: which
    /// candidate it is, or the list itself when it is none of them, or why
    /// it could not be read.
    MissionIdentified {
        id: OpId,
        matched: Result<Identified, String>,
    },
    /// What the link measures of itself (round trip, loss), from time to
    /// time: upload timeouts grow with it.
    LinkQuality(crate::executor::config::LinkQuality),
    /// The mission client finished the post-flight MapObjects push `id`.
    PostFlightSync { id: OpId, outcome: SyncOutcome },
}

/// What the vehicle's mission turned out to be.
#[derive(Clone, Debug, PartialEq)]
pub enum Identified {
    /// This candidate (its index in `IdentifyMission::candidates`).
    Candidate(usize),
    /// None of them: the list the vehicle holds, as read back.
    Other(Box<crate::mission::MissionPlan>),
}

/// How the autopilot answered a command (COMMAND_ACK or its absence).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "outcome")]
pub enum CommandOutcome {
    Accepted,
    Denied {
        reason: Option<String>,
    },
    TimedOut,
    /// The command could not be sent or the autopilot reported a failure.
    Failed {
        reason: String,
    },
}

/// Why the autopilot refused a mission (MISSION_ACK type).
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionRejection {
    /// MAV_MISSION_ERROR: generic failure.
    Error,
    /// MAV_MISSION_UNSUPPORTED_FRAME.
    UnsupportedFrame,
    /// MAV_MISSION_UNSUPPORTED: a command is not supported.
    Unsupported,
    /// MAV_MISSION_NO_SPACE.
    NoSpace,
    /// MAV_MISSION_INVALID_SEQUENCE.
    InvalidSequence,
    /// MAV_MISSION_OPERATION_CANCELLED.
    Cancelled,
    /// MAV_MISSION_DENIED.
    Denied,
    /// The read-back differed from what was uploaded in something the
    /// autopilot stores; `difference` names the item and field.
    VerifyMismatch { difference: String },
    /// Any other MAV_MISSION_RESULT value.
    Other(u8),
}

impl std::fmt::Display for MissionRejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MissionRejection::Error => f.write_str("autopilot reported a mission error"),
            MissionRejection::UnsupportedFrame => f.write_str("unsupported coordinate frame"),
            MissionRejection::Unsupported => f.write_str("unsupported mission command"),
            MissionRejection::NoSpace => f.write_str("no space for the mission on the autopilot"),
            MissionRejection::InvalidSequence => f.write_str("invalid item sequence"),
            MissionRejection::Cancelled => f.write_str("upload cancelled"),
            MissionRejection::Denied => f.write_str("upload denied"),
            MissionRejection::VerifyMismatch { difference } => {
                write!(f, "read-back did not match the uploaded plan: {difference}")
            }
            MissionRejection::Other(code) => write!(f, "MISSION_ACK result {code}"),
        }
    }
}

/// The end of one mission upload.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "outcome")]
pub enum UploadOutcome {
    /// Uploaded, current set, read back and equal.
    Verified,
    Rejected {
        reason: MissionRejection,
    },
    TimedOut,
}

/// An operator command the bridge has verified.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OperatorCommand {
    pub operator_id: String,
    pub rationale: String,
    pub action: OperatorAction,
}

/// What the operator asked for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "action")]
pub enum OperatorAction {
    /// Arm and take off (multirotor; needed unless `launch = "auto"`).
    Launch,
    /// Accept a DEGRADED BIT report and go on.
    AcknowledgeDegraded,
    /// Lower the battery land-now floor to `floor_pct` for this flight.
    OverrideBattery { floor_pct: f64 },
    /// Stop the mission: return to launch and land.
    Abort,
    /// Return to launch now (and land there).
    ReturnToLaunch,
}

/// A target-follow change reported by the scan controller.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetFollowEvent {
    Started,
    Released,
    Lost,
    TimedOut,
}

/// How the post-flight MapObjects push ended.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "outcome")]
pub enum SyncOutcome {
    Delivered,
    /// Not delivered; the pending diff is on disk for a later start.
    Persisted {
        reason: String,
    },
}
