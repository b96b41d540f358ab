//! Everything the executor asks the world to do, as one closed enum.
//!
//! Commands are intents, not frames: the MAVLink crate maps `SetMode(Auto)`
//! to ArduPilot's or PX4's custom mode, `StartLanding` to DO_LAND_START, and
//! so on. Notifications for the operator, the health aggregator and the
//! audit log travel in the same list so one step's effects stay in order.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::executor::events::OperatorAction;
use crate::executor::state::FlightState;
use crate::health::HealthColor;
use crate::mission::{MissionId, MissionPlan};
use crate::patch::PatchRejected;
use crate::telemetry::FlightMode;
use crate::time::MonoTime;

/// One output of [`Executor::step`](crate::executor::Executor::step).
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// MAV_CMD_COMPONENT_ARM_DISARM (arm).
    Arm,
    SetMode(FlightMode),
    /// MAV_CMD_NAV_TAKEOFF in GUIDED, to `alt_m` above home.
    Takeoff {
        alt_m: f64,
    },
    ChangeSpeed {
        speed_m_s: f64,
    },
    ChangeAltitude {
        alt_m: f64,
    },
    /// Replace the whole on-board mission (and fence and rally) with this
    /// plan, set current, read back and answer `MissionUploadFinished`.
    UploadMission(Arc<MissionPlan>),
    /// MISSION_CLEAR_ALL. Never sent in flight (ArduPilot refuses it in AUTO).
    ClearMission,
    /// MISSION_SET_CURRENT, as a plan index.
    SetCurrent {
        plan_index: u16,
    },
    /// MAV_CMD_DO_LAND_START: jump to the landing sequence (fixed-wing).
    StartLanding,
    /// MAV_CMD_NAV_RETURN_TO_LAUNCH.
    ReturnToLaunch,
    /// MAV_CMD_NAV_LAND where the vehicle is.
    Land,
    /// Ask the shell to gather the BIT's facts and answer `BitEnvironment`.
    RequestBitEnvironment,
    /// Start the post-flight MapObjects push for this mission.
    PushMapObjects {
        mission_id: MissionId,
    },
    /// Tell the operator.
    Alert(Alert),
    /// The executor's own health colour changed.
    HealthChanged {
        color: HealthColor,
        reason: String,
    },
    /// An operator command was accepted or refused; for the audit log.
    Audit(AuditRecord),
    StateChanged {
        from: FlightState,
        to: FlightState,
        at: MonoTime,
    },
    /// The vehicle is now flying towards this plan item.
    MissionProgress {
        plan_index: u16,
        waypoint_id: Option<u32>,
    },
    /// A middle-waypoint hint was accepted (the patched plan is on its way
    /// to the autopilot) or refused with a reason.
    HintResolved {
        hint_id: u64,
        result: Result<(), PatchRejected>,
    },
}

/// The autopilot-facing command an outcome answers, so outcomes can be
/// matched to what was sent.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandKind {
    Arm,
    SetMode(FlightMode),
    Takeoff,
    ChangeSpeed,
    ChangeAltitude,
    ClearMission,
    SetCurrent,
    StartLanding,
    ReturnToLaunch,
    Land,
}

impl Command {
    /// The kind an outcome for this command will carry, for autopilot-facing
    /// commands that are answered by `CommandFinished`.
    pub fn kind(&self) -> Option<CommandKind> {
        Some(match self {
            Command::Arm => CommandKind::Arm,
            Command::SetMode(m) => CommandKind::SetMode(*m),
            Command::Takeoff { .. } => CommandKind::Takeoff,
            Command::ChangeSpeed { .. } => CommandKind::ChangeSpeed,
            Command::ChangeAltitude { .. } => CommandKind::ChangeAltitude,
            Command::ClearMission => CommandKind::ClearMission,
            Command::SetCurrent { .. } => CommandKind::SetCurrent,
            Command::StartLanding => CommandKind::StartLanding,
            Command::ReturnToLaunch => CommandKind::ReturnToLaunch,
            Command::Land => CommandKind::Land,
            _ => return None,
        })
    }
}

/// How urgent an alert is.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlertSeverity {
    Info,
    Warning,
    Critical,
}

/// What an alert is about, so the operator bridge can route and filter it.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlertKind {
    /// The pre-takeoff health gate is not passing.
    HealthGate,
    BitFailed,
    BitDegraded,
    /// A state transition ran out of retries.
    TransitionFailed,
    GeofenceBreach,
    Battery,
    OperatorLink,
    AutopilotLink,
    /// A failsafe action (RTL, land) was commanded.
    Failsafe,
    /// The autopilot's mode shows a failsafe command was not obeyed.
    FailsafeNotObeyed,
    HintRejected,
    TargetFollowRejected,
    /// An operator command made no sense in the current state.
    OperatorCommandRejected,
    /// The executor took over a flight already in progress.
    Adopted,
    PostFlightSync,
    /// A mission patch upload failed; the original plan is still on board.
    PatchFailed,
}

/// A message for the operator.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Alert {
    pub severity: AlertSeverity,
    pub kind: AlertKind,
    pub message: String,
}

/// One operator command and what the executor did with it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AuditRecord {
    pub operator_id: String,
    pub command: OperatorAction,
    pub rationale: String,
    pub accepted: bool,
    /// Why it was refused, or what accepting it did.
    pub reason: String,
}
