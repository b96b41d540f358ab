//! Failsafe commanding: the combined ladder action turned into RTL or
//! Land, the obedience check that re-sends what the autopilot's mode shows
//! was not taken, the takeover that is left alone once it was taken and the
//! escalation of an RTL that leads further out (`failsafe::recovery` decides
//! which), and the fixed-wing's jump to its landing sequence after an RTL.

use crate::executor::commands::{AlertKind, AlertSeverity};
use crate::executor::metrics::Transition;
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::recovery::{Observation, outward_speed_m_s};
use crate::failsafe::{FailsafeAction, FailsafeInputs, Failsafes, Recovery, Verdict};
use crate::intent::Intent;
use crate::mission::build::FIXED_WING_TURN_RADIUS_M;
use crate::position::LatLon;
use crate::telemetry::FlightMode;
use crate::time::MonoTime;

use super::{Executor, Out};

/// The failsafe side's state: the ladders, what they had commanded, and
/// what the autopilot does with it.
#[derive(Clone, Debug)]
pub(super) struct FailsafeState {
    pub(super) ladders: Failsafes,
    pub(super) command: FailsafeCommand,
    /// What the autopilot does with `command`: obeyed, taken over,
    /// getting worse.
    pub(super) recovery: Recovery,
}

impl FailsafeState {
    pub(super) fn new(ladders: Failsafes) -> FailsafeState {
        FailsafeState {
            ladders,
            command: FailsafeCommand::default(),
            recovery: Recovery::new(),
        }
    }
}

/// What the failsafe side has commanded this flight.
#[derive(Clone, Debug, Default)]
pub(super) struct FailsafeCommand {
    /// The most severe of RTL / Land commanded (by a ladder or the operator).
    pub(super) commanded: FailsafeAction,
    /// When it was last sent, for the obedience check.
    pub(super) sent_at: MonoTime,
    pub(super) resends: u32,
    pub(super) gave_up: bool,
    /// Whether it was sent to the autopilot, or absorbed because the vehicle
    /// was already landing.
    pub(super) sent: bool,
}

impl Executor {
    pub(super) fn run_failsafes(&mut self, now: MonoTime, out: &mut Out) {
        if !self.failsafes_active() {
            return;
        }
        let inputs = FailsafeInputs {
            battery_remaining_pct: self.vehicle.telemetry.battery_remaining_pct,
            position: self
                .vehicle
                .telemetry
                .position
                .map(|p| crate::position::LatLon::new(p.lat_deg, p.lon_deg)),
            fences: &self.progress.fences,
        };
        let decision = self.failsafe.ladders.update(&inputs, now);
        let causes = decision
            .causes
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ");
        if decision.action >= FailsafeAction::Rtl
            && decision.action > self.failsafe.command.commanded
        {
            self.command_failsafe(decision.action, causes, now, out);
        } else if decision.new_cause
            && self.failsafe.command.commanded >= FailsafeAction::Rtl
            && self.failsafe.command.sent
            && !self.failsafe.command.gave_up
            && let Some(mode) = self.vehicle.telemetry.mode
            && !self.follows_failsafe(mode)
            && self.failsafe.recovery.taken_over().is_none()
        {
            // A new reason for the failsafe while the one sent has not shown
            // yet (a breach during a battery RTL whose command was lost):
            // send it again now, not at the resend timer, while the vehicle
            // flies on outside (chaos seed 18: 117 m out in the 3 s wait).
            self.resend(mode, now, out);
        } else if decision.escalated && decision.action == FailsafeAction::Warn {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::OperatorLink,
                format!("failsafe warning: {causes}"),
                out,
            );
        } else if self.failsafe.command.commanded >= FailsafeAction::Rtl {
            self.supervise_failsafe(now, out);
        }
    }

    /// Command RTL or Land (from a ladder or the operator) and enter LAND.
    pub(super) fn command_failsafe(
        &mut self,
        action: FailsafeAction,
        reason: String,
        now: MonoTime,
        out: &mut Out,
    ) {
        self.send_failsafe(action, reason, false, now, out);
    }

    /// `again`: the same action once more, after a takeover, so the return
    /// already commanded is no reason to hold it back.
    fn send_failsafe(
        &mut self,
        action: FailsafeAction,
        reason: String,
        again: bool,
        now: MonoTime,
        out: &mut Out,
    ) {
        // Landing counts only when it is a return or landing already under
        // way: the mission's own landing in AUTO is no reason to ignore a
        // breach or a battery floor (the approach can still leave the fence).
        let already_landing = !again
            && self.state == FlightState::Land
            && (self.failsafe.command.commanded >= FailsafeAction::Rtl
                || matches!(
                    self.vehicle.telemetry.mode,
                    Some(FlightMode::Rtl | FlightMode::Land)
                ));
        let fw = self.cfg.variant == Variant::FixedWing;
        let mut sent = true;
        match action {
            FailsafeAction::Rtl if already_landing => sent = false,
            FailsafeAction::Rtl => {
                self.ops.cancel();
                self.ops.command_direct(Intent::ReturnToLaunch, out);
                self.landing.fw_pending = fw;
                // An RTL interrupts a landing sequence being flown: the
                // plane must jump to it again once the RTL shows, or it
                // circles home until the battery is gone (chaos seeds 11 and
                // 26: a breach on the added landing's approach).
                self.landing.started = false;
            }
            FailsafeAction::Land if fw => {
                if self.landing.started || self.ops.is(Transition::StartLanding) {
                    sent = false;
                } else {
                    self.ops.cancel();
                    self.landing.fw_pending = false;
                    self.start_op(now, Transition::StartLanding, out);
                }
            }
            FailsafeAction::Land => {
                if already_landing && self.vehicle.telemetry.mode == Some(FlightMode::Land) {
                    sent = false;
                } else {
                    self.ops.cancel();
                    self.ops.command_direct(Intent::Land, out);
                }
            }
            _ => return,
        }
        self.failsafe.command = FailsafeCommand {
            commanded: action,
            sent_at: now,
            resends: 0,
            gave_up: false,
            sent,
        };
        self.failsafe.recovery.commanded();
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

    pub(super) fn begin_fw_landing(&mut self, now: MonoTime, out: &mut Out) {
        self.landing.fw_pending = false;
        if !self.landing.started && !self.ops.is(Transition::StartLanding) {
            self.ops.cancel();
            self.start_op(now, Transition::StartLanding, out);
        }
    }

    /// The mode that took over from an obeyed failsafe command (a pilot's,
    /// or the autopilot's own failsafe's), while mxd leaves it in charge.
    pub fn failsafe_taken_over(&self) -> Option<FlightMode> {
        self.failsafe.recovery.taken_over()
    }

    /// A mode as the connected autopilot names it, for alerts.
    pub(super) fn mode_name(&self, mode: FlightMode) -> String {
        mode.name(
            self.vehicle.autopilot,
            self.cfg.variant == Variant::FixedWing,
        )
    }

    /// Whether `mode` is the autopilot flying the commanded failsafe.
    fn follows_failsafe(&self, mode: FlightMode) -> bool {
        let fw = self.cfg.variant == Variant::FixedWing;
        let landing_auto =
            fw && mode == FlightMode::Auto && (self.landing.started || self.landing.fw_pending);
        match self.failsafe.command.commanded {
            FailsafeAction::Rtl => {
                matches!(mode, FlightMode::Rtl | FlightMode::Land) || landing_auto
            }
            FailsafeAction::Land if fw => mode == FlightMode::Land || landing_auto,
            FailsafeAction::Land => mode == FlightMode::Land,
            _ => true,
        }
    }

    /// Watch what the autopilot does with the failsafe command
    /// (`failsafe::recovery`): re-send a refusal, leave a takeover alone,
    /// act again past the backup distance, land an RTL that leads further
    /// out.
    pub(super) fn supervise_failsafe(&mut self, now: MonoTime, out: &mut Out) {
        if !self.failsafe.command.sent
            || self.failsafe.command.gave_up
            || self.ops.is(Transition::StartLanding)
        {
            return;
        }
        let Some(mode) = self.vehicle.telemetry.mode else {
            return;
        };
        // A plane told to RTL is still in the mission's AUTO until the RTL
        // shows: not obeyed yet, and not re-sent either, since its landing
        // sequence (AUTO too) follows at once.
        let awaiting_rtl = self.cfg.variant == Variant::FixedWing
            && mode == FlightMode::Auto
            && self.landing.fw_pending
            && !self.landing.started;
        let position = self.vehicle.telemetry.position;
        let observation = Observation {
            following: self.follows_failsafe(mode) && !awaiting_rtl,
            mode,
            outside_m: position
                .filter(|p| p.lat_deg.is_finite() && p.lon_deg.is_finite())
                .map(|p| {
                    self.progress
                        .fences
                        .distance_outside_m(LatLon::new(p.lat_deg, p.lon_deg))
                }),
            outward_m_s: position.and_then(|p| outward_speed_m_s(&self.progress.fences, &p)),
            watch_worsening: self.failsafe.command.commanded == FailsafeAction::Rtl,
        };
        let turn_radius = (self.cfg.variant == Variant::FixedWing).then(|| {
            self.landing
                .approach
                .as_ref()
                .map_or(FIXED_WING_TURN_RADIUS_M, |a| a.turn_radius_m)
        });
        let limits = self.cfg.failsafe_recovery.limits(turn_radius);
        match self.failsafe.recovery.update(&observation, &limits, now) {
            Verdict::Steady => {}
            Verdict::NotObeyed if awaiting_rtl => {}
            Verdict::NotObeyed => self.resend_if_due(mode, now, out),
            Verdict::TakenOver { mode, outside_m } => {
                // The landing sequence is no longer being flown: a plane
                // commanded again starts it again.
                self.landing.started = false;
                self.landing.fw_pending = false;
                let whose =
                    "a pilot (another ground station or RC) or the autopilot's own failsafe";
                let mut where_ = if outside_m > 0.0 {
                    format!(
                        "{outside_m:.0} m outside the fences; acting again {:.0} m further out",
                        limits.backup_distance_m
                    )
                } else {
                    format!(
                        "inside the fences; acting again {:.0} m outside them",
                        limits.backup_distance_m
                    )
                };
                if self.failsafe.command.commanded < FailsafeAction::Land {
                    where_.push_str(" or at the battery floor");
                }
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::FailsafeTakenOver,
                    format!(
                        "the autopilot obeyed the failsafe {}, then {whose} selected {}: leaving it in charge and commanding no mode change; {where_}",
                        self.failsafe.command.commanded,
                        self.mode_name(mode)
                    ),
                    out,
                );
            }
            Verdict::FurtherBreach { outside_m, limit_m } => {
                let reason = format!(
                    "{outside_m:.0} m outside the fences after a takeover, past the backup distance ({limit_m:.0} m)"
                );
                self.send_failsafe(self.failsafe.command.commanded, reason, true, now, out);
            }
            Verdict::Worsening {
                outside_m,
                grew_m,
                over,
            } => {
                let reason = format!(
                    "the RTL took the vehicle {grew_m:.0} m further outside{} (now {outside_m:.0} m out); never sending it again",
                    if over.is_zero() {
                        String::new()
                    } else {
                        format!(" over {:.0} s", over.as_secs_f64())
                    }
                );
                self.send_failsafe(FailsafeAction::Land, reason, false, now, out);
            }
        }
    }

    /// Re-send the failsafe command the autopilot's mode shows it has not
    /// taken, at most `failsafe_max_resends` times.
    fn resend_if_due(&mut self, mode: FlightMode, now: MonoTime, out: &mut Out) {
        if now.saturating_since(self.failsafe.command.sent_at) < self.cfg.failsafe_resend_after {
            return;
        }
        self.resend(mode, now, out);
    }

    /// Re-sends the failsafe command, or gives up after
    /// `failsafe_max_resends`.
    fn resend(&mut self, mode: FlightMode, now: MonoTime, out: &mut Out) {
        let fw = self.cfg.variant == Variant::FixedWing;
        let shown = self.mode_name(mode);
        if self.failsafe.command.resends >= self.cfg.failsafe_max_resends {
            self.failsafe.command.gave_up = true;
            self.alert(
                AlertSeverity::Critical,
                AlertKind::FailsafeNotObeyed,
                format!(
                    "the autopilot still shows {shown} after {} re-sends of {}; not sending again",
                    self.failsafe.command.resends, self.failsafe.command.commanded
                ),
                out,
            );
            return;
        }
        self.failsafe.command.resends += 1;
        self.failsafe.command.sent_at = now;
        self.counters.failsafe_resent();
        let intent = match self.failsafe.command.commanded {
            FailsafeAction::Rtl => Intent::ReturnToLaunch,
            FailsafeAction::Land if fw => Intent::StartLanding,
            _ => Intent::Land,
        };
        self.ops.command_direct(intent, out);
        self.alert(
            AlertSeverity::Warning,
            AlertKind::FailsafeNotObeyed,
            format!(
                "the autopilot shows {shown}, not {}; re-sending ({})",
                self.failsafe.command.commanded, self.failsafe.command.resends
            ),
            out,
        );
    }
}
