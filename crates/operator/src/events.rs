//! What the daemon tells the ground station.
//!
//! [`OutboundEvent`]s are durable: they get a sequence number, wait in the
//! on-disk queue until a ground station acknowledges them, and are
//! delivered exactly once in order. A [`TelemetryOverlay`] is a snapshot
//! whose only useful value is the newest one, so it never enters the queue:
//! it is coalesced to the latest and sent at the configured rate. These
//! types use plain strings for the core's enums so the protocol does not
//! change when the core's vocabulary does; `core_conv` maps them.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::command::CommandId;

/// How urgent an alert is.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    Info,
    Warning,
    Critical,
}

/// Who decided a command's fate.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The operator bridge: signature, operator, counter, time, shape.
    Bridge,
    /// The executor: whether the verified command makes sense now.
    Executor,
}

/// Whether a command was accepted.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandStatus {
    Accepted,
    Rejected,
}

/// One line of a BIT report.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BitLine {
    /// The item, e.g. `"gps"`.
    pub item: String,
    /// `"PASS"`, `"DEGRADED"` or `"FAIL"`.
    pub verdict: String,
    pub reason: String,
}

/// A target candidate from the scan controller, for the operator to
/// confirm, reject or follow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetCandidate {
    pub candidate_id: String,
    /// What the detector thinks it is, e.g. `"vehicle"`.
    pub class: String,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above mean sea level, when known.
    pub alt_amsl_m: Option<f64>,
    /// 0..=1.
    pub confidence: f64,
    pub first_seen_ms: u64,
    pub last_seen_ms: u64,
    /// `"candidate"`, `"confirmed"` or `"rejected"`.
    pub status: String,
}

/// A point of the plan; `alt_m` in the frame the mission gave it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanPoint {
    /// The operator's waypoint id, where the point is one.
    pub id: Option<u32>,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: Option<f64>,
}

/// One fence: a polygon (`vertices`, closing edge implied) or a circle
/// (`center` and `radius_m`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanFence {
    /// `"inclusion"` or `"exclusion"`.
    pub kind: String,
    /// `[lat_deg, lon_deg]` pairs.
    pub vertices: Option<Vec<[f64; 2]>>,
    pub center: Option<[f64; 2]>,
    pub radius_m: Option<f64>,
}

/// What a map of the flight needs that telemetry does not carry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanGeometry {
    pub mission_id: String,
    /// `"planned"` (the mission as loaded, when an executor starts) or
    /// `"uploading"` (an upload of these items has begun: the initial
    /// one, or a patch).
    pub source: String,
    /// The operator's waypoints as planned.
    pub waypoints: Vec<PlanPoint>,
    /// The positioned items of the plan, in flying order.
    pub route: Vec<PlanPoint>,
    /// The fences mxd enforces (the mission's own, not the autopilot's
    /// looser backup copy).
    pub fences: Vec<PlanFence>,
    pub return_point: PlanPoint,
    /// The rally points uploaded with the plan.
    pub rally: Vec<PlanPoint>,
}

/// A durable event for the ground station.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum OutboundEvent {
    /// The executor moved from one state to another (`"BIT_OK"` …).
    StateChanged {
        from: String,
        to: String,
    },
    /// A pre-flight BIT report; `overall` is the worst line's verdict.
    /// `acknowledge_degraded_bit` names `report_id`; `mission_sha256` is
    /// the SHA-256 of the mission file it judged, which `launch` names.
    BitReport {
        overall: String,
        lines: Vec<BitLine>,
        report_id: String,
        mission_sha256: String,
    },
    Alert {
        severity: Severity,
        /// The core's alert kind, e.g. `"geofence_breach"`.
        alert: String,
        message: String,
    },
    /// A component's health colour (`"green"`, `"yellow"`, `"red"`).
    HealthChanged {
        component: String,
        color: String,
        reason: String,
    },
    /// A command's fate, for every ground station (the sender also gets a
    /// `command_result` message directly).
    CommandResult {
        command_id: CommandId,
        status: CommandStatus,
        stage: Stage,
        reason: String,
    },
    TargetCandidate(TargetCandidate),
    /// The mission's geometry and the route on the vehicle: at start, and
    /// again with every upload (a patch changes the route).
    Plan(PlanGeometry),
    /// Events were refused while the queue was full; inserted where they
    /// would have been, as soon as there is room again.
    Overflow {
        refused: u64,
        first_refused_ms: u64,
        last_refused_ms: u64,
        /// How many of each kind were refused.
        kinds: BTreeMap<String, u64>,
    },
}

impl OutboundEvent {
    /// The protocol's name of the event kind.
    pub fn kind(&self) -> &'static str {
        match self {
            OutboundEvent::StateChanged { .. } => "state_changed",
            OutboundEvent::BitReport { .. } => "bit_report",
            OutboundEvent::Alert { .. } => "alert",
            OutboundEvent::HealthChanged { .. } => "health_changed",
            OutboundEvent::CommandResult { .. } => "command_result",
            OutboundEvent::TargetCandidate(_) => "target_candidate",
            OutboundEvent::Plan(_) => "plan",
            OutboundEvent::Overflow { .. } => "overflow",
        }
    }
}

/// A decimated snapshot for the operator's overlay.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryOverlay {
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub alt_amsl_m: Option<f64>,
    /// Above home.
    pub alt_rel_m: Option<f64>,
    /// The flight mode, e.g. `"auto"`.
    pub mode: Option<String>,
    pub armed: bool,
    pub battery_pct: Option<f64>,
    /// The executor's state, e.g. `"FLY_MISSION"`.
    pub state: Option<String>,
}
