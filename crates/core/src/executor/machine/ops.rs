//! The operation engine: lifecycle commands sent, answered or timed out,
//! retried with backoff and given up after the last attempt.
//!
//! An operation is one transition's command (set mode, arm, take off,
//! upload, set current, start landing, the BIT request). Each attempt gets a
//! fresh id; only an outcome carrying the latest attempt's id moves it on,
//! and telemetry showing the effect counts as much as an ACCEPTED. Commands
//! sent outside an operation (failsafe, mission-end land) are `direct`.

use std::sync::Arc;
use std::time::Duration;

use crate::bit;
use crate::executor::adopt;
use crate::executor::commands::{AlertKind, AlertSeverity, Command, Output};
use crate::executor::config::upload_timeout;
use crate::executor::events::{CommandOutcome, UploadOutcome};
use crate::executor::metrics::Transition;
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::FailsafeAction;
use crate::intent::{Intent, OpId, OpIds};
use crate::mission::{Mission, MissionPlan};
use crate::telemetry::{AutopilotKind, FlightMode, LandedState};
use crate::time::MonoTime;

use super::{Executor, LinkStatus, Out};

/// A lifecycle command in flight, with its retry bookkeeping.
#[derive(Clone, Debug)]
pub(super) struct Op {
    pub(super) transition: Transition,
    pub(super) payload: Payload,
    /// The id of the latest attempt: the only one whose outcome counts.
    pub(super) id: OpId,
    pub(super) retry: crate::retry::RetryState,
    pub(super) phase: Phase,
}

#[derive(Clone, Debug)]
pub(super) enum Payload {
    Intent(Intent),
    Upload {
        plan: Arc<MissionPlan>,
        purpose: UploadPurpose,
        /// The mission the plan flies, when a patch replaces the one in
        /// flight; taken on once the vehicle holds the plan.
        mission: Option<Arc<Mission>>,
    },
    RequestBit,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(super) enum UploadPurpose {
    /// The mission itself, before (or, when adopting, instead of) take-off.
    Initial,
    /// A middle-waypoint or resume patch: set current to this item after.
    Patch { set_current: u16 },
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(super) enum Phase {
    /// Sent; waiting for the answer until `deadline`.
    Answer { deadline: MonoTime },
    /// Accepted; waiting until `deadline` for telemetry to show the effect.
    Effect { deadline: MonoTime },
    /// Failed; the retry is due at the RetryState's next attempt time.
    Backoff,
}

/// The operation engine's state: the operation in flight, where attempt
/// ids come from, the latest command sent outside an operation, and the
/// give-up that halts the machine.
#[derive(Clone, Debug, Default)]
pub(super) struct Ops {
    pub(super) op: Option<Op>,
    /// Where every operation's id comes from.
    pub(super) ids: OpIds,
    /// The latest autopilot command sent outside an operation (a failsafe
    /// command or its re-send, the mission-end or abort land).
    pub(super) direct: Option<OpId>,
    /// Set when an operation ran out of retries.
    pub(super) halted: Option<String>,
    /// Attempts dropped this step while the link was still at them: each
    /// leaves the step as a `Command::Cancel`.
    pub(super) cancels: Vec<OpId>,
}

impl Ops {
    /// Sends `intent` outside an operation; its outcome is waited for only
    /// until the next such command.
    pub(super) fn command_direct(&mut self, intent: Intent, out: &mut Out) {
        let id = self.ids.mint();
        self.direct = Some(id);
        out.push(Output::Command(Command::Autopilot { id, intent }));
    }

    /// The payload of the operation in flight, if `id` is its latest attempt.
    fn awaited(&self, id: OpId) -> Option<&Payload> {
        self.op
            .as_ref()
            .filter(|op| op.id == id)
            .map(|op| &op.payload)
    }

    pub(super) fn is(&self, t: Transition) -> bool {
        self.op.as_ref().is_some_and(|op| op.transition == t)
    }

    /// Drops the operation in flight (a failsafe took over); an attempt
    /// still waiting for its answer is cancelled on the link at the end of
    /// the step, so a patch upload stops instead of landing mid-RTL.
    pub(super) fn cancel(&mut self) {
        if self.is(Transition::StartLanding) {
            return;
        }
        if let Some(op) = self.op.take()
            && matches!(op.phase, Phase::Answer { .. })
        {
            self.cancels.push(op.id);
        }
    }
}

impl Executor {
    pub(super) fn on_command_finished(
        &mut self,
        now: MonoTime,
        id: OpId,
        outcome: CommandOutcome,
        out: &mut Out,
    ) {
        if self.vehicle.link != LinkStatus::Up {
            return;
        }
        if self.ops.direct == Some(id) {
            // Only a fixed-wing's failsafe RTL waits for its answer: taken,
            // it is followed by the jump to the landing sequence.
            if outcome == CommandOutcome::Accepted && self.landing.fw_pending {
                self.begin_fw_landing(now, out);
            }
            return;
        }
        if self.patching.follow_command == Some(id) {
            self.patching.follow_command = None;
            self.on_follow_answer(outcome, out);
            return;
        }
        let Some(Payload::Intent(sent)) = self.ops.awaited(id) else {
            self.counters.late();
            return;
        };
        if matches!(sent, Intent::Takeoff { .. })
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

    pub(super) fn on_upload_finished(
        &mut self,
        now: MonoTime,
        id: OpId,
        outcome: UploadOutcome,
        out: &mut Out,
    ) {
        if self.vehicle.link != LinkStatus::Up {
            return;
        }
        if !matches!(self.ops.awaited(id), Some(Payload::Upload { .. })) {
            self.counters.late();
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

    /// Tells the shell to stop the operation sent as `id`.
    pub(super) fn out_cancel(&self, id: OpId, out: &mut Out) {
        out.push(Output::Command(Command::Cancel { id }));
    }

    /// How long `op`'s attempt waits for its answer. An upload's grows
    /// with its items and with what the link measured (`upload_timeout`).
    pub(super) fn timeout_of(&self, op: &Op) -> Duration {
        match (&op.payload, op.transition) {
            (Payload::Upload { plan, .. }, _) => self.transfer_timeout(plan.items.len()),
            (_, Transition::RequestBit) => self.cfg.bit_timeout,
            _ => self.cfg.command_timeout,
        }
    }

    /// How long moving `items` mission items over this link may take.
    pub(super) fn transfer_timeout(&self, items: usize) -> Duration {
        upload_timeout(
            self.cfg.upload_timeout,
            &self.cfg.upload,
            items,
            self.vehicle.link_quality,
        )
    }

    fn takeoff_alt_m(&self) -> f64 {
        self.progress.original.takeoff_alt_m
    }

    /// `Some(true)` when telemetry shows the operation's effect, `Some(false)`
    /// when it does not yet, `None` for operations with no visible effect.
    fn effect_holds(&self, t: Transition) -> Option<bool> {
        let tel = &self.vehicle.telemetry;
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
        let t = &self.vehicle.telemetry;
        t.armed
            && (matches!(t.landed, LandedState::Takeoff | LandedState::InAir)
                || t.position
                    .is_some_and(|p| p.alt_rel_m > self.cfg.airborne_alt_m))
    }

    /// The mode a multirotor arms and takes off in under our control:
    /// ArduPilot's GUIDED; PX4 has no GUIDED and takes MAV_CMD_NAV_TAKEOFF
    /// from HOLD (AUTO.LOITER), switching itself to AUTO.TAKEOFF.
    fn launch_mode(&self) -> FlightMode {
        match self.vehicle.autopilot {
            Some(AutopilotKind::Px4) => FlightMode::Loiter,
            _ => FlightMode::Guided,
        }
    }

    pub(super) fn start_op(&mut self, now: MonoTime, t: Transition, out: &mut Out) {
        let payload = match t {
            Transition::RequestBit => Payload::RequestBit,
            Transition::SetModeGuided => Payload::Intent(Intent::SetMode(self.launch_mode())),
            Transition::SetModeAuto => Payload::Intent(Intent::SetMode(FlightMode::Auto)),
            Transition::Arm => Payload::Intent(Intent::Arm),
            Transition::Takeoff => Payload::Intent(Intent::Takeoff {
                alt_m: self.takeoff_alt_m(),
            }),
            Transition::StartLanding => Payload::Intent(Intent::StartLanding),
            Transition::UploadMission | Transition::SetCurrent => return,
        };
        self.start_op_with(now, t, payload, out);
    }

    pub(super) fn start_op_with(
        &mut self,
        now: MonoTime,
        t: Transition,
        payload: Payload,
        out: &mut Out,
    ) {
        if self.effect_holds(t) == Some(true) {
            self.ops.op = None;
            self.op_done(now, t, payload, out);
            return;
        }
        let seed = (t as u64) ^ (now.as_ms() << 8);
        let mut op = Op {
            transition: t,
            payload,
            id: OpId::default(),
            retry: crate::retry::RetryState::with_seed(seed),
            phase: Phase::Backoff,
        };
        self.send(&mut op, now, out);
        self.ops.op = Some(op);
    }

    fn send(&mut self, op: &mut Op, now: MonoTime, out: &mut Out) {
        op.retry.attempt_started(now);
        let id = self.ops.ids.mint();
        op.id = id;
        out.push(match &op.payload {
            Payload::Intent(intent) => Output::Command(Command::Autopilot {
                id,
                intent: *intent,
            }),
            Payload::Upload { plan, purpose, .. } => Output::Command(Command::UploadMission {
                id,
                plan: Arc::clone(plan),
                current_first: match purpose {
                    UploadPurpose::Patch { set_current } => Some(*set_current),
                    _ => None,
                },
            }),
            Payload::RequestBit => {
                let set = bit::params::to_set(
                    self.vehicle.autopilot,
                    &self.progress.plan,
                    self.cfg.bit.backup_fence,
                );
                Output::Command(Command::RequestBitEnvironment {
                    id,
                    autopilot_params: bit::params::wanted(
                        self.vehicle.autopilot,
                        self.cfg.variant,
                        &self.progress.plan,
                        self.cfg.bit.backup_fence,
                    )
                    .into_iter()
                    .map(str::to_string)
                    .collect(),
                    // The lists go up exactly when the backup fence's
                    // parameters are set.
                    fences: (!set.is_empty()).then(|| Arc::clone(&self.progress.plan)),
                    set_params: set.into_iter().map(|(n, v)| (n.to_string(), v)).collect(),
                })
            }
        });
        op.phase = Phase::Answer {
            deadline: now + self.timeout_of(op),
        };
    }

    pub(super) fn start_initial_upload(&mut self, now: MonoTime, out: &mut Out) {
        let plan = Arc::clone(&self.progress.plan);
        self.start_op_with(
            now,
            Transition::UploadMission,
            Payload::Upload {
                plan,
                purpose: UploadPurpose::Initial,
                mission: None,
            },
            out,
        );
    }

    fn op_accepted(&mut self, now: MonoTime, out: &mut Out) {
        let Some(op) = &self.ops.op else { return };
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
                if let Some(op) = self.ops.op.as_mut() {
                    op.phase = Phase::Effect {
                        deadline: now + wait,
                    };
                }
            }
            Some(true) | None => self.finish_op(now, out),
        }
    }

    fn finish_op(&mut self, now: MonoTime, out: &mut Out) {
        if let Some(op) = self.ops.op.take() {
            self.op_done(now, op.transition, op.payload, out);
        }
    }

    pub(super) fn op_failed_answer(&mut self, now: MonoTime, reason: String, out: &mut Out) {
        if self
            .ops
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
        let Some(op) = self.ops.op.as_mut() else {
            return;
        };
        let t = op.transition;
        self.counters.failed(state, t, &reason);
        match op.retry.failed(&policy, reason.clone(), now) {
            crate::retry::RetryDecision::RetryAt(_) => op.phase = Phase::Backoff,
            crate::retry::RetryDecision::GiveUp { attempts } => {
                self.ops.op = None;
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
                if before_mission
                    && adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m)
                {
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
        self.ops.halted = Some(message);
    }

    pub(super) fn drive_op(&mut self, now: MonoTime, out: &mut Out) {
        let Some(op) = &self.ops.op else { return };
        let t = op.transition;
        let id = op.id;
        let timeout = self.timeout_of(op);
        let phase = op.phase;
        let due = op.retry.due(now);
        if self.effect_holds(t) == Some(true) && t != Transition::Takeoff {
            self.finish_op(now, out);
            return;
        }
        match phase {
            Phase::Answer { deadline } if now >= deadline => {
                // The link may still be at it: stop it, so it sends no
                // more for this attempt and a late success changes nothing.
                self.out_cancel(id, out);
                self.fail_op(now, format!("no answer within {timeout:?}"), out);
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
            Phase::Backoff
                if due
                    && t == Transition::Takeoff
                    && self.vehicle.telemetry_seen
                    && !self.vehicle.telemetry.armed =>
            {
                // PX4 disarms a vehicle left on the ground after a refused
                // take-off (COM_DISARM_PRFLT): a take-off now would switch
                // a disarmed vehicle's mode and wait for ever (chaos seed
                // 35). Arming again is the operator's call.
                self.ops.op = None;
                self.halt(
                    "the vehicle disarmed on the ground before take-off".to_string(),
                    out,
                );
            }
            Phase::Backoff if due => {
                self.counters.retried(t);
                if let Some(mut op) = self.ops.op.take() {
                    self.send(&mut op, now, out);
                    self.ops.op = Some(op);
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
                let Payload::Upload {
                    plan,
                    purpose,
                    mission,
                } = payload
                else {
                    return;
                };
                self.progress.plan = plan;
                self.progress.on_board_version += 1;
                if let Some(mission) = mission {
                    self.take_on_patch(&mission);
                }
                match purpose {
                    UploadPurpose::Initial => self.initial_upload_done(now, out),
                    UploadPurpose::Patch { set_current } => {
                        // The link made it current before the read-back,
                        // while the old plan was still ours: read it again
                        // against the new one.
                        if let Some(current) = self.progress.mission_current {
                            self.on_mission_current(current, out);
                        }
                        self.start_op_with(
                            now,
                            Transition::SetCurrent,
                            Payload::Intent(Intent::SetCurrent {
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
                    && self.vehicle.telemetry.mode != Some(FlightMode::Auto)
                {
                    self.start_op(now, Transition::SetModeAuto, out);
                }
            }
            Transition::StartLanding => self.landing.started = true,
        }
    }

    fn initial_upload_done(&mut self, now: MonoTime, out: &mut Out) {
        self.enter(FlightState::MissionUploaded, now, out);
        let airborne = adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m);
        match self.cfg.variant {
            Variant::FixedWing if !airborne => self.enter(FlightState::WaitAuto, now, out),
            _ if self.adoption.wait_for_pilot_auto => {}
            _ => self.start_op(now, Transition::SetModeAuto, out),
        }
    }
}
