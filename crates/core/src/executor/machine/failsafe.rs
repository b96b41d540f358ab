//! Failsafe commanding: the combined ladder action turned into RTL or
//! Land, the obedience check that re-sends what the autopilot's mode shows
//! was not taken, and the fixed-wing's jump to its landing sequence after an
//! RTL.

use crate::executor::commands::{AlertKind, AlertSeverity};
use crate::executor::metrics::Transition;
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::{FailsafeAction, FailsafeInputs};
use crate::intent::Intent;
use crate::telemetry::FlightMode;
use crate::time::MonoTime;

use super::{Executor, Out};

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
    pub(super) fn command_failsafe(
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
                self.command_direct(Intent::ReturnToLaunch, out);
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
                    self.command_direct(Intent::Land, out);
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

    pub(super) fn begin_fw_landing(&mut self, now: MonoTime, out: &mut Out) {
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
        let intent = match self.fs.commanded {
            FailsafeAction::Rtl => Intent::ReturnToLaunch,
            FailsafeAction::Land if fw => Intent::StartLanding,
            _ => Intent::Land,
        };
        self.command_direct(intent, out);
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
}
