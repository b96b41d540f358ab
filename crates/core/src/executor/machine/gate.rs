//! The pre-flight gate: the health gate that holds CONNECTED, and the BIT
//! verdict that moves HEALTH_OK on (or waits for an acknowledgement).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use crate::bit::{self, BitEnvironment, BitInputs, BitVerdict};
use crate::executor::commands::{AlertKind, AlertSeverity, Notice, Output};
use crate::executor::state::{FlightState, Variant};
use crate::health::{Component, ComponentHealth, HealthColor};
use crate::intent::OpId;
use crate::telemetry::Sensor;
use crate::time::MonoTime;

use super::ops::{Payload, Phase};
use super::{Executor, LinkStatus, Out};

/// The pre-flight gate's state: peers' health, the gate problems already
/// said, the BIT's outcome and the operator's launch.
#[derive(Clone, Debug)]
pub(super) struct Gate {
    pub(super) peers: BTreeMap<Component, ComponentHealth>,
    /// Health-gate problems already alerted, so each is said once.
    pub(super) alerted: BTreeSet<GateIssue>,
    /// A DEGRADED BIT report waiting for the operator's acknowledgement.
    pub(super) bit_awaiting_ack: Option<String>,
    /// BIT_OK was reached (by PASS or an acknowledged DEGRADED).
    pub(super) bit_passed: bool,
    /// The operator's Launch was accepted (or the policy is Auto).
    pub(super) launch_granted: bool,
}

impl Gate {
    pub(super) fn new(launch_granted: bool) -> Gate {
        Gate {
            peers: BTreeMap::new(),
            alerted: BTreeSet::new(),
            bit_awaiting_ack: None,
            bit_passed: false,
            launch_granted,
        }
    }
}

/// Why the pre-takeoff health gate does not pass.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum GateIssue {
    NoSysStatus,
    NoGpsTime,
    UnhealthySensors(Vec<Sensor>),
    BatteryUnknown,
    BatteryLow,
    PeerRed(Component),
    /// Reported so the operator knows, never holds the gate.
    NotBlocking(Vec<Sensor>),
}

impl GateIssue {
    fn blocks(&self) -> bool {
        !matches!(self, GateIssue::NotBlocking(_))
    }
}

impl Executor {
    pub(super) fn check_health_gate(&mut self, now: MonoTime, out: &mut Out) {
        if !self.vehicle.telemetry_seen {
            return;
        }
        if self.adoption.pending {
            // Not yet known whether this is a flight to adopt.
            return;
        }
        let issues = self.gate_issues();
        for (issue, message) in &issues {
            if !self.gate.alerted.contains(issue) {
                let severity = if issue.blocks() {
                    AlertSeverity::Warning
                } else {
                    AlertSeverity::Info
                };
                self.alert(
                    severity,
                    AlertKind::HealthGate,
                    format!("health gate: {message}"),
                    out,
                );
            }
        }
        if !issues.iter().any(|(i, _)| i.blocks()) {
            self.gate.alerted.clear();
            self.enter(FlightState::HealthOk, now, out);
            return;
        }
        self.gate.alerted = issues.into_iter().map(|(i, _)| i).collect();
    }

    fn gate_issues(&self) -> Vec<(GateIssue, String)> {
        let t = &self.vehicle.telemetry;
        let mut issues = Vec::new();
        if !t.sys_status_seen {
            issues.push((
                GateIssue::NoSysStatus,
                "no SYS_STATUS from the autopilot yet".to_string(),
            ));
        }
        let (blocking, other): (Vec<Sensor>, Vec<Sensor>) =
            t.unhealthy_sensors.iter().partition(|s| s.blocks_takeoff());
        let names = |sensors: &[Sensor]| {
            sensors
                .iter()
                .map(|s| s.name())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if !blocking.is_empty() {
            let message = format!("unhealthy: {}", names(&blocking));
            issues.push((GateIssue::UnhealthySensors(blocking), message));
        }
        if !other.is_empty() {
            let message = format!(
                "reported unhealthy, not needed for flight (not blocking): {}",
                names(&other)
            );
            issues.push((GateIssue::NotBlocking(other), message));
        }
        if t.gps_time_unix_ms.is_none() {
            // The BIT binds the wall clock to GPS time; without it the BIT
            // can only fail, so the gate waits for it like for the sensors.
            issues.push((
                GateIssue::NoGpsTime,
                "no GPS time from the autopilot yet (SYSTEM_TIME)".to_string(),
            ));
        }
        let min_pct = self.cfg.battery.takeoff_min_pct;
        match t.battery_remaining_pct {
            None => issues.push((
                GateIssue::BatteryUnknown,
                "battery remaining not reported".to_string(),
            )),
            Some(pct) if pct.is_nan() || pct < min_pct => issues.push((
                GateIssue::BatteryLow,
                format!("battery {pct:.0} % is below the take-off minimum of {min_pct:.0} %"),
            )),
            Some(_) => {}
        }
        for h in self
            .gate
            .peers
            .values()
            .filter(|h| h.color == HealthColor::Red)
        {
            issues.push((
                GateIssue::PeerRed(h.component),
                format!(
                    "{} is red: {}",
                    h.component,
                    h.reason.as_deref().unwrap_or("no reason given")
                ),
            ));
        }
        issues
    }

    /// A plane's added landing gets the approach its parameters call for,
    /// turned into the forecast wind where it fits, before the BIT judges
    /// the plan (and before it is uploaded).
    fn size_approach(&mut self, env: &BitEnvironment) {
        if self.cfg.variant != Variant::FixedWing {
            return;
        }
        let Some(leg) = crate::mission::build::added_approach_leg(&self.progress.plan) else {
            return;
        };
        let height_m = leg.height_m;
        let sized = env
            .autopilot_params
            .contains_key(crate::mission::landing::TECS_SINK_MAX)
            .then(|| crate::mission::landing::approach(&env.autopilot_params, height_m).ok())
            .flatten();
        if sized.is_none() && self.cfg.landing.wind.is_none() {
            return;
        }
        self.progress.plan = Arc::new(super::plan_for(
            &self.cfg,
            &self.progress.original,
            sized.as_ref(),
        ));
        self.landing.approach = sized;
    }

    pub(super) fn on_bit_environment(
        &mut self,
        now: MonoTime,
        id: OpId,
        env: &BitEnvironment,
        out: &mut Out,
    ) {
        if self.vehicle.link != LinkStatus::Up {
            return;
        }
        let awaited = self.ops.op.as_ref().is_some_and(|op| {
            op.id == id && matches!(op.payload, Payload::RequestBit) && op.phase != Phase::Backoff
        });
        if self.state != FlightState::HealthOk || !awaited {
            self.counters.late();
            return;
        }
        self.size_approach(env);
        let inputs = BitInputs {
            now,
            last_autopilot_heartbeat: self.vehicle.last_telemetry_at,
            telemetry: &self.vehicle.telemetry,
            autopilot: self.vehicle.autopilot,
            variant: self.cfg.variant,
            mission: Some(&self.progress.original),
            plan: Some(&self.progress.plan),
            mission_limits: &self.cfg.mission_limits,
            landing: &self.cfg.landing,
            env,
        };
        let report = bit::evaluate(&inputs, &self.cfg.bit, &self.cfg.battery);
        out.push(Output::Notice(Notice::BitReported(report.clone())));
        match report.overall() {
            BitVerdict::Pass => {
                self.ops.op = None;
                self.enter(FlightState::BitOk, now, out);
            }
            BitVerdict::Degraded => {
                self.ops.op = None;
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::BitDegraded,
                    format!("pre-flight BIT DEGRADED; waiting for a signed operator acknowledgement\n{report}"),
                    out,
                );
                self.gate.bit_awaiting_ack = Some(report.to_string());
            }
            BitVerdict::Fail => {
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::BitFailed,
                    format!("pre-flight BIT FAIL\n{report}"),
                    out,
                );
                let failed = report
                    .failures()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join("; ");
                self.op_failed_answer(now, format!("BIT FAIL: {failed}"), out);
            }
        }
    }
}
