//! Taking over a flight already in progress when the executor starts: the
//! vehicle's mode and position decide which state to resume in, and nothing
//! is armed or taken off again.

use std::time::Duration;

use crate::executor::adopt::{self, Adoption};
use crate::executor::commands::{AlertKind, AlertSeverity};
use crate::executor::state::FlightState;
use crate::failsafe::FailsafeAction;
use crate::time::MonoTime;

use super::failsafe::FailsafeCommand;
use super::{Executor, Out};

/// How long after the first link up adoption waits for telemetry that can
/// tell an armed vehicle in the air from one on the ground.
pub(super) const ADOPTION_EVIDENCE_WAIT: Duration = Duration::from_secs(5);

impl Executor {
    pub(super) fn adopt(&mut self, now: MonoTime, out: &mut Out) {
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
}
