//! The executor's own health colour and reason, reassessed after every
//! step and reported when it changes.

use crate::executor::commands::{Notice, Output};
use crate::executor::state::FlightState;
use crate::failsafe::FailsafeAction;
use crate::health::HealthColor;

use super::{Executor, LinkStatus, Out};

impl Executor {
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
        if let Some(mode) = self.recovery.taken_over() {
            let color = if self.fs.commanded == FailsafeAction::Land {
                HealthColor::Red
            } else {
                HealthColor::Yellow
            };
            return (
                color,
                format!(
                    "failsafe {} taken over in {}; commanding no mode change",
                    self.fs.commanded,
                    self.mode_name(mode)
                ),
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

    pub(super) fn update_health(&mut self, out: &mut Out) {
        let (color, reason) = self.assess_health();
        let changed_color = color != self.health;
        if changed_color || (color != HealthColor::Green && reason != self.health_reason) {
            out.push(Output::Notice(Notice::HealthChanged {
                color,
                reason: reason.clone(),
            }));
        }
        self.health = color;
        self.health_reason = reason;
    }
}
