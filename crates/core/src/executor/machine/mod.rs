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
//!
//! Every attempt, a retry or a re-send included, gets a fresh [`OpId`], and
//! an outcome is acted on only when it carries the id the executor is
//! waiting for: the latest attempt of the operation in flight, the latest
//! failsafe command, the post-flight push. Anything else is a late answer
//! (the link can still be waiting for an ACK after the executor gave up on
//! that attempt) and is ignored and counted.
//!
//! This file is the spine: the state, `new`, `step`, the vehicle's events,
//! `advance`, `progress`, `enter` and the accessors. Each seam is a child
//! module adding its part to `Executor` (children see its private fields):
//! - `ops`: the operation engine (send, answer by id, effect, retry, give up).
//! - `failsafe`: RTL / Land from the ladders, obedience, fixed-wing landing.
//! - `operator`: operator commands and their audit records.
//! - `patching`: middle-waypoint hints, target-follow, patch uploads.
//! - `gate`: the pre-takeoff health gate and the BIT verdict.
//! - `adoption`: taking over a flight already in progress.
//! - `health`: the executor's own health colour.

mod adoption;
mod failsafe;
mod gate;
mod health;
mod operator;
mod ops;
mod patching;
mod wind;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use crate::bit;
use crate::executor::adopt;
use crate::executor::commands::{Alert, AlertKind, AlertSeverity, Command};
use crate::executor::config::{ExecutorConfig, LaunchPolicy};
use crate::executor::events::{Event, SyncOutcome};
use crate::executor::metrics::{ExecutorMetrics, Transition};
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::{FailsafeAction, Failsafes, Recovery};
use crate::geofence::FenceSet;
use crate::health::{Component, ComponentHealth, HealthColor};
use crate::intent::{Intent, OpId, OpIds};
use crate::mission::build::{build_plan_with, landing_index, reached_navigation_index};
use crate::mission::{Mission, MissionPlan, PlanItem};
use crate::position::{AltFrame, Location};
use crate::telemetry::{AutopilotKind, FlightMode, LandedState, Telemetry};
use crate::time::MonoTime;

use adoption::ADOPTION_EVIDENCE_WAIT;
use failsafe::FailsafeCommand;
use gate::GateIssue;
use ops::{Op, Phase};

/// The mission executor. See the module documentation.
#[derive(Clone, Debug)]
pub struct Executor {
    cfg: ExecutorConfig,
    fences: FenceSet,
    /// The mission being flown: as loaded, or a planned mission as its last
    /// patch left it (a planned patch keeps every item, so progress still
    /// indexes its waypoints). A route's patches fly only the rest of it
    /// and are made from this one.
    original: Mission,
    /// What the vehicle was sent to fly, for the flight report: the
    /// mission with every patch the vehicle took worked in.
    flown: Mission,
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
    /// Where every operation's id comes from.
    ids: OpIds,
    /// The latest autopilot command sent outside an operation (a failsafe
    /// command or its re-send, the mission-end or abort land).
    direct: Option<OpId>,
    /// Set when an operation ran out of retries.
    halted: Option<String>,
    failsafes: Failsafes,
    fs: FailsafeCommand,
    /// What the autopilot does with the failsafe command (`fs`): obeyed,
    /// taken over, getting worse.
    recovery: Recovery,
    /// Fixed-wing: a failsafe RTL was sent; jump to the landing sequence as
    /// soon as the autopilot shows it took the RTL.
    fw_landing_pending: bool,
    /// Fixed-wing: the landing sequence is being flown.
    landing_started: bool,
    /// The vehicle has been airborne since take-off (or adoption) began.
    flew: bool,
    following: bool,
    /// A plane's approach, sized from its parameters at the BIT, for the
    /// landing sequence mxd adds (`mission::landing`).
    approach: Option<crate::mission::landing::Approach>,
    /// The added landing was held against the autopilot's wind estimate
    /// (`wind.rs`): once per flight.
    landing_wind_checked: bool,
    /// The latest follow reposition sent: its answer is only reported.
    follow_command: Option<OpId>,
    /// Index into `original.waypoints` of the first waypoint not yet reached.
    next_waypoint: usize,
    mission_current: Option<u16>,
    sync_deadline: Option<MonoTime>,
    /// The post-flight push POST_FLIGHT_SYNC waits for.
    sync_id: Option<OpId>,
    adopted: bool,
    /// What a restart knows of the mission on board, used when the flight
    /// is adopted in AUTO, RTL or LAND (`adoption.rs`).
    resume: crate::executor::on_board::Resume,
    /// The vehicle's mission is being read to tell which plan it flies:
    /// progress and the landing check wait for it.
    identifying: Option<adoption::Identify>,
    /// Attempts dropped this step while the link was still at them: each
    /// leaves the step as a `Command::Cancel`.
    cancels: Vec<OpId>,
    /// What the link last measured, for upload timeouts.
    link_quality: Option<crate::executor::config::LinkQuality>,
    /// Bumped whenever the plan known to be on board changes (an upload
    /// verified, a restart's record taken on): the shell persists it then.
    on_board_version: u64,
    /// Adopted under a pilot: upload, then wait for the pilot to pick AUTO.
    wait_for_pilot_auto: bool,
    health: HealthColor,
    health_reason: String,
    transition_failures_by_state: BTreeMap<FlightState, u32>,
    retry_counts: BTreeMap<Transition, u32>,
    last_failure: BTreeMap<Transition, String>,
    failsafe_resends: u32,
    late_outcomes: u32,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum LinkStatus {
    NeverUp,
    Up,
    Lost,
}

type Out = Vec<Command>;

/// The plan `m` becomes on the vehicle: with the backup fence, its fences
/// are the autopilot's looser copy (`geofence::backup`); mxd itself always
/// judges against the mission's own.
fn plan_for(
    cfg: &ExecutorConfig,
    m: &Mission,
    approach: Option<&crate::mission::landing::Approach>,
) -> crate::mission::MissionPlan {
    let mut plan = build_plan_with(m, cfg.variant, approach, cfg.landing.wind);
    if cfg.bit.backup_fence {
        plan.fences =
            crate::geofence::backup::expanded(&plan.fences, cfg.bit.backup_fence_margin_m);
    }
    plan
}

impl Executor {
    /// An executor for `mission` on the configured variant, in DISCONNECTED.
    ///
    /// `mission` must have passed [`crate::mission::validate`]; the plan is
    /// built from it here so the first upload needs no further work.
    pub fn new(cfg: ExecutorConfig, mission: Mission, now: MonoTime) -> Executor {
        let fences = FenceSet::new(&mission.fences);
        let plan = Arc::new(plan_for(&cfg, &mission, None));
        let failsafes = Failsafes::new(cfg.failsafe(), now);
        let launch_granted = cfg.launch == LaunchPolicy::Auto;
        Executor {
            cfg,
            fences,
            flown: mission.clone(),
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
            ids: OpIds::new(),
            direct: None,
            halted: None,
            failsafes,
            fs: FailsafeCommand::default(),
            recovery: Recovery::new(),
            fw_landing_pending: false,
            landing_started: false,
            flew: false,
            following: false,
            approach: None,
            landing_wind_checked: false,
            follow_command: None,
            next_waypoint: 0,
            mission_current: None,
            sync_deadline: None,
            sync_id: None,
            adopted: false,
            resume: crate::executor::on_board::Resume::Loaded,
            identifying: None,
            on_board_version: 0,
            link_quality: None,
            cancels: Vec::new(),
            wait_for_pilot_auto: false,
            health: HealthColor::Green,
            health_reason: "starting".to_string(),
            transition_failures_by_state: BTreeMap::new(),
            retry_counts: BTreeMap::new(),
            last_failure: BTreeMap::new(),
            failsafe_resends: 0,
            late_outcomes: 0,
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
        out.extend(self.cancels.drain(..).map(|id| Command::Cancel { id }));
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

    /// Why the executor's health is what it is.
    pub fn health_reason(&self) -> &str {
        &self.health_reason
    }

    /// The mission as loaded, or for a planned mission as last patched.
    pub fn mission(&self) -> &Mission {
        &self.original
    }

    /// The mission as flown so far: the waypoints reached before each
    /// patch, then the patch's (see `take_on_patch`). What `flown.plan`
    /// exports.
    pub fn flown(&self) -> &Mission {
        &self.flown
    }

    /// The plan believed to be on board.
    pub fn plan(&self) -> &Arc<MissionPlan> {
        &self.plan
    }

    /// Tells a starting executor what a restart knows of the mission on
    /// board (the shell's record); used only if the flight is adopted.
    pub fn resume_with(&mut self, resume: crate::executor::on_board::Resume) {
        self.resume = resume;
    }

    /// The mission and plan progress is read against now.
    pub fn on_board(&self) -> crate::executor::on_board::OnBoard {
        crate::executor::on_board::OnBoard {
            mission: self.original.clone(),
            flown: self.flown.clone(),
            plan: (*self.plan).clone(),
        }
    }

    /// Changes whenever the plan known to be on board does (0: none yet
    /// this run); the shell persists [`Executor::on_board`] then.
    pub fn on_board_version(&self) -> u64 {
        self.on_board_version
    }

    /// The vehicle's mission is being read after a restart.
    pub fn identifying_mission(&self) -> bool {
        self.identifying.is_some()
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
    /// [`autopilot_params`](crate::bit::BitEnvironment::autopilot_params)
    /// for this plan.
    pub fn bit_params_wanted(&self) -> Vec<&'static str> {
        bit::params::wanted(
            self.autopilot,
            self.cfg.variant,
            &self.plan,
            self.cfg.bit.backup_fence,
        )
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
            late_outcomes: self.late_outcomes,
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

    fn on_event(&mut self, now: MonoTime, event: Event, out: &mut Out) {
        match event {
            Event::Tick => {}
            Event::AutopilotLinkUp { autopilot } => self.on_link_up(now, autopilot, out),
            Event::AutopilotLinkLost => self.on_link_lost(out),
            Event::AutopilotLinkRefused { what } => self.alert(
                AlertSeverity::Warning,
                AlertKind::AutopilotLink,
                format!("autopilot link: refused {what}"),
                out,
            ),
            Event::Telemetry(t) => self.on_telemetry(now, *t, out),
            Event::WaypointReached { plan_index } => self.on_waypoint_reached(now, plan_index, out),
            Event::CommandFinished { id, outcome } => {
                self.on_command_finished(now, id, outcome, out)
            }
            Event::MissionUploadFinished { id, outcome } => {
                self.on_upload_finished(now, id, outcome, out)
            }
            Event::PeerHealth(h) => {
                self.peers.insert(h.component, h);
            }
            Event::BitEnvironment { id, env } => self.on_bit_environment(now, id, &env, out),
            Event::OperatorHeartbeat => self.failsafes.operator_heartbeat(now),
            Event::Operator(cmd) => self.on_operator(now, cmd, out),
            Event::MiddleWaypointHint { hint_id, target } => {
                self.on_hint(now, hint_id, target, out)
            }
            Event::TargetFollow(e) => self.on_target_follow(now, e, out),
            Event::FollowTarget { target } => self.on_follow_target(target, out),
            Event::PostFlightSync { id, outcome } => self.on_sync(now, id, outcome, out),
            Event::MissionIdentified { id, matched } => self.on_identified(id, matched, out),
            Event::LinkQuality(q) => self.link_quality = Some(q),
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
                // come: give the operation in flight a fresh deadline. One
                // already accepted stays accepted (waiting for its effect):
                // asked again, it would send a second take-off to a vehicle
                // climbing out (chaos seed 4 on the virtual clock).
                let timeout = self.op.as_ref().map(|op| self.timeout_of(op));
                if let (Some(op), Some(timeout)) = (self.op.as_mut(), timeout) {
                    match op.phase {
                        Phase::Answer { .. } => {
                            op.phase = Phase::Answer {
                                deadline: now + timeout,
                            }
                        }
                        Phase::Effect { deadline } => {
                            op.phase = Phase::Effect {
                                deadline: deadline.max(now + timeout),
                            }
                        }
                        Phase::Backoff => {}
                    }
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
        self.adopt_a_takeoff_under_way(now, out);
        let mut current_changed = false;
        if let Some(current) = self.telemetry.mission_current
            && previous_current != Some(current)
        {
            current_changed = true;
            self.mission_current = Some(current);
            self.on_mission_current(current, out);
        }
        if self.fw_landing_pending && self.telemetry.mode == Some(FlightMode::Rtl) {
            self.begin_fw_landing(now, out);
        }
        self.consider_landing_wind(now, current_changed, out);
    }

    pub(super) fn on_mission_current(&mut self, current: u16, out: &mut Out) {
        // During a patch upload the vehicle's index may already name an
        // item of the new list: progress waits for the upload's end, and
        // after a restart for the vehicle's mission to be identified.
        if self.patch_upload_in_progress() || self.identifying.is_some() {
            return;
        }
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
        if self.link != LinkStatus::Up
            || self.state != FlightState::FlyMission
            || self.identifying.is_some()
        {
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
        let has_land = self.plan.items.iter().any(PlanItem::ends_flight);
        if is_last
            && !has_land
            && self.cfg.variant == Variant::Multirotor
            && !self.patch_in_progress()
        {
            self.command_direct(Intent::Land, out);
            self.enter(FlightState::Land, now, out);
        }
    }

    fn on_sync(&mut self, now: MonoTime, id: OpId, outcome: SyncOutcome, out: &mut Out) {
        if self.state != FlightState::PostFlightSync || self.sync_id != Some(id) {
            self.late_outcomes = self.late_outcomes.saturating_add(1);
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

    fn advance(&mut self, now: MonoTime, out: &mut Out) {
        if self.link != LinkStatus::Up {
            if self.state == FlightState::PostFlightSync {
                self.check_sync_deadline(now, out);
            }
            return;
        }
        self.run_failsafes(now, out);
        self.check_identify_deadline(now, out);
        self.drive_op(now, out);
        self.progress(now, out);
    }

    fn progress(&mut self, now: MonoTime, out: &mut Out) {
        // A halted machine makes no further attempts, but a vehicle sent
        // home after the give-up is still followed down to DONE.
        if self.halted.is_some() && self.state != FlightState::Land {
            return;
        }
        // Entering LAND here lets the LAND arm below see a vehicle already
        // down in the same step.
        self.follow_the_autopilot_down(now, out);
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
                    && self.identifying.is_none()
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

    fn current_location(&self) -> Option<Location> {
        let p = self.telemetry.position?;
        Some(Location::new(
            p.lat_deg,
            p.lon_deg,
            p.alt_rel_m,
            AltFrame::Relative,
        ))
    }

    /// The autopilot's own failsafe (an EKF, GPS or radio failsafe) took
    /// the vehicle into RTL or LAND, or it is back on the ground disarmed,
    /// while mxd was taking off or flying the mission: mxd follows it down
    /// to DONE instead of waiting for waypoints that will not come, and
    /// commands nothing (chaos seeds 2 and 4: GPS lost, ArduCopter's EKF
    /// failsafe landed it, and mxd then set AUTO on the disarmed vehicle).
    fn follow_the_autopilot_down(&mut self, now: MonoTime, out: &mut Out) {
        let flying = match self.cfg.variant {
            Variant::Multirotor => matches!(
                self.state,
                FlightState::TakeOff | FlightState::MissionUploaded | FlightState::FlyMission
            ),
            Variant::FixedWing => self.state == FlightState::FlyMission,
        };
        if !flying {
            return;
        }
        if adopt::is_airborne(&self.telemetry, self.cfg.airborne_alt_m) {
            self.flew = true;
        }
        let why = match self.telemetry.mode {
            Some(mode @ (FlightMode::Rtl | FlightMode::Land)) if !self.patch_in_progress() => {
                // Taken as a failsafe of mxd's own that the vehicle already
                // flies: a breach asks for nothing more, the battery floor
                // still lands it, a pilot who then takes over is left in
                // charge, and an RTL that leads further out is landed
                // (`failsafe::recovery` watches it as if mxd had sent it).
                self.fs = failsafe::FailsafeCommand {
                    commanded: if mode == FlightMode::Land {
                        FailsafeAction::Land
                    } else {
                        FailsafeAction::Rtl
                    },
                    sent_at: now,
                    resends: 0,
                    gave_up: false,
                    sent: true,
                };
                self.recovery.commanded();
                // Seen flying it now, so a later mode is a takeover.
                self.supervise_failsafe(now, out);
                if self.cfg.variant == Variant::FixedWing && mode == FlightMode::Rtl {
                    // A plane in RTL circles home: mxd lands it by its
                    // landing sequence, as after an RTL of its own (chaos
                    // seed 6: the sim's own fence RTL circled until the
                    // time-out).
                    self.fw_landing_pending = true;
                    self.landing_started = false;
                }
                format!("the autopilot switched to {mode:?} on its own")
            }
            _ if self.flew && !self.telemetry.armed => {
                "the vehicle is disarmed after flying".to_string()
            }
            _ => return,
        };
        self.cancel_op();
        self.alert(
            AlertSeverity::Warning,
            AlertKind::Failsafe,
            format!("{why}; following it down"),
            out,
        );
        self.enter(FlightState::Land, now, out);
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
                let id = self.ids.mint();
                self.sync_id = Some(id);
                out.push(Command::PushMapObjects {
                    id,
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
}
