//! The executor state machine: `(state, event, now) -> (state, commands)`.
//!
//! One [`Executor`] supervises one mission from the first heartbeat to DONE.
//! Each [`Executor::step`] first folds the event into what the executor knows
//! (telemetry, answers, operator intent), then re-evaluates every rule
//! against `now`: failsafe ladders, command deadlines and retries, and the
//! condition that moves the current state on. Re-evaluating on every step
//! (the shell ticks at ~10 Hz) means a rule never depends on an event
//! arriving in a particular order, and deadlines need no timers.
//!
//! Commands that move the lifecycle on (set mode, arm, take off, upload, set
//! current, start landing, the BIT request) are *operations*: sent, answered
//! or timed out, retried with the configured backoff, and given up for good
//! after the last attempt, which halts the executor with health red until an
//! operator abort. Failsafe commands (RTL, land) are not operations: they are
//! sent when the combined ladder action escalates past what has already been
//! commanded, and re-sent, a bounded number of times, only when the
//! autopilot's mode shows they were not obeyed.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Duration;

use crate::bit::{self, BitEnvironment, BitInputs, BitVerdict};
use crate::executor::adopt::{self, Adoption};
use crate::executor::commands::{
    Alert, AlertKind, AlertSeverity, AuditRecord, Command, CommandKind,
};
use crate::executor::config::{ExecutorConfig, LaunchPolicy};
use crate::executor::events::{
    CommandOutcome, Event, OperatorAction, OperatorCommand, SyncOutcome, TargetFollowEvent,
    UploadOutcome,
};
use crate::executor::metrics::{ExecutorMetrics, Transition};
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::{BatteryOverride, FailsafeAction, FailsafeInputs, Failsafes};
use crate::geofence::FenceSet;
use crate::health::{Component, ComponentHealth, HealthColor};
use crate::mission::build::{
    build_plan, first_nav_index_from, landing_index, reached_navigation_index,
};
use crate::mission::{Mission, MissionPlan, PlanItem};
use crate::patch::{self, PatchRejected};
use crate::position::{AltFrame, Location};
use crate::telemetry::{AutopilotKind, FlightMode, LandedState, Sensor, Telemetry};
use crate::time::MonoTime;

/// The mission executor. See the module documentation.
#[derive(Clone, Debug)]
pub struct Executor {
    cfg: ExecutorConfig,
    fences: FenceSet,
    original: Mission,
    /// The plan believed to be on board (the one `mission_current` indexes).
    plan: Arc<MissionPlan>,
    state: FlightState,
    state_since: MonoTime,
    /// The `now` of the latest step.
    last_step: MonoTime,
    link: LinkStatus,
    autopilot: Option<AutopilotKind>,
    telemetry: Telemetry,
    telemetry_seen: bool,
    /// When the latest telemetry arrived: the freshness of the autopilot
    /// link for the BIT.
    last_telemetry_at: Option<MonoTime>,
    /// The first telemetry after the first link up that can tell an armed
    /// vehicle in the air from one on the ground decides adoption.
    adoption_pending: bool,
    /// Decide adoption with whatever telemetry there is after this: a
    /// link can come up on a HEARTBEAT (armed, mode) long before the
    /// position and landed state it asked for arrive.
    adoption_deadline: Option<MonoTime>,
    peers: BTreeMap<Component, ComponentHealth>,
    /// Health-gate problems already alerted, so each is said once.
    gate_alerted: BTreeSet<GateIssue>,
    /// A DEGRADED BIT report waiting for the operator's acknowledgement.
    bit_awaiting_ack: Option<String>,
    /// BIT_OK was reached (by PASS or an acknowledged DEGRADED).
    bit_passed: bool,
    /// The operator's Launch was accepted (or the policy is Auto).
    launch_granted: bool,
    op: Option<Op>,
    /// Set when an operation ran out of retries.
    halted: Option<String>,
    failsafes: Failsafes,
    fs: FailsafeCommand,
    /// Fixed-wing: a failsafe RTL was sent; jump to the landing sequence as
    /// soon as the autopilot shows it took the RTL.
    fw_landing_pending: bool,
    /// Fixed-wing: the landing sequence is being flown.
    landing_started: bool,
    following: bool,
    /// Index into `original.waypoints` of the first waypoint not yet reached.
    next_waypoint: usize,
    mission_current: Option<u16>,
    sync_deadline: Option<MonoTime>,
    adopted: bool,
    /// Adopted under a pilot: upload, then wait for the pilot to pick AUTO.
    wait_for_pilot_auto: bool,
    health: HealthColor,
    health_reason: String,
    transition_failures_by_state: BTreeMap<FlightState, u32>,
    retry_counts: BTreeMap<Transition, u32>,
    last_failure: BTreeMap<Transition, String>,
    failsafe_resends: u32,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum LinkStatus {
    NeverUp,
    Up,
    Lost,
}

/// What the failsafe side has commanded this flight.
#[derive(Clone, Debug, Default)]
struct FailsafeCommand {
    /// The most severe of RTL / Land commanded (by a ladder or the operator).
    commanded: FailsafeAction,
    /// When it was last sent, for the obedience check.
    sent_at: MonoTime,
    resends: u32,
    gave_up: bool,
    /// Whether it was sent to the autopilot, or absorbed because the vehicle
    /// was already landing.
    sent: bool,
}

/// A lifecycle command in flight, with its retry bookkeeping.
#[derive(Clone, Debug)]
struct Op {
    transition: Transition,
    payload: Payload,
    retry: crate::retry::RetryState,
    phase: Phase,
}

#[derive(Clone, Debug)]
enum Payload {
    Command(Command),
    Upload {
        plan: Arc<MissionPlan>,
        purpose: UploadPurpose,
    },
    RequestBit,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum UploadPurpose {
    /// The mission itself, before (or, when adopting, instead of) take-off.
    Initial,
    /// A middle-waypoint or resume patch: set current to this item after.
    Patch { set_current: u16 },
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Phase {
    /// Sent; waiting for the answer until `deadline`.
    Answer { deadline: MonoTime },
    /// Accepted; waiting until `deadline` for telemetry to show the effect.
    Effect { deadline: MonoTime },
    /// Failed; the retry is due at the RetryState's next attempt time.
    Backoff,
}

/// Why the pre-takeoff health gate does not pass.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum GateIssue {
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

type Out = Vec<Command>;

/// How long after the first link up adoption waits for telemetry that can
/// tell an armed vehicle in the air from one on the ground.
const ADOPTION_EVIDENCE_WAIT: Duration = Duration::from_secs(5);

impl Executor {
    /// An executor for `mission` on the configured variant, in DISCONNECTED.
    ///
    /// `mission` must have passed [`crate::mission::validate`]; the plan is
    /// built from it here so the first upload needs no further work.
    pub fn new(cfg: ExecutorConfig, mission: Mission, now: MonoTime) -> Executor {
        let fences = FenceSet::new(&mission.fences);
        let plan = Arc::new(build_plan(&mission, cfg.variant));
        let failsafes = Failsafes::new(cfg.failsafe(), now);
        let launch_granted = cfg.launch == LaunchPolicy::Auto;
        Executor {
            cfg,
            fences,
            original: mission,
            plan,
            state: FlightState::Disconnected,
            state_since: now,
            last_step: now,
            link: LinkStatus::NeverUp,
            autopilot: None,
            telemetry: Telemetry::default(),
            telemetry_seen: false,
            last_telemetry_at: None,
            adoption_pending: true,
            adoption_deadline: None,
            peers: BTreeMap::new(),
            gate_alerted: BTreeSet::new(),
            bit_awaiting_ack: None,
            bit_passed: false,
            launch_granted,
            op: None,
            halted: None,
            failsafes,
            fs: FailsafeCommand::default(),
            fw_landing_pending: false,
            landing_started: false,
            following: false,
            next_waypoint: 0,
            mission_current: None,
            sync_deadline: None,
            adopted: false,
            wait_for_pilot_auto: false,
            health: HealthColor::Green,
            health_reason: "starting".to_string(),
            transition_failures_by_state: BTreeMap::new(),
            retry_counts: BTreeMap::new(),
            last_failure: BTreeMap::new(),
            failsafe_resends: 0,
        }
    }

    /// Feed one event at `now`; returns the commands to carry out, in order.
    pub fn step(&mut self, now: MonoTime, event: Event) -> Vec<Command> {
        let mut out = Vec::new();
        self.last_step = self.last_step.max(now);
        if self.state == FlightState::Done {
            if let Event::Operator(cmd) = event {
                self.audit(&cmd, false, "the mission is DONE".to_string(), &mut out);
            }
            return out;
        }
        self.on_event(now, event, &mut out);
        self.advance(now, &mut out);
        self.update_health(&mut out);
        out
    }

    pub fn state(&self) -> FlightState {
        self.state
    }

    pub fn variant(&self) -> Variant {
        self.cfg.variant
    }

    pub fn config(&self) -> &ExecutorConfig {
        &self.cfg
    }

    pub fn health(&self) -> HealthColor {
        self.health
    }

    /// The mission as loaded (not patched).
    pub fn mission(&self) -> &Mission {
        &self.original
    }

    /// The plan believed to be on board.
    pub fn plan(&self) -> &Arc<MissionPlan> {
        &self.plan
    }

    /// BIT_OK has been reached on this flight (never true for an adopted
    /// flight that skipped the BIT).
    pub fn bit_passed(&self) -> bool {
        self.bit_passed
    }

    pub fn adopted(&self) -> bool {
        self.adopted
    }

    /// Target-follow is in progress (only ever in FLY_MISSION).
    pub fn following_target(&self) -> bool {
        self.following
    }

    /// The reason the executor halted after a transition ran out of retries.
    pub fn halted(&self) -> Option<&str> {
        self.halted.as_deref()
    }

    /// The most severe failsafe action commanded (or absorbed) this flight.
    pub fn failsafe_commanded(&self) -> FailsafeAction {
        self.fs.commanded
    }

    pub fn failsafes(&self) -> &Failsafes {
        &self.failsafes
    }

    /// Whether the failsafe ladders are enforced right now: the autopilot
    /// link is up, the lifecycle is at ARMED / WAIT_AUTO or later, and the
    /// vehicle is in the air.
    pub fn failsafes_active(&self) -> bool {
        self.link == LinkStatus::Up
            && matches!(
                self.state,
                FlightState::Armed
                    | FlightState::TakeOff
                    | FlightState::MissionUploaded
                    | FlightState::WaitAuto
                    | FlightState::FlyMission
                    | FlightState::Land
            )
            && adopt::is_airborne(&self.telemetry, self.cfg.airborne_alt_m)
    }

    /// The MAVLink link to the autopilot is down and the machine is paused.
    pub fn autopilot_link_lost(&self) -> bool {
        self.link == LinkStatus::Lost
    }

    /// Attempts made so far by the operation in flight, if any.
    pub fn pending_attempts(&self) -> Option<(Transition, u32)> {
        self.op
            .as_ref()
            .map(|op| (op.transition, op.retry.attempts()))
    }

    /// The autopilot parameters the BIT needs read into
    /// [`BitEnvironment::autopilot_params`] for this plan.
    pub fn bit_params_wanted(&self) -> Vec<&'static str> {
        bit::params::wanted(self.autopilot, &self.plan)
    }

    /// Index into the mission's waypoints of the first one not yet reached.
    pub fn next_waypoint_index(&self) -> usize {
        self.next_waypoint
    }

    pub fn metrics_at(&self, now: MonoTime) -> ExecutorMetrics {
        ExecutorMetrics {
            variant: self.cfg.variant,
            state: self.state,
            state_duration_ms: u64::try_from(now.saturating_since(self.state_since).as_millis())
                .unwrap_or(u64::MAX),
            transition_failures_by_state: self.transition_failures_by_state.clone(),
            geofence_violations: self.failsafes.geofence().violations(),
            retry_counts: self.retry_counts.clone(),
            last_failure: self.last_failure.clone(),
            failsafe_resends: self.failsafe_resends,
            adopted: self.adopted,
            halted: self.halted.clone(),
            autopilot_link_lost: self.link == LinkStatus::Lost,
            health: self.health,
            health_reason: self.health_reason.clone(),
        }
    }

    /// The metrics with `state_duration_ms` as of the latest step.
    pub fn metrics(&self) -> ExecutorMetrics {
        self.metrics_at(self.last_step)
    }

    // ----- events -------------------------------------------------------

    fn on_event(&mut self, now: MonoTime, event: Event, out: &mut Out) {
        match event {
            Event::Tick => {}
            Event::AutopilotLinkUp { autopilot } => self.on_link_up(now, autopilot, out),
            Event::AutopilotLinkLost => self.on_link_lost(out),
            Event::Telemetry(t) => self.on_telemetry(now, *t, out),
            Event::WaypointReached { plan_index } => self.on_waypoint_reached(now, plan_index, out),
            Event::CommandFinished { command, outcome } => {
                self.on_command_finished(now, command, outcome, out)
            }
            Event::MissionUploadFinished { outcome } => self.on_upload_finished(now, outcome, out),
            Event::PeerHealth(h) => {
                self.peers.insert(h.component, h);
            }
            Event::BitEnvironment(env) => self.on_bit_environment(now, &env, out),
            Event::OperatorHeartbeat => self.failsafes.operator_heartbeat(now),
            Event::Operator(cmd) => self.on_operator(now, cmd, out),
            Event::MiddleWaypointHint { hint_id, target } => {
                self.on_hint(now, hint_id, target, out)
            }
            Event::TargetFollow(e) => self.on_target_follow(now, e, out),
            Event::PostFlightSync(outcome) => self.on_sync(now, outcome, out),
        }
    }

    fn on_link_up(&mut self, now: MonoTime, autopilot: AutopilotKind, out: &mut Out) {
        self.autopilot = Some(autopilot);
        match self.link {
            LinkStatus::NeverUp => {
                self.link = LinkStatus::Up;
                self.adoption_deadline = Some(now + ADOPTION_EVIDENCE_WAIT);
                self.enter(FlightState::Connected, now, out);
            }
            LinkStatus::Lost => {
                self.link = LinkStatus::Up;
                // Resume where we were. An answer lost with the link will not
                // come: give the operation in flight a fresh deadline.
                let timeout = self.op.as_ref().map(|op| self.timeout_of(op.transition));
                if let (Some(op), Some(timeout)) = (self.op.as_mut(), timeout)
                    && matches!(op.phase, Phase::Answer { .. } | Phase::Effect { .. })
                {
                    op.phase = Phase::Answer {
                        deadline: now + timeout,
                    };
                }
                self.alert(
                    AlertSeverity::Info,
                    AlertKind::AutopilotLink,
                    format!("autopilot link is back; resuming in {}", self.state),
                    out,
                );
            }
            LinkStatus::Up => {}
        }
    }

    fn on_link_lost(&mut self, out: &mut Out) {
        if self.link != LinkStatus::Up {
            return;
        }
        self.link = LinkStatus::Lost;
        self.alert(
            AlertSeverity::Critical,
            AlertKind::AutopilotLink,
            format!("MAVLink link to the autopilot lost in {}; the autopilot's own failsafe is in charge", self.state),
            out,
        );
    }

    fn on_telemetry(&mut self, now: MonoTime, t: Telemetry, out: &mut Out) {
        if self.link != LinkStatus::Up {
            return;
        }
        let previous_current = self.mission_current;
        self.telemetry = t;
        self.telemetry_seen = true;
        self.last_telemetry_at = Some(now);
        let waited_long_enough = self.adoption_deadline.is_some_and(|d| now >= d);
        if self.adoption_pending
            && (adopt::can_tell_airborne(&self.telemetry) || waited_long_enough)
        {
            self.adoption_pending = false;
            if self.state == FlightState::Connected {
                self.adopt(now, out);
            }
        }
        if let Some(current) = self.telemetry.mission_current
            && previous_current != Some(current)
        {
            self.mission_current = Some(current);
            self.on_mission_current(current, out);
        }
        if self.fw_landing_pending && self.telemetry.mode == Some(FlightMode::Rtl) {
            self.begin_fw_landing(now, out);
        }
    }

    fn on_mission_current(&mut self, current: u16, out: &mut Out) {
        let waypoint_id = self
            .plan
            .items
            .get(usize::from(current))
            .and_then(PlanItem::waypoint_id);
        if let Some(index) = waypoint_id.and_then(|id| self.original_index(id)) {
            self.next_waypoint = index;
        }
        if matches!(self.state, FlightState::FlyMission | FlightState::Land) {
            out.push(Command::MissionProgress {
                plan_index: current,
                waypoint_id,
            });
        }
    }

    fn original_index(&self, waypoint_id: u32) -> Option<usize> {
        self.original
            .waypoints
            .iter()
            .position(|w| w.id == waypoint_id)
    }

    fn on_waypoint_reached(&mut self, now: MonoTime, plan_index: u16, out: &mut Out) {
        if self.link != LinkStatus::Up || self.state != FlightState::FlyMission {
            return;
        }
        let reached = reached_navigation_index(&self.plan, plan_index, self.mission_current);
        let item = reached.and_then(|i| self.plan.items.get(usize::from(i)));
        if let Some(index) = item
            .and_then(PlanItem::waypoint_id)
            .and_then(|id| self.original_index(id))
        {
            self.next_waypoint = self.next_waypoint.max(index + 1);
        }
        let is_last = usize::from(plan_index) + 1 >= self.plan.items.len();
        let has_land = self
            .plan
            .items
            .iter()
            .any(|i| matches!(i, PlanItem::Land { .. }));
        if is_last
            && !has_land
            && self.cfg.variant == Variant::Multirotor
            && !self.patch_in_progress()
        {
            out.push(Command::Land);
            self.enter(FlightState::Land, now, out);
        }
    }

    fn on_command_finished(
        &mut self,
        now: MonoTime,
        command: CommandKind,
        outcome: CommandOutcome,
        out: &mut Out,
    ) {
        if self.link != LinkStatus::Up {
            return;
        }
        if command == CommandKind::ReturnToLaunch
            && outcome == CommandOutcome::Accepted
            && self.fw_landing_pending
        {
            self.begin_fw_landing(now, out);
            return;
        }
        let Some(op) = &self.op else { return };
        let Payload::Command(sent) = &op.payload else {
            return;
        };
        if sent.kind() != Some(command) {
            return;
        }
        if command == CommandKind::Takeoff
            && outcome != CommandOutcome::Accepted
            && self.takeoff_under_way()
        {
            // The ACCEPTED answer was lost and the resend came too late:
            // ArduCopter refuses NAV_TAKEOFF once it is climbing. The climb
            // is the answer that counts.
            self.op_accepted(now, out);
            return;
        }
        match outcome {
            CommandOutcome::Accepted => self.op_accepted(now, out),
            CommandOutcome::Denied { reason } => {
                let reason =
                    reason.map_or_else(|| "denied".to_string(), |r| format!("denied: {r}"));
                self.op_failed_answer(now, reason, out);
            }
            CommandOutcome::TimedOut => {
                self.op_failed_answer(now, "no COMMAND_ACK".to_string(), out)
            }
            CommandOutcome::Failed { reason } => {
                self.op_failed_answer(now, format!("failed: {reason}"), out)
            }
        }
    }

    fn on_upload_finished(&mut self, now: MonoTime, outcome: UploadOutcome, out: &mut Out) {
        if self.link != LinkStatus::Up {
            return;
        }
        let Some(op) = &self.op else { return };
        if !matches!(op.payload, Payload::Upload { .. }) {
            return;
        }
        match outcome {
            UploadOutcome::Verified => self.op_accepted(now, out),
            UploadOutcome::Rejected { reason } => {
                self.op_failed_answer(now, format!("rejected: {reason}"), out)
            }
            UploadOutcome::TimedOut => {
                self.op_failed_answer(now, "upload timed out".to_string(), out)
            }
        }
    }

    fn on_bit_environment(&mut self, now: MonoTime, env: &BitEnvironment, out: &mut Out) {
        if self.state != FlightState::HealthOk || self.link != LinkStatus::Up {
            return;
        }
        let Some(op) = &self.op else { return };
        if !matches!(op.payload, Payload::RequestBit) || op.phase == Phase::Backoff {
            return;
        }
        let inputs = BitInputs {
            now,
            last_autopilot_heartbeat: self.last_telemetry_at,
            telemetry: &self.telemetry,
            autopilot: self.autopilot,
            mission: Some(&self.original),
            plan: Some(&self.plan),
            mission_limits: &self.cfg.mission_limits,
            env,
        };
        let report = bit::evaluate(&inputs, &self.cfg.bit, &self.cfg.battery);
        match report.overall() {
            BitVerdict::Pass => {
                self.op = None;
                self.enter(FlightState::BitOk, now, out);
            }
            BitVerdict::Degraded => {
                self.op = None;
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::BitDegraded,
                    format!("pre-flight BIT DEGRADED; waiting for a signed operator acknowledgement\n{report}"),
                    out,
                );
                self.bit_awaiting_ack = Some(report.to_string());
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

    fn on_operator(&mut self, now: MonoTime, cmd: OperatorCommand, out: &mut Out) {
        let verdict: Result<String, String> = match &cmd.action {
            OperatorAction::Launch => self.operator_launch(),
            OperatorAction::AcknowledgeDegraded => self.operator_ack(now, out),
            OperatorAction::OverrideBattery { floor_pct } => {
                let o = BatteryOverride {
                    operator_id: cmd.operator_id.clone(),
                    rationale: cmd.rationale.clone(),
                    granted_at: now,
                    floor_pct: *floor_pct,
                };
                match self.failsafes.apply_battery_override(o) {
                    Ok(()) => Ok(format!(
                        "battery floor lowered to {floor_pct} % for this flight"
                    )),
                    Err(e) => Err(e.to_string()),
                }
            }
            OperatorAction::Abort => self.operator_abort(now, out),
            OperatorAction::ReturnToLaunch => self.operator_rtl(now, out),
        };
        match verdict {
            Ok(reason) => self.audit(&cmd, true, reason, out),
            Err(reason) => {
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::OperatorCommandRejected,
                    format!(
                        "{:?} from {} refused: {reason}",
                        cmd.action, cmd.operator_id
                    ),
                    out,
                );
                self.audit(&cmd, false, reason, out);
            }
        }
    }

    fn operator_launch(&mut self) -> Result<String, String> {
        if self.cfg.variant == Variant::FixedWing {
            return Err("a fixed-wing is armed and launched by its pilot in AUTO".to_string());
        }
        if self.launch_granted {
            return Err("launch already granted".to_string());
        }
        if self.halted.is_some() {
            return Err("the executor is halted; abort first".to_string());
        }
        match self.state {
            FlightState::BitOk => {
                self.launch_granted = true;
                Ok("arming and taking off".to_string())
            }
            s => Err(format!("launch is only accepted in BIT_OK, not in {s}")),
        }
    }

    fn operator_ack(&mut self, now: MonoTime, out: &mut Out) -> Result<String, String> {
        if self.state != FlightState::HealthOk {
            return Err(format!(
                "no DEGRADED BIT report to acknowledge in {}",
                self.state
            ));
        }
        match self.bit_awaiting_ack.take() {
            Some(report) => {
                self.enter(FlightState::BitOk, now, out);
                Ok(format!("DEGRADED BIT acknowledged:\n{report}"))
            }
            None => Err("no DEGRADED BIT report is waiting for acknowledgement".to_string()),
        }
    }

    fn operator_abort(&mut self, now: MonoTime, out: &mut Out) -> Result<String, String> {
        if matches!(self.state, FlightState::PostFlightSync | FlightState::Done) {
            return Err(format!("the flight is already over ({})", self.state));
        }
        if self.link == LinkStatus::Lost {
            return Err("the autopilot link is down; its own failsafe is in charge".to_string());
        }
        self.halted = None;
        self.launch_granted = false;
        if adopt::is_airborne(&self.telemetry, self.cfg.airborne_alt_m) {
            if self.state == FlightState::Land {
                return Ok("already landing".to_string());
            }
            self.command_failsafe(FailsafeAction::Rtl, "operator abort".to_string(), now, out);
            return Ok("returning to launch, then landing".to_string());
        }
        self.op = None;
        if self.telemetry.armed {
            if self.cfg.variant == Variant::Multirotor {
                out.push(Command::Land);
            }
            self.enter(FlightState::Land, now, out);
            Ok("armed on the ground: landing mode, waiting for disarm".to_string())
        } else {
            self.enter(FlightState::PostFlightSync, now, out);
            Ok("mission aborted on the ground".to_string())
        }
    }

    fn operator_rtl(&mut self, now: MonoTime, out: &mut Out) -> Result<String, String> {
        if self.link != LinkStatus::Up {
            return Err("the autopilot link is not up".to_string());
        }
        if !adopt::is_airborne(&self.telemetry, self.cfg.airborne_alt_m) {
            return Err("the vehicle is not in the air".to_string());
        }
        self.halted = None;
        if self.state == FlightState::Land || self.fs.commanded >= FailsafeAction::Rtl {
            return Ok("already returning or landing".to_string());
        }
        self.command_failsafe(FailsafeAction::Rtl, "operator RTL".to_string(), now, out);
        Ok("returning to launch".to_string())
    }

    fn on_hint(&mut self, now: MonoTime, hint_id: u64, target: Location, out: &mut Out) {
        let result = self.try_hint(now, target, out);
        if let Err(reason) = &result {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::HintRejected,
                format!(
                    "middle waypoint {hint_id} refused: {reason}; the mission goes on unchanged"
                ),
                out,
            );
        }
        out.push(Command::HintResolved { hint_id, result });
    }

    fn try_hint(
        &mut self,
        now: MonoTime,
        target: Location,
        out: &mut Out,
    ) -> Result<(), PatchRejected> {
        if self.state != FlightState::FlyMission {
            return Err(PatchRejected::NotFlyingMission {
                state: self.state.as_str(),
            });
        }
        if self.halted.is_some() {
            return Err(PatchRejected::Halted);
        }
        if self.following {
            return Err(PatchRejected::FollowingTarget);
        }
        if self.link != LinkStatus::Up || self.patch_in_progress() {
            return Err(PatchRejected::UploadInProgress);
        }
        let current = self.current_location().ok_or(PatchRejected::NoPosition)?;
        let patched = patch::insert_middle_waypoint(
            &self.original,
            self.next_waypoint,
            current,
            target,
            &self.fences,
            &self.cfg.mission_limits,
        )?;
        self.start_patch_upload(now, &patched, out);
        Ok(())
    }

    fn on_target_follow(&mut self, now: MonoTime, e: TargetFollowEvent, out: &mut Out) {
        match e {
            TargetFollowEvent::Started => {
                if self.state != FlightState::FlyMission || self.link != LinkStatus::Up {
                    self.alert(
                        AlertSeverity::Warning,
                        AlertKind::TargetFollowRejected,
                        format!(
                            "target-follow refused: only allowed in FLY_MISSION, not in {}",
                            self.state
                        ),
                        out,
                    );
                    return;
                }
                if !self.following {
                    self.following = true;
                    self.failsafes.set_target_follow(true, now);
                }
            }
            TargetFollowEvent::Released | TargetFollowEvent::Lost | TargetFollowEvent::TimedOut => {
                if !self.following {
                    return;
                }
                self.stop_following(now);
                if self.state != FlightState::FlyMission || self.link != LinkStatus::Up {
                    return;
                }
                let Some(current) = self.current_location() else {
                    self.alert(
                        AlertSeverity::Critical,
                        AlertKind::PatchFailed,
                        "target-follow ended but there is no position to resume from".to_string(),
                        out,
                    );
                    return;
                };
                match patch::resume_after_follow(
                    &self.original,
                    self.next_waypoint,
                    current,
                    &self.fences,
                    &self.cfg.mission_limits,
                ) {
                    Ok(resumed) => {
                        self.op = None;
                        self.start_patch_upload(now, &resumed, out);
                    }
                    Err(reason) => self.alert(
                        AlertSeverity::Critical,
                        AlertKind::PatchFailed,
                        format!(
                            "target-follow ended ({e:?}) but the route cannot be resumed: {reason}"
                        ),
                        out,
                    ),
                }
            }
        }
    }

    fn stop_following(&mut self, now: MonoTime) {
        if self.following {
            self.following = false;
            self.failsafes.set_target_follow(false, now);
        }
    }

    fn on_sync(&mut self, now: MonoTime, outcome: SyncOutcome, out: &mut Out) {
        if self.state != FlightState::PostFlightSync {
            return;
        }
        if let SyncOutcome::Persisted { reason } = outcome {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::PostFlightSync,
                format!("post-flight MapObjects push not delivered ({reason}); the diff is kept for a later start"),
                out,
            );
        }
        self.enter(FlightState::Done, now, out);
    }

    // ----- rules re-evaluated every step --------------------------------

    fn advance(&mut self, now: MonoTime, out: &mut Out) {
        if self.link != LinkStatus::Up {
            if self.state == FlightState::PostFlightSync {
                self.check_sync_deadline(now, out);
            }
            return;
        }
        self.run_failsafes(now, out);
        self.drive_op(now, out);
        self.progress(now, out);
    }

    fn progress(&mut self, now: MonoTime, out: &mut Out) {
        // A halted machine makes no further attempts, but a vehicle sent
        // home after the give-up is still followed down to DONE.
        if self.halted.is_some() && self.state != FlightState::Land {
            return;
        }
        match self.state {
            FlightState::Disconnected | FlightState::Done => {}
            FlightState::Connected => self.check_health_gate(now, out),
            FlightState::HealthOk => {}
            FlightState::BitOk => {
                if self.op.is_none() {
                    match self.cfg.variant {
                        Variant::Multirotor if self.launch_granted => {
                            self.start_op(now, Transition::SetModeGuided, out);
                        }
                        Variant::Multirotor => {}
                        Variant::FixedWing => self.start_initial_upload(now, out),
                    }
                }
            }
            FlightState::Armed => {
                if self.op.is_none() && self.launch_granted {
                    self.start_op(now, Transition::Takeoff, out);
                }
            }
            FlightState::TakeOff => {}
            FlightState::MissionUploaded => {
                if self.wait_for_pilot_auto
                    && self.op.is_none()
                    && self.telemetry.mode == Some(FlightMode::Auto)
                {
                    self.enter(FlightState::FlyMission, now, out);
                }
            }
            FlightState::WaitAuto => {
                if self.telemetry.armed && self.telemetry.mode == Some(FlightMode::Auto) {
                    self.enter(FlightState::FlyMission, now, out);
                }
            }
            FlightState::FlyMission => {
                if !self.patch_in_progress()
                    && let (Some(current), Some(landing)) = (
                        self.mission_current,
                        landing_index(&self.plan, self.cfg.variant),
                    )
                    && current >= landing
                    && usize::from(current) < self.plan.items.len()
                    && self.telemetry.mode == Some(FlightMode::Auto)
                {
                    if self.cfg.variant == Variant::FixedWing {
                        self.landing_started = true;
                    }
                    self.enter(FlightState::Land, now, out);
                }
            }
            FlightState::Land => {
                let on_ground = matches!(
                    self.telemetry.landed,
                    LandedState::OnGround | LandedState::Unknown
                );
                if !self.telemetry.armed && on_ground && self.telemetry_seen {
                    self.enter(FlightState::PostFlightSync, now, out);
                }
            }
            FlightState::PostFlightSync => self.check_sync_deadline(now, out),
        }
    }

    fn check_sync_deadline(&mut self, now: MonoTime, out: &mut Out) {
        if self.sync_deadline.is_some_and(|d| now >= d) {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::PostFlightSync,
                format!(
                    "post-flight MapObjects push gave no answer within {:?}; finishing the mission",
                    self.cfg.post_flight_sync_timeout
                ),
                out,
            );
            self.enter(FlightState::Done, now, out);
        }
    }

    fn check_health_gate(&mut self, now: MonoTime, out: &mut Out) {
        if !self.telemetry_seen {
            return;
        }
        if self.adoption_pending {
            // Not yet known whether this is a flight to adopt.
            return;
        }
        let issues = self.gate_issues();
        for (issue, message) in &issues {
            if !self.gate_alerted.contains(issue) {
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
            self.gate_alerted.clear();
            self.enter(FlightState::HealthOk, now, out);
            return;
        }
        self.gate_alerted = issues.into_iter().map(|(i, _)| i).collect();
    }

    fn gate_issues(&self) -> Vec<(GateIssue, String)> {
        let t = &self.telemetry;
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
        for h in self.peers.values().filter(|h| h.color == HealthColor::Red) {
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

    // ----- failsafes ----------------------------------------------------

    fn run_failsafes(&mut self, now: MonoTime, out: &mut Out) {
        if !self.failsafes_active() {
            return;
        }
        let inputs = FailsafeInputs {
            battery_remaining_pct: self.telemetry.battery_remaining_pct,
            position: self
                .telemetry
                .position
                .map(|p| crate::position::LatLon::new(p.lat_deg, p.lon_deg)),
            fences: &self.fences,
        };
        let decision = self.failsafes.update(&inputs, now);
        let causes = decision
            .causes
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ");
        if decision.action >= FailsafeAction::Rtl && decision.action > self.fs.commanded {
            self.command_failsafe(decision.action, causes, now, out);
        } else if decision.escalated && decision.action == FailsafeAction::Warn {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::OperatorLink,
                format!("failsafe warning: {causes}"),
                out,
            );
        } else if self.fs.commanded >= FailsafeAction::Rtl {
            self.check_obeyed(now, out);
        }
    }

    /// Command RTL or Land (from a ladder or the operator) and enter LAND.
    fn command_failsafe(
        &mut self,
        action: FailsafeAction,
        reason: String,
        now: MonoTime,
        out: &mut Out,
    ) {
        // Landing counts only when it is a return or landing already under
        // way: the mission's own landing in AUTO is no reason to ignore a
        // breach or a battery floor (the approach can still leave the fence).
        let already_landing = self.state == FlightState::Land
            && (self.fs.commanded >= FailsafeAction::Rtl
                || matches!(
                    self.telemetry.mode,
                    Some(FlightMode::Rtl | FlightMode::Land)
                ));
        let fw = self.cfg.variant == Variant::FixedWing;
        let mut sent = true;
        match action {
            FailsafeAction::Rtl if already_landing => sent = false,
            FailsafeAction::Rtl => {
                self.cancel_op();
                out.push(Command::ReturnToLaunch);
                self.fw_landing_pending = fw;
            }
            FailsafeAction::Land if fw => {
                if self.landing_started || self.op_is(Transition::StartLanding) {
                    sent = false;
                } else {
                    self.cancel_op();
                    self.fw_landing_pending = false;
                    self.start_op(now, Transition::StartLanding, out);
                }
            }
            FailsafeAction::Land => {
                if already_landing && self.telemetry.mode == Some(FlightMode::Land) {
                    sent = false;
                } else {
                    self.cancel_op();
                    out.push(Command::Land);
                }
            }
            _ => return,
        }
        self.fs = FailsafeCommand {
            commanded: action,
            sent_at: now,
            resends: 0,
            gave_up: false,
            sent,
        };
        let what = if sent {
            format!("commanding {action}")
        } else {
            format!("{action} wanted; already landing")
        };
        self.alert(
            AlertSeverity::Critical,
            AlertKind::Failsafe,
            format!("failsafe: {what} ({reason})"),
            out,
        );
        self.stop_following(now);
        self.enter(FlightState::Land, now, out);
    }

    fn begin_fw_landing(&mut self, now: MonoTime, out: &mut Out) {
        self.fw_landing_pending = false;
        if !self.landing_started && !self.op_is(Transition::StartLanding) {
            self.cancel_op();
            self.start_op(now, Transition::StartLanding, out);
        }
    }

    /// Re-send the failsafe command if the autopilot's mode shows it was not
    /// taken, at most `failsafe_max_resends` times.
    fn check_obeyed(&mut self, now: MonoTime, out: &mut Out) {
        if !self.fs.sent || self.fs.gave_up || self.op_is(Transition::StartLanding) {
            return;
        }
        let Some(mode) = self.telemetry.mode else {
            return;
        };
        let fw = self.cfg.variant == Variant::FixedWing;
        let landing_auto =
            fw && mode == FlightMode::Auto && (self.landing_started || self.fw_landing_pending);
        let obeyed = match self.fs.commanded {
            FailsafeAction::Rtl => {
                matches!(mode, FlightMode::Rtl | FlightMode::Land) || landing_auto
            }
            FailsafeAction::Land if fw => mode == FlightMode::Land || landing_auto,
            FailsafeAction::Land => mode == FlightMode::Land,
            _ => true,
        };
        if obeyed || now.saturating_since(self.fs.sent_at) < self.cfg.failsafe_resend_after {
            return;
        }
        if self.fs.resends >= self.cfg.failsafe_max_resends {
            self.fs.gave_up = true;
            self.alert(
                AlertSeverity::Critical,
                AlertKind::FailsafeNotObeyed,
                format!(
                    "the autopilot still shows {mode:?} after {} re-sends of {}; not sending again",
                    self.fs.resends, self.fs.commanded
                ),
                out,
            );
            return;
        }
        self.fs.resends += 1;
        self.fs.sent_at = now;
        self.failsafe_resends = self.failsafe_resends.saturating_add(1);
        match self.fs.commanded {
            FailsafeAction::Rtl => out.push(Command::ReturnToLaunch),
            FailsafeAction::Land if fw => out.push(Command::StartLanding),
            _ => out.push(Command::Land),
        }
        self.alert(
            AlertSeverity::Warning,
            AlertKind::FailsafeNotObeyed,
            format!(
                "the autopilot shows {mode:?}, not {}; re-sending ({})",
                self.fs.commanded, self.fs.resends
            ),
            out,
        );
    }

    // ----- operations ---------------------------------------------------

    fn op_is(&self, t: Transition) -> bool {
        self.op.as_ref().is_some_and(|op| op.transition == t)
    }

    fn cancel_op(&mut self) {
        if !self.op_is(Transition::StartLanding) {
            self.op = None;
        }
    }

    /// A patch upload or its set-current is in flight.
    fn patch_in_progress(&self) -> bool {
        self.op.as_ref().is_some_and(|op| {
            matches!(
                op.payload,
                Payload::Upload {
                    purpose: UploadPurpose::Patch { .. },
                    ..
                }
            ) || op.transition == Transition::SetCurrent
        })
    }

    fn timeout_of(&self, t: Transition) -> Duration {
        match t {
            Transition::UploadMission => self.cfg.upload_timeout,
            Transition::RequestBit => self.cfg.bit_timeout,
            _ => self.cfg.command_timeout,
        }
    }

    fn takeoff_alt_m(&self) -> f64 {
        self.original.takeoff_alt_m
    }

    /// `Some(true)` when telemetry shows the operation's effect, `Some(false)`
    /// when it does not yet, `None` for operations with no visible effect.
    fn effect_holds(&self, t: Transition) -> Option<bool> {
        let tel = &self.telemetry;
        match t {
            Transition::SetModeGuided => Some(tel.mode == Some(self.launch_mode())),
            Transition::SetModeAuto => Some(tel.mode == Some(FlightMode::Auto)),
            Transition::Arm => Some(tel.armed),
            Transition::Takeoff => Some(tel.position.is_some_and(|p| {
                tel.armed && p.alt_rel_m >= self.takeoff_alt_m() - self.cfg.takeoff_alt_tolerance_m
            })),
            _ => None,
        }
    }

    /// Whether telemetry shows our take-off happening, whatever the ACK said.
    fn takeoff_under_way(&self) -> bool {
        let t = &self.telemetry;
        t.armed
            && (matches!(t.landed, LandedState::Takeoff | LandedState::InAir)
                || t.position
                    .is_some_and(|p| p.alt_rel_m > self.cfg.airborne_alt_m))
    }

    /// The mode a multirotor arms and takes off in under our control:
    /// ArduPilot's GUIDED; PX4 has no GUIDED and takes MAV_CMD_NAV_TAKEOFF
    /// from HOLD (AUTO.LOITER), switching itself to AUTO.TAKEOFF.
    fn launch_mode(&self) -> FlightMode {
        match self.autopilot {
            Some(AutopilotKind::Px4) => FlightMode::Loiter,
            _ => FlightMode::Guided,
        }
    }

    fn start_op(&mut self, now: MonoTime, t: Transition, out: &mut Out) {
        let payload = match t {
            Transition::RequestBit => Payload::RequestBit,
            Transition::SetModeGuided => Payload::Command(Command::SetMode(self.launch_mode())),
            Transition::SetModeAuto => Payload::Command(Command::SetMode(FlightMode::Auto)),
            Transition::Arm => Payload::Command(Command::Arm),
            Transition::Takeoff => Payload::Command(Command::Takeoff {
                alt_m: self.takeoff_alt_m(),
            }),
            Transition::StartLanding => Payload::Command(Command::StartLanding),
            Transition::UploadMission | Transition::SetCurrent => return,
        };
        self.start_op_with(now, t, payload, out);
    }

    fn start_op_with(&mut self, now: MonoTime, t: Transition, payload: Payload, out: &mut Out) {
        if self.effect_holds(t) == Some(true) {
            self.op = None;
            self.op_done(now, t, payload, out);
            return;
        }
        let seed = (t as u64) ^ (now.as_ms() << 8);
        let mut op = Op {
            transition: t,
            payload,
            retry: crate::retry::RetryState::with_seed(seed),
            phase: Phase::Backoff,
        };
        self.send(&mut op, now, out);
        self.op = Some(op);
    }

    fn send(&self, op: &mut Op, now: MonoTime, out: &mut Out) {
        op.retry.attempt_started(now);
        match &op.payload {
            Payload::Command(c) => out.push(c.clone()),
            Payload::Upload { plan, .. } => out.push(Command::UploadMission(Arc::clone(plan))),
            Payload::RequestBit => out.push(Command::RequestBitEnvironment),
        }
        op.phase = Phase::Answer {
            deadline: now + self.timeout_of(op.transition),
        };
    }

    fn start_initial_upload(&mut self, now: MonoTime, out: &mut Out) {
        let plan = Arc::clone(&self.plan);
        self.start_op_with(
            now,
            Transition::UploadMission,
            Payload::Upload {
                plan,
                purpose: UploadPurpose::Initial,
            },
            out,
        );
    }

    fn start_patch_upload(&mut self, now: MonoTime, patched: &Mission, out: &mut Out) {
        let plan = build_plan(patched, self.cfg.variant);
        let first = usize::from(self.cfg.variant == Variant::FixedWing);
        let set_current = first_nav_index_from(&plan, first).unwrap_or(0);
        self.start_op_with(
            now,
            Transition::UploadMission,
            Payload::Upload {
                plan: Arc::new(plan),
                purpose: UploadPurpose::Patch { set_current },
            },
            out,
        );
    }

    fn op_accepted(&mut self, now: MonoTime, out: &mut Out) {
        let Some(op) = &self.op else { return };
        if matches!(op.phase, Phase::Effect { .. }) {
            return;
        }
        let t = op.transition;
        if t == Transition::Takeoff && self.state == FlightState::Armed {
            self.enter(FlightState::TakeOff, now, out);
        }
        match self.effect_holds(t) {
            Some(false) => {
                let wait = if t == Transition::Takeoff {
                    self.cfg.takeoff_timeout
                } else {
                    self.cfg.command_timeout
                };
                if let Some(op) = self.op.as_mut() {
                    op.phase = Phase::Effect {
                        deadline: now + wait,
                    };
                }
            }
            Some(true) | None => self.finish_op(now, out),
        }
    }

    fn finish_op(&mut self, now: MonoTime, out: &mut Out) {
        if let Some(op) = self.op.take() {
            self.op_done(now, op.transition, op.payload, out);
        }
    }

    fn op_failed_answer(&mut self, now: MonoTime, reason: String, out: &mut Out) {
        if self
            .op
            .as_ref()
            .is_some_and(|op| matches!(op.phase, Phase::Answer { .. }))
        {
            self.fail_op(now, reason, out);
        }
    }

    fn fail_op(&mut self, now: MonoTime, reason: String, out: &mut Out) {
        let state = self.state;
        let policy = self.cfg.retry.clone();
        let Some(op) = self.op.as_mut() else { return };
        let t = op.transition;
        *self.transition_failures_by_state.entry(state).or_insert(0) += 1;
        self.last_failure.insert(t, reason.clone());
        match op.retry.failed(&policy, reason.clone(), now) {
            crate::retry::RetryDecision::RetryAt(_) => op.phase = Phase::Backoff,
            crate::retry::RetryDecision::GiveUp { attempts } => {
                self.op = None;
                let message = format!("{t} failed in {state} after {attempts} attempts: {reason}");
                if matches!(state, FlightState::FlyMission) && t != Transition::StartLanding {
                    self.alert(
                        AlertSeverity::Critical,
                        AlertKind::PatchFailed,
                        message.clone(),
                        out,
                    );
                }
                self.halt(message, out);
                let before_mission = matches!(
                    state,
                    FlightState::Armed | FlightState::TakeOff | FlightState::MissionUploaded
                );
                if before_mission && adopt::is_airborne(&self.telemetry, self.cfg.airborne_alt_m) {
                    // Hovering in GUIDED until someone notices is not a
                    // plan: without a mission to fly, come home and land.
                    self.command_failsafe(
                        FailsafeAction::Rtl,
                        format!("{t} gave up with the vehicle in the air"),
                        now,
                        out,
                    );
                }
            }
        }
    }

    fn halt(&mut self, message: String, out: &mut Out) {
        self.alert(
            AlertSeverity::Critical,
            AlertKind::TransitionFailed,
            format!("{message}; no further attempts, waiting for an operator abort"),
            out,
        );
        self.halted = Some(message);
    }

    fn drive_op(&mut self, now: MonoTime, out: &mut Out) {
        let Some(op) = &self.op else { return };
        let t = op.transition;
        let phase = op.phase;
        let due = op.retry.due(now);
        if self.effect_holds(t) == Some(true) && t != Transition::Takeoff {
            self.finish_op(now, out);
            return;
        }
        match phase {
            Phase::Answer { deadline } if now >= deadline => {
                self.fail_op(
                    now,
                    format!("no answer within {:?}", self.timeout_of(t)),
                    out,
                );
            }
            Phase::Effect { deadline } if self.effect_holds(t) == Some(true) => {
                let _ = deadline;
                self.finish_op(now, out);
            }
            Phase::Effect { deadline } if now >= deadline => {
                self.fail_op(
                    now,
                    format!("accepted, but telemetry did not show {t} take effect"),
                    out,
                );
            }
            Phase::Backoff if due => {
                *self.retry_counts.entry(t).or_insert(0) += 1;
                if let Some(mut op) = self.op.take() {
                    self.send(&mut op, now, out);
                    self.op = Some(op);
                }
            }
            _ => {}
        }
    }

    /// What follows a completed operation.
    fn op_done(&mut self, now: MonoTime, t: Transition, payload: Payload, out: &mut Out) {
        match t {
            Transition::RequestBit => {}
            Transition::SetModeGuided => self.start_op(now, Transition::Arm, out),
            Transition::Arm => {
                self.enter(FlightState::Armed, now, out);
                self.start_op(now, Transition::Takeoff, out);
            }
            Transition::Takeoff => {
                self.enter(FlightState::TakeOff, now, out);
                self.start_initial_upload(now, out);
            }
            Transition::UploadMission => {
                let Payload::Upload { plan, purpose } = payload else {
                    return;
                };
                self.plan = plan;
                match purpose {
                    UploadPurpose::Initial => self.initial_upload_done(now, out),
                    UploadPurpose::Patch { set_current } => {
                        self.start_op_with(
                            now,
                            Transition::SetCurrent,
                            Payload::Command(Command::SetCurrent {
                                plan_index: set_current,
                            }),
                            out,
                        );
                    }
                }
            }
            Transition::SetModeAuto => {
                if self.state == FlightState::MissionUploaded {
                    self.enter(FlightState::FlyMission, now, out);
                }
            }
            Transition::SetCurrent => {
                if self.state == FlightState::FlyMission
                    && self.telemetry.mode != Some(FlightMode::Auto)
                {
                    self.start_op(now, Transition::SetModeAuto, out);
                }
            }
            Transition::StartLanding => self.landing_started = true,
        }
    }

    fn initial_upload_done(&mut self, now: MonoTime, out: &mut Out) {
        self.enter(FlightState::MissionUploaded, now, out);
        let airborne = adopt::is_airborne(&self.telemetry, self.cfg.airborne_alt_m);
        match self.cfg.variant {
            Variant::FixedWing if !airborne => self.enter(FlightState::WaitAuto, now, out),
            _ if self.wait_for_pilot_auto => {}
            _ => self.start_op(now, Transition::SetModeAuto, out),
        }
    }

    // ----- adoption -----------------------------------------------------

    fn adopt(&mut self, now: MonoTime, out: &mut Out) {
        let adoption = adopt::classify(&self.telemetry, self.cfg.variant, self.cfg.airborne_alt_m);
        if adoption == Adoption::NotNeeded {
            return;
        }
        self.adopted = true;
        self.alert(
            AlertSeverity::Warning,
            AlertKind::Adopted,
            format!(
                "vehicle already armed{} in {:?}: adopting the flight ({adoption:?}); never re-arming or taking off",
                if adoption.airborne() { " and airborne" } else { "" },
                self.telemetry.mode
            ),
            out,
        );
        match adoption {
            Adoption::NotNeeded => {}
            Adoption::FlyMission => {
                if let Some(current) = self.telemetry.mission_current {
                    self.mission_current = Some(current);
                    self.on_mission_current(current, out);
                }
                self.enter(FlightState::FlyMission, now, out);
            }
            Adoption::Land => {
                self.fs = FailsafeCommand {
                    commanded: FailsafeAction::Rtl,
                    sent_at: now,
                    resends: 0,
                    gave_up: false,
                    sent: false,
                };
                self.enter(FlightState::Land, now, out);
            }
            Adoption::UploadThenAuto | Adoption::UploadThenWaitForPilot => {
                self.wait_for_pilot_auto = adoption == Adoption::UploadThenWaitForPilot;
                self.enter(FlightState::MissionUploaded, now, out);
                self.start_initial_upload(now, out);
            }
            // Armed on the ground is not a flight yet: the normal lifecycle
            // runs, BIT included, and its arming step finds the vehicle
            // armed and sends nothing.
            Adoption::ArmedOnGround => {}
        }
    }

    // ----- helpers ------------------------------------------------------

    fn current_location(&self) -> Option<Location> {
        let p = self.telemetry.position?;
        Some(Location::new(
            p.lat_deg,
            p.lon_deg,
            p.alt_rel_m,
            AltFrame::Relative,
        ))
    }

    fn enter(&mut self, to: FlightState, now: MonoTime, out: &mut Out) {
        if to == self.state {
            return;
        }
        let from = self.state;
        out.push(Command::StateChanged { from, to, at: now });
        self.state = to;
        self.state_since = now;
        if to != FlightState::FlyMission {
            self.stop_following(now);
        }
        match to {
            FlightState::HealthOk => self.start_op(now, Transition::RequestBit, out),
            FlightState::BitOk => self.bit_passed = true,
            FlightState::PostFlightSync => {
                self.op = None;
                self.sync_deadline = Some(now + self.cfg.post_flight_sync_timeout);
                out.push(Command::PushMapObjects {
                    mission_id: self.original.id.clone(),
                });
            }
            FlightState::Done => self.op = None,
            _ => {}
        }
    }

    fn alert(&self, severity: AlertSeverity, kind: AlertKind, message: String, out: &mut Out) {
        out.push(Command::Alert(Alert {
            severity,
            kind,
            message,
        }));
    }

    fn audit(&self, cmd: &OperatorCommand, accepted: bool, reason: String, out: &mut Out) {
        out.push(Command::Audit(AuditRecord {
            operator_id: cmd.operator_id.clone(),
            command: cmd.action.clone(),
            rationale: cmd.rationale.clone(),
            accepted,
            reason,
        }));
    }

    fn assess_health(&self) -> (HealthColor, String) {
        if self.link == LinkStatus::Lost {
            return (
                HealthColor::Red,
                "MAVLink link to the autopilot lost".to_string(),
            );
        }
        if let Some(h) = &self.halted {
            return (HealthColor::Red, h.clone());
        }
        if self.fs.gave_up {
            return (
                HealthColor::Red,
                format!("autopilot did not obey {}", self.fs.commanded),
            );
        }
        if self.fs.commanded == FailsafeAction::Land {
            return (HealthColor::Red, "landing now on a failsafe".to_string());
        }
        if self.fs.commanded == FailsafeAction::Rtl && self.fs.sent {
            return (
                HealthColor::Yellow,
                "returning to launch on a failsafe".to_string(),
            );
        }
        if self.bit_awaiting_ack.is_some() {
            return (
                HealthColor::Yellow,
                "pre-flight BIT DEGRADED, waiting for acknowledgement".to_string(),
            );
        }
        if self.state == FlightState::Connected && !self.gate_alerted.is_empty() {
            return (HealthColor::Yellow, "health gate not passing".to_string());
        }
        if self.failsafes.lost_link().rung() > crate::failsafe::LinkRung::LinkOk
            && self.failsafes_active()
        {
            return (HealthColor::Yellow, "operator link degraded".to_string());
        }
        (HealthColor::Green, format!("{}", self.state))
    }

    fn update_health(&mut self, out: &mut Out) {
        let (color, reason) = self.assess_health();
        let changed_color = color != self.health;
        if changed_color || (color != HealthColor::Green && reason != self.health_reason) {
            out.push(Command::HealthChanged {
                color,
                reason: reason.clone(),
            });
        }
        self.health = color;
        self.health_reason = reason;
    }
}
