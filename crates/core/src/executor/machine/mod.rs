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
//! module adding its part to `Executor` and owning the struct that holds
//! that part's state (a rule that needs two seams reads both through
//! `Executor`, which keeps only the lifecycle state besides them):
//! - `vehicle` (`Vehicle`): the link, the autopilot, the latest telemetry.
//! - `progress` (`Progress`): the mission, the plan on board, how far along.
//! - `ops` (`Ops`): the operation engine (send, answer by id, effect, retry,
//!   give up).
//! - `failsafe` (`FailsafeState`): RTL / Land from the ladders, obedience.
//! - `wind` (`Landing`): a plane's approach, its landing sequence, the wind.
//! - `operator`: operator commands and their audit records.
//! - `patching` (`Patching`): middle-waypoint hints, target-follow, patch
//!   uploads.
//! - `gate` (`Gate`): the pre-takeoff health gate and the BIT verdict.
//! - `adoption` (`AdoptionState`): taking over a flight already in progress.
//! - `health` (`Health`): the executor's own health colour.
//! - `counters` (`Counters`): what the metrics count.

mod adoption;
mod counters;
mod failsafe;
mod gate;
mod health;
mod operator;
mod ops;
mod patching;
mod progress;
mod vehicle;
mod wind;

use std::sync::Arc;

use crate::bit;
use crate::executor::adopt;
use crate::executor::commands::{Alert, AlertKind, AlertSeverity, Command, Notice, Output};
use crate::executor::config::{ExecutorConfig, LaunchPolicy};
use crate::executor::events::{Event, SyncOutcome};
use crate::executor::metrics::{ExecutorMetrics, Transition};
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::{FailsafeAction, Failsafes};
use crate::health::HealthColor;
use crate::intent::{Intent, OpId};
use crate::mission::build::{build_plan_with, landing_index, reached_navigation_index};
use crate::mission::{Mission, MissionPlan, PlanItem};
use crate::telemetry::{AutopilotKind, FlightMode, LandedState, Telemetry};
use crate::time::MonoTime;

use adoption::{ADOPTION_EVIDENCE_WAIT, AdoptionState};
use counters::Counters;
use failsafe::FailsafeState;
use gate::Gate;
use health::Health;
use ops::{Ops, Phase};
use patching::Patching;
use progress::Progress;
use vehicle::Vehicle;
use wind::Landing;

/// The mission executor. See the module documentation.
///
/// Its state is grouped by the seams that own it; each group is a struct
/// of the child module that works on it.
#[derive(Clone, Debug)]
pub struct Executor {
    cfg: ExecutorConfig,
    state: FlightState,
    state_since: MonoTime,
    /// The `now` of the latest step.
    last_step: MonoTime,
    vehicle: Vehicle,
    progress: Progress,
    gate: Gate,
    ops: Ops,
    failsafe: FailsafeState,
    landing: Landing,
    patching: Patching,
    adoption: AdoptionState,
    health: Health,
    counters: Counters,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum LinkStatus {
    NeverUp,
    Up,
    Lost,
}

type Out = Vec<Output>;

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
        let plan = Arc::new(plan_for(&cfg, &mission, None));
        let ladders = Failsafes::new(cfg.failsafe(), now);
        let launch_granted = cfg.launch == LaunchPolicy::Auto;
        Executor {
            cfg,
            state: FlightState::Disconnected,
            state_since: now,
            last_step: now,
            vehicle: Vehicle::default(),
            progress: Progress::new(mission, plan),
            gate: Gate::new(launch_granted),
            ops: Ops::default(),
            failsafe: FailsafeState::new(ladders),
            landing: Landing::default(),
            patching: Patching::default(),
            adoption: AdoptionState::default(),
            health: Health::default(),
            counters: Counters::default(),
        }
    }

    /// Feed one event at `now`; returns the commands to carry out, in order.
    pub fn step(&mut self, now: MonoTime, event: Event) -> Vec<Output> {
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
        out.extend(
            self.ops
                .cancels
                .drain(..)
                .map(|id| Output::Command(Command::Cancel { id })),
        );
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
        self.health.color
    }

    /// Why the executor's health is what it is.
    pub fn health_reason(&self) -> &str {
        &self.health.reason
    }

    /// The mission as loaded, or for a planned mission as last patched.
    pub fn mission(&self) -> &Mission {
        &self.progress.original
    }

    /// The mission as flown so far: the waypoints reached before each
    /// patch, then the patch's (see `take_on_patch`). What `flown.plan`
    /// exports.
    pub fn flown(&self) -> &Mission {
        &self.progress.flown
    }

    /// The plan believed to be on board.
    pub fn plan(&self) -> &Arc<MissionPlan> {
        &self.progress.plan
    }

    /// Tells a starting executor what a restart knows of the mission on
    /// board (the shell's record); used only if the flight is adopted.
    pub fn resume_with(&mut self, resume: crate::executor::on_board::Resume) {
        self.adoption.resume = resume;
    }

    /// The mission and plan progress is read against now.
    pub fn on_board(&self) -> crate::executor::on_board::OnBoard {
        crate::executor::on_board::OnBoard {
            mission: self.progress.original.clone(),
            flown: self.progress.flown.clone(),
            plan: (*self.progress.plan).clone(),
        }
    }

    /// Changes whenever the plan known to be on board does (0: none yet
    /// this run); the shell persists [`Executor::on_board`] then.
    pub fn on_board_version(&self) -> u64 {
        self.progress.on_board_version
    }

    /// The vehicle's mission is being read after a restart.
    pub fn identifying_mission(&self) -> bool {
        self.adoption.identifying.is_some()
    }

    /// BIT_OK has been reached on this flight (never true for an adopted
    /// flight that skipped the BIT).
    pub fn bit_passed(&self) -> bool {
        self.gate.bit_passed
    }

    pub fn adopted(&self) -> bool {
        self.adoption.adopted
    }

    /// Target-follow is in progress (only ever in FLY_MISSION).
    pub fn following_target(&self) -> bool {
        self.patching.following
    }

    /// The reason the executor halted after a transition ran out of retries.
    pub fn halted(&self) -> Option<&str> {
        self.ops.halted.as_deref()
    }

    /// The most severe failsafe action commanded (or absorbed) this flight.
    pub fn failsafe_commanded(&self) -> FailsafeAction {
        self.failsafe.command.commanded
    }

    pub fn failsafes(&self) -> &Failsafes {
        &self.failsafe.ladders
    }

    /// Whether the failsafe ladders are enforced right now: the autopilot
    /// link is up, the lifecycle is at ARMED / WAIT_AUTO or later, and the
    /// vehicle is in the air.
    pub fn failsafes_active(&self) -> bool {
        self.vehicle.link == LinkStatus::Up
            && matches!(
                self.state,
                FlightState::Armed
                    | FlightState::TakeOff
                    | FlightState::MissionUploaded
                    | FlightState::WaitAuto
                    | FlightState::FlyMission
                    | FlightState::Land
            )
            && adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m)
    }

    /// The MAVLink link to the autopilot is down and the machine is paused.
    pub fn autopilot_link_lost(&self) -> bool {
        self.vehicle.link == LinkStatus::Lost
    }

    /// Attempts made so far by the operation in flight, if any.
    pub fn pending_attempts(&self) -> Option<(Transition, u32)> {
        self.ops
            .op
            .as_ref()
            .map(|op| (op.transition, op.retry.attempts()))
    }

    /// The autopilot parameters the BIT needs read into
    /// [`autopilot_params`](crate::bit::BitEnvironment::autopilot_params)
    /// for this plan.
    pub fn bit_params_wanted(&self) -> Vec<&'static str> {
        bit::params::wanted(
            self.vehicle.autopilot,
            self.cfg.variant,
            &self.progress.plan,
            self.cfg.bit.backup_fence,
        )
    }

    /// Index into the mission's waypoints of the first one not yet reached.
    pub fn next_waypoint_index(&self) -> usize {
        self.progress.next_waypoint
    }

    pub fn metrics_at(&self, now: MonoTime) -> ExecutorMetrics {
        ExecutorMetrics {
            variant: self.cfg.variant,
            state: self.state,
            state_duration_ms: u64::try_from(now.saturating_since(self.state_since).as_millis())
                .unwrap_or(u64::MAX),
            transition_failures_by_state: self.counters.transition_failures_by_state.clone(),
            geofence_violations: self.failsafe.ladders.geofence().violations(),
            retry_counts: self.counters.retry_counts.clone(),
            last_failure: self.counters.last_failure.clone(),
            failsafe_resends: self.counters.failsafe_resends,
            late_outcomes: self.counters.late_outcomes,
            adopted: self.adoption.adopted,
            halted: self.ops.halted.clone(),
            autopilot_link_lost: self.vehicle.link == LinkStatus::Lost,
            health: self.health.color,
            health_reason: self.health.reason.clone(),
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
                self.gate.peers.insert(h.component, h);
            }
            Event::BitEnvironment { id, env } => self.on_bit_environment(now, id, &env, out),
            Event::OperatorHeartbeat => self.failsafe.ladders.operator_heartbeat(now),
            Event::Operator(cmd) => self.on_operator(now, cmd, out),
            Event::MiddleWaypointHint { hint_id, target } => {
                self.on_hint(now, hint_id, target, out)
            }
            Event::TargetFollow(e) => self.on_target_follow(now, e, out),
            Event::FollowTarget { target } => self.on_follow_target(target, out),
            Event::PostFlightSync { id, outcome } => self.on_sync(now, id, outcome, out),
            Event::MissionIdentified { id, matched } => self.on_identified(id, matched, out),
            Event::LinkQuality(q) => self.vehicle.link_quality = Some(q),
        }
    }

    fn on_link_up(&mut self, now: MonoTime, autopilot: AutopilotKind, out: &mut Out) {
        self.vehicle.autopilot = Some(autopilot);
        match self.vehicle.link {
            LinkStatus::NeverUp => {
                self.vehicle.link = LinkStatus::Up;
                self.adoption.deadline = Some(now + ADOPTION_EVIDENCE_WAIT);
                self.enter(FlightState::Connected, now, out);
            }
            LinkStatus::Lost => {
                self.vehicle.link = LinkStatus::Up;
                // Resume where we were. An answer lost with the link will not
                // come: give the operation in flight a fresh deadline. One
                // already accepted stays accepted (waiting for its effect):
                // asked again, it would send a second take-off to a vehicle
                // climbing out (chaos seed 4 on the virtual clock).
                let timeout = self.ops.op.as_ref().map(|op| self.timeout_of(op));
                if let (Some(op), Some(timeout)) = (self.ops.op.as_mut(), timeout) {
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
        if self.vehicle.link != LinkStatus::Up {
            return;
        }
        self.vehicle.link = LinkStatus::Lost;
        self.alert(
            AlertSeverity::Critical,
            AlertKind::AutopilotLink,
            format!("MAVLink link to the autopilot lost in {}; the autopilot's own failsafe is in charge", self.state),
            out,
        );
    }

    fn on_telemetry(&mut self, now: MonoTime, t: Telemetry, out: &mut Out) {
        if self.vehicle.link != LinkStatus::Up {
            return;
        }
        let previous_current = self.progress.mission_current;
        self.vehicle.telemetry = t;
        self.vehicle.telemetry_seen = true;
        self.vehicle.last_telemetry_at = Some(now);
        let waited_long_enough = self.adoption.deadline.is_some_and(|d| now >= d);
        if self.adoption.pending
            && (adopt::can_tell_airborne(&self.vehicle.telemetry) || waited_long_enough)
        {
            self.adoption.pending = false;
            if self.state == FlightState::Connected {
                self.adopt(now, out);
            }
        }
        self.adopt_a_takeoff_under_way(now, out);
        let mut current_changed = false;
        if let Some(current) = self.vehicle.telemetry.mission_current
            && previous_current != Some(current)
        {
            current_changed = true;
            self.progress.mission_current = Some(current);
            self.on_mission_current(current, out);
        }
        if self.landing.fw_pending && self.vehicle.telemetry.mode == Some(FlightMode::Rtl) {
            self.begin_fw_landing(now, out);
        }
        self.consider_landing_wind(now, current_changed, out);
    }

    pub(super) fn on_mission_current(&mut self, current: u16, out: &mut Out) {
        // During a patch upload the vehicle's index may already name an
        // item of the new list: progress waits for the upload's end, and
        // after a restart for the vehicle's mission to be identified.
        if self.patch_upload_in_progress() || self.adoption.identifying.is_some() {
            return;
        }
        let waypoint_id = self
            .progress
            .plan
            .items
            .get(usize::from(current))
            .and_then(PlanItem::waypoint_id);
        if let Some(index) = waypoint_id.and_then(|id| self.progress.original_index(id)) {
            self.progress.next_waypoint = index;
        }
        if matches!(self.state, FlightState::FlyMission | FlightState::Land) {
            out.push(Output::Notice(Notice::MissionProgress {
                plan_index: current,
                waypoint_id,
            }));
        }
    }

    fn on_waypoint_reached(&mut self, now: MonoTime, plan_index: u16, out: &mut Out) {
        if self.vehicle.link != LinkStatus::Up
            || self.state != FlightState::FlyMission
            || self.adoption.identifying.is_some()
        {
            return;
        }
        let reached = reached_navigation_index(
            &self.progress.plan,
            plan_index,
            self.progress.mission_current,
        );
        let item = reached.and_then(|i| self.progress.plan.items.get(usize::from(i)));
        if let Some(index) = item
            .and_then(PlanItem::waypoint_id)
            .and_then(|id| self.progress.original_index(id))
        {
            self.progress.next_waypoint = self.progress.next_waypoint.max(index + 1);
        }
        let is_last = usize::from(plan_index) + 1 >= self.progress.plan.items.len();
        let has_land = self.progress.plan.items.iter().any(PlanItem::ends_flight);
        if is_last
            && !has_land
            && self.cfg.variant == Variant::Multirotor
            && !self.patch_in_progress()
        {
            self.ops.command_direct(Intent::Land, out);
            self.enter(FlightState::Land, now, out);
        }
    }

    fn on_sync(&mut self, now: MonoTime, id: OpId, outcome: SyncOutcome, out: &mut Out) {
        if self.state != FlightState::PostFlightSync || self.progress.sync_id != Some(id) {
            self.counters.late();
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
        if self.vehicle.link != LinkStatus::Up {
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
        if self.ops.halted.is_some() && self.state != FlightState::Land {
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
                if self.ops.op.is_none() {
                    match self.cfg.variant {
                        Variant::Multirotor if self.gate.launch_granted => {
                            self.start_op(now, Transition::SetModeGuided, out);
                        }
                        Variant::Multirotor => {}
                        Variant::FixedWing => self.start_initial_upload(now, out),
                    }
                }
            }
            FlightState::Armed => {
                if self.ops.op.is_none() && self.gate.launch_granted {
                    self.start_op(now, Transition::Takeoff, out);
                }
            }
            FlightState::TakeOff => {}
            FlightState::MissionUploaded => {
                if self.adoption.wait_for_pilot_auto
                    && self.ops.op.is_none()
                    && self.vehicle.telemetry.mode == Some(FlightMode::Auto)
                {
                    self.enter(FlightState::FlyMission, now, out);
                }
            }
            FlightState::WaitAuto => {
                if self.vehicle.telemetry.armed
                    && self.vehicle.telemetry.mode == Some(FlightMode::Auto)
                {
                    self.enter(FlightState::FlyMission, now, out);
                }
            }
            FlightState::FlyMission => {
                if !self.patch_in_progress()
                    && self.adoption.identifying.is_none()
                    && let (Some(current), Some(landing)) = (
                        self.progress.mission_current,
                        landing_index(&self.progress.plan, self.cfg.variant),
                    )
                    && current >= landing
                    && usize::from(current) < self.progress.plan.items.len()
                    && self.vehicle.telemetry.mode == Some(FlightMode::Auto)
                {
                    if self.cfg.variant == Variant::FixedWing {
                        self.landing.started = true;
                    }
                    self.enter(FlightState::Land, now, out);
                }
            }
            FlightState::Land => {
                let on_ground = matches!(
                    self.vehicle.telemetry.landed,
                    LandedState::OnGround | LandedState::Unknown
                );
                if !self.vehicle.telemetry.armed && on_ground && self.vehicle.telemetry_seen {
                    self.enter(FlightState::PostFlightSync, now, out);
                }
            }
            FlightState::PostFlightSync => self.check_sync_deadline(now, out),
        }
    }

    fn check_sync_deadline(&mut self, now: MonoTime, out: &mut Out) {
        if self.progress.sync_deadline.is_some_and(|d| now >= d) {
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
        if adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m) {
            self.vehicle.flew = true;
        }
        let why = match self.vehicle.telemetry.mode {
            Some(mode @ (FlightMode::Rtl | FlightMode::Land)) if !self.patch_in_progress() => {
                // Taken as a failsafe of mxd's own that the vehicle already
                // flies: a breach asks for nothing more, the battery floor
                // still lands it, a pilot who then takes over is left in
                // charge, and an RTL that leads further out is landed
                // (`failsafe::recovery` watches it as if mxd had sent it).
                self.failsafe.command = failsafe::FailsafeCommand {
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
                self.failsafe.recovery.commanded();
                // Seen flying it now, so a later mode is a takeover.
                self.supervise_failsafe(now, out);
                if self.cfg.variant == Variant::FixedWing && mode == FlightMode::Rtl {
                    // A plane in RTL circles home: mxd lands it by its
                    // landing sequence, as after an RTL of its own (chaos
                    // seed 6: the sim's own fence RTL circled until the
                    // time-out).
                    self.landing.fw_pending = true;
                    self.landing.started = false;
                }
                format!("the autopilot switched to {mode:?} on its own")
            }
            _ if self.vehicle.flew && !self.vehicle.telemetry.armed => {
                "the vehicle is disarmed after flying".to_string()
            }
            _ => return,
        };
        self.ops.cancel();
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
        out.push(Output::Notice(Notice::StateChanged { from, to, at: now }));
        self.state = to;
        self.state_since = now;
        if to != FlightState::FlyMission {
            self.stop_following(now);
        }
        match to {
            FlightState::HealthOk => self.start_op(now, Transition::RequestBit, out),
            FlightState::BitOk => self.gate.bit_passed = true,
            FlightState::PostFlightSync => {
                self.ops.op = None;
                self.progress.sync_deadline = Some(now + self.cfg.post_flight_sync_timeout);
                let id = self.ops.ids.mint();
                self.progress.sync_id = Some(id);
                out.push(Output::Command(Command::PushMapObjects {
                    id,
                    mission_id: self.progress.original.id.clone(),
                }));
            }
            FlightState::Done => self.ops.op = None,
            _ => {}
        }
    }

    fn alert(&self, severity: AlertSeverity, kind: AlertKind, message: String, out: &mut Out) {
        out.push(Output::Notice(Notice::Alert(Alert {
            severity,
            kind,
            message,
        })));
    }
}
