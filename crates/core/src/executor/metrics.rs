//! The executor's health metric (seed §3): current state, time in it,
//! failures and retries per transition, geofence violations.
//!
//! A plain serialisable snapshot, so the health aggregator can publish it as
//! JSON on `/health` and flatten it into Prometheus text on `/metrics`
//! without knowing anything about the state machine.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::executor::state::{FlightState, Variant};
use crate::health::HealthColor;

/// A command-sending step of the lifecycle that is retried with backoff.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transition {
    /// Gathering the BIT's facts (re-requested after a FAIL or no answer).
    RequestBit,
    /// SetMode(Guided) before arming a multirotor.
    SetModeGuided,
    Arm,
    Takeoff,
    UploadMission,
    /// SetMode(Auto) to start the mission.
    SetModeAuto,
    SetCurrent,
    StartLanding,
}

impl Transition {
    pub const fn as_str(self) -> &'static str {
        match self {
            Transition::RequestBit => "request_bit",
            Transition::SetModeGuided => "set_mode_guided",
            Transition::Arm => "arm",
            Transition::Takeoff => "takeoff",
            Transition::UploadMission => "upload_mission",
            Transition::SetModeAuto => "set_mode_auto",
            Transition::SetCurrent => "set_current",
            Transition::StartLanding => "start_landing",
        }
    }
}

impl std::fmt::Display for Transition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A snapshot of the executor for the health aggregator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExecutorMetrics {
    pub variant: Variant,
    pub state: FlightState,
    pub state_duration_ms: u64,
    /// Failed attempts (denied, timed out, rejected) counted in the state
    /// where they happened.
    pub transition_failures_by_state: BTreeMap<FlightState, u32>,
    /// Telemetry samples that showed the vehicle outside an inclusion fence
    /// or inside an exclusion fence.
    pub geofence_violations: u32,
    /// Re-sends after a failure, per transition.
    pub retry_counts: BTreeMap<Transition, u32>,
    /// The last failure reason per transition.
    pub last_failure: BTreeMap<Transition, String>,
    /// Failsafe commands re-sent because the autopilot's mode did not obey.
    pub failsafe_resends: u32,
    /// Outcomes that did not carry the id the executor was waiting for (a
    /// late answer to an earlier attempt, a cancelled upload, a superseded
    /// failsafe command) and were ignored.
    #[serde(default)]
    pub late_outcomes: u32,
    /// The executor took over a flight already in progress at start.
    pub adopted: bool,
    /// Set when a transition ran out of retries: the executor waits for an
    /// operator abort.
    pub halted: Option<String>,
    /// The MAVLink link to the autopilot is down; the state machine is paused.
    pub autopilot_link_lost: bool,
    pub health: HealthColor,
    pub health_reason: String,
}
