//! Everything one step of the executor puts out: [`Command`]s, asking the
//! world to act, and [`Notice`]s, telling the operator, the health
//! aggregator and the audit log.
//!
//! Autopilot commands are [`Intent`]s, not frames: the link maps
//! `SetMode(Auto)` to ArduPilot's or PX4's custom mode, `StartLanding` to
//! DO_LAND_START, and so on. Every operation carries the [`OpId`] of that
//! one attempt, and its outcome event echoes it, so the executor can tell
//! the answer it waits for from a late answer to an earlier attempt.
//!
//! A step returns one list of [`Output`]s, commands and notices
//! interleaved, rather than two lists: readers depend on the order across
//! them (the flight report and the safety judge place each autopilot
//! command against the state changes around it, and the operator sees a
//! state change before the alert it explains).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::bit::BitReport;
use crate::executor::events::OperatorAction;
use crate::executor::state::FlightState;
use crate::health::HealthColor;
use crate::intent::{Intent, OpId};
use crate::mission::{MissionId, MissionPlan};
use crate::patch::PatchRejected;
use crate::time::MonoTime;

/// One output of [`Executor::step`](crate::executor::Executor::step), in
/// the order the step produced it.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    Command(Command),
    Notice(Notice),
}

/// An operation or a request for the world to act: the actor shell
/// carries each out (the link, the daemon's services).
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// Ask the autopilot; answered by `CommandFinished` with this `id`.
    Autopilot { id: OpId, intent: Intent },
    /// Replace the whole on-board mission (and fence and rally) with this
    /// plan, read it back and answer `MissionUploadFinished` with this `id`.
    UploadMission {
        id: OpId,
        plan: Arc<MissionPlan>,
        /// An in-flight patch: the plan index to make current as soon as
        /// the vehicle holds the new list, before it is read back (the
        /// vehicle flies the new items from the ACK on, so the old current
        /// index would point it at the wrong one meanwhile). The
        /// executor's own set-current follows the upload all the same.
        current_first: Option<u16>,
    },
    /// Gather the BIT's facts, putting `fences`' fence and rally lists on
    /// the vehicle and setting `set_params` first (the backup fence: ArduCopter
    /// refuses to arm with FENCE_TYPE 4 and no polygon, and a multirotor's
    /// mission goes up only after take-off), then reading `autopilot_params`
    /// (which names them too, so the BIT sees what the autopilot kept), and
    /// answer `BitEnvironment` with this `id`.
    RequestBitEnvironment {
        id: OpId,
        autopilot_params: Vec<String>,
        set_params: Vec<(String, f32)>,
        fences: Option<Arc<MissionPlan>>,
    },
    /// Read the vehicle's mission and say which of these plans it is
    /// (compared as that autopilot stores each item); answered by
    /// `MissionIdentified` with this `id`. Adoption after a restart asks
    /// when the record of what is on board cannot be exact.
    IdentifyMission {
        id: OpId,
        candidates: Vec<Arc<MissionPlan>>,
    },
    /// The operation sent as `id` was given up on: stop it (no more
    /// frames for it), and never report its outcome.
    Cancel { id: OpId },
    /// Start the post-flight MapObjects push for this mission; answered by
    /// `PostFlightSync` with this `id`.
    PushMapObjects { id: OpId, mission_id: MissionId },
}

/// What the executor tells: the operator, the health aggregator, the
/// audit log, the flight report.
#[derive(Clone, Debug, PartialEq)]
pub enum Notice {
    /// Tell the operator.
    Alert(Alert),
    /// A pre-flight BIT ran; the whole report, one line per item, for the
    /// operator (its verdict also comes as an alert when it is not PASS).
    BitReported(BitReport),
    /// The executor's own health colour changed.
    HealthChanged { color: HealthColor, reason: String },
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

impl From<Command> for Output {
    fn from(c: Command) -> Output {
        Output::Command(c)
    }
}

impl From<Notice> for Output {
    fn from(n: Notice) -> Output {
        Output::Notice(n)
    }
}

impl Output {
    pub fn command(&self) -> Option<&Command> {
        match self {
            Output::Command(c) => Some(c),
            Output::Notice(_) => None,
        }
    }

    pub fn notice(&self) -> Option<&Notice> {
        match self {
            Output::Notice(n) => Some(n),
            Output::Command(_) => None,
        }
    }

    /// The autopilot intent, for `Autopilot` commands.
    pub fn intent(&self) -> Option<&Intent> {
        self.command().and_then(Command::intent)
    }

    /// The id an outcome will echo, for operations.
    pub fn op_id(&self) -> Option<OpId> {
        self.command().and_then(Command::op_id)
    }
}

impl Command {
    /// The autopilot intent, for `Autopilot` commands.
    pub fn intent(&self) -> Option<&Intent> {
        match self {
            Command::Autopilot { intent, .. } => Some(intent),
            _ => None,
        }
    }

    /// The id an outcome will echo, for operations.
    pub fn op_id(&self) -> Option<OpId> {
        match self {
            Command::Autopilot { id, .. }
            | Command::UploadMission { id, .. }
            | Command::RequestBitEnvironment { id, .. }
            | Command::IdentifyMission { id, .. }
            | Command::PushMapObjects { id, .. } => Some(*id),
            Command::Cancel { .. } => None,
        }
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
    /// After the autopilot obeyed a failsafe command, a mode mxd did not
    /// command replaced it (a pilot, or the autopilot's own failsafe): mxd
    /// stops commanding modes until something gets worse.
    FailsafeTakenOver,
    HintRejected,
    TargetFollowRejected,
    /// A target-follow ended (released, target lost, timed out) and the
    /// route is resumed.
    TargetFollowEnded,
    /// An operator command made no sense in the current state.
    OperatorCommandRejected,
    /// The executor took over a flight already in progress.
    Adopted,
    PostFlightSync,
    /// A mission patch upload failed; the original plan is still on board.
    PatchFailed,
    /// A plane's added landing was placed again for the wind the autopilot
    /// measures, or could not be turned into it.
    LandingReplanned,
    /// A daemon component failed and was restarted, or was given up on.
    Supervision,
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
