//! The executor's own health colour and reason, reassessed after every
//! step and reported when it changes.

use crate::executor::commands::{Notice, Output};
use crate::executor::state::FlightState;
use crate::failsafe::FailsafeAction;
use crate::health::HealthColor;

use super::{Executor, LinkStatus, Out};

/// The executor's own health colour and why, as last reported.
#[derive(Clone, Debug)]
pub(super) struct Health {
    pub(super) color: HealthColor,
    pub(super) reason: String,
}

impl Default for Health {
    fn default() -> Health {
        Health {
            color: HealthColor::Green,
            reason: "starting".to_string(),
        }
    }
}

impl Health {
    /// Takes on a fresh assessment; says so when the colour changed, or
    /// the reason for a colour other than green.
    fn update(&mut self, color: HealthColor, reason: String, out: &mut Out) {
        if color != self.color || (color != HealthColor::Green && reason != self.reason) {
            out.push(Output::Notice(Notice::HealthChanged {
                color,
                reason: reason.clone(),
            }));
        }
        self.color = color;
        self.reason = reason;
    }
}

impl Executor {
    fn assess_health(&self) -> (HealthColor, String) {
        if self.vehicle.link == LinkStatus::Lost {
            return (
                HealthColor::Red,
                "MAVLink link to the autopilot lost".to_string(),
            );
        }
        if let Some(h) = &self.ops.halted {
            return (HealthColor::Red, h.clone());
        }
        if self.failsafe.command.gave_up {
            return (
                HealthColor::Red,
                format!("autopilot did not obey {}", self.failsafe.command.commanded),
            );
        }
        if let Some(mode) = self.failsafe.recovery.taken_over() {
            let color = if self.failsafe.command.commanded == FailsafeAction::Land {
                HealthColor::Red
            } else {
                HealthColor::Yellow
            };
            return (
                color,
                format!(
                    "failsafe {} taken over in {}; commanding no mode change",
                    self.failsafe.command.commanded,
                    self.mode_name(mode)
                ),
            );
        }
        if self.failsafe.command.commanded == FailsafeAction::Land {
            return (HealthColor::Red, "landing now on a failsafe".to_string());
        }
        if self.failsafe.command.commanded == FailsafeAction::Rtl && self.failsafe.command.sent {
            return (
                HealthColor::Yellow,
                "returning to launch on a failsafe".to_string(),
            );
        }
        if self.gate.bit_awaiting_ack.is_some() {
            return (
                HealthColor::Yellow,
                "pre-flight BIT DEGRADED, waiting for acknowledgement".to_string(),
            );
        }
        if self.state == FlightState::Connected && !self.gate.alerted.is_empty() {
            return (HealthColor::Yellow, "health gate not passing".to_string());
        }
        if self.failsafe.ladders.lost_link().rung() > crate::failsafe::LinkRung::LinkOk
            && self.failsafes_active()
        {
            return (HealthColor::Yellow, "operator link degraded".to_string());
        }
        (HealthColor::Green, format!("{}", self.state))
    }

    pub(super) fn update_health(&mut self, out: &mut Out) {
        let (color, reason) = self.assess_health();
        self.health.update(color, reason, out);
    }
}
