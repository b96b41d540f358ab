//! Taking over a flight already in progress when the executor starts: the
//! vehicle's mode and position decide which state to resume in, and nothing
//! is armed or taken off again.
//!
//! A flight adopted in AUTO, RTL or LAND is read against the mission the
//! vehicle holds, which after a patch is not the one loaded: the shell's
//! record says which (`on_board`), exactly when no upload was under way.
//! Otherwise the vehicle's mission is read and compared with every
//! candidate before MISSION_CURRENT counts as progress or as the landing.
//! A vehicle that holds none of them (the record was unreadable) is read
//! against the list it holds, its waypoints named by position; one that
//! cannot be read in time against the last list known on board. Either is
//! said to the operator.

use std::sync::Arc;
use std::time::Duration;

use crate::executor::adopt::{self, Adoption};
use crate::executor::commands::{AlertKind, AlertSeverity, Command, Output};
use crate::executor::events::Identified;
use crate::executor::on_board::{self, OnBoard, Resume};
use crate::executor::state::FlightState;
use crate::failsafe::FailsafeAction;
use crate::intent::OpId;
use crate::time::MonoTime;

use super::failsafe::FailsafeCommand;
use super::{Executor, Out};

/// How long after the first link up adoption waits for telemetry that can
/// tell an armed vehicle in the air from one on the ground.
pub(super) const ADOPTION_EVIDENCE_WAIT: Duration = Duration::from_secs(5);

/// Adoption's state: whether it is still to be decided and by when, what
/// a restart knows of the mission on board, the read of the vehicle's
/// mission that progress waits for, and a pilot's AUTO to wait for.
#[derive(Clone, Debug)]
pub(super) struct AdoptionState {
    /// The first telemetry after the first link up that can tell an armed
    /// vehicle in the air from one on the ground decides adoption.
    pub(super) pending: bool,
    /// Decide adoption with whatever telemetry there is after this: a
    /// link can come up on a HEARTBEAT (armed, mode) long before the
    /// position and landed state it asked for arrive.
    pub(super) deadline: Option<MonoTime>,
    pub(super) adopted: bool,
    /// What a restart knows of the mission on board, used when the flight
    /// is adopted in AUTO, RTL or LAND.
    pub(super) resume: Resume,
    /// The vehicle's mission is being read to tell which plan it flies:
    /// progress and the landing check wait for it.
    pub(super) identifying: Option<Identify>,
    /// Adopted under a pilot: upload, then wait for the pilot to pick AUTO.
    pub(super) wait_for_pilot_auto: bool,
}

impl Default for AdoptionState {
    fn default() -> AdoptionState {
        AdoptionState {
            pending: true,
            deadline: None,
            adopted: false,
            resume: Resume::Loaded,
            identifying: None,
            wait_for_pilot_auto: false,
        }
    }
}

/// The vehicle's mission being read to pick the plan it flies.
#[derive(Clone, Debug)]
pub(super) struct Identify {
    id: OpId,
    candidates: Vec<OnBoard>,
    /// The candidate flown against if the vehicle cannot be read.
    best_guess: usize,
    deadline: MonoTime,
}

impl Executor {
    pub(super) fn adopt(&mut self, now: MonoTime, out: &mut Out) {
        let adoption = adopt::classify(
            &self.vehicle.telemetry,
            self.cfg.variant,
            self.cfg.airborne_alt_m,
        );
        if adoption == Adoption::NotNeeded {
            return;
        }
        self.adoption.adopted = true;
        self.alert(
            AlertSeverity::Warning,
            AlertKind::Adopted,
            format!(
                "vehicle already armed{} in {:?}: adopting the flight ({adoption:?}); never re-arming or taking off",
                if adoption.airborne() { " and airborne" } else { "" },
                self.vehicle.telemetry.mode
            ),
            out,
        );
        match adoption {
            Adoption::NotNeeded => {}
            Adoption::FlyMission => {
                self.adopt_on_board(now, out);
                if let Some(current) = self.vehicle.telemetry.mission_current {
                    self.progress.mission_current = Some(current);
                    self.on_mission_current(current, out);
                }
                self.enter(FlightState::FlyMission, now, out);
            }
            Adoption::Land => {
                self.adopt_on_board(now, out);
                self.failsafe.command = FailsafeCommand {
                    commanded: FailsafeAction::Rtl,
                    sent_at: now,
                    resends: 0,
                    gave_up: false,
                    sent: false,
                };
                self.enter(FlightState::Land, now, out);
            }
            Adoption::UploadThenAuto | Adoption::UploadThenWaitForPilot => {
                self.adoption.wait_for_pilot_auto = adoption == Adoption::UploadThenWaitForPilot;
                self.enter(FlightState::MissionUploaded, now, out);
                self.start_initial_upload(now, out);
            }
            // Armed on the ground is not a flight yet: the normal lifecycle
            // runs, BIT included, and its arming step finds the vehicle
            // armed and sends nothing.
            Adoption::ArmedOnGround => {}
        }
    }

    /// A vehicle adopted armed on the ground may have been taking off: a
    /// restart right after the take-off command finds it spooling up in
    /// GUIDED, and it climbs away while the lifecycle runs its BIT again
    /// (chaos-daemon seed 7: BIT_OK, and the copter hovering at take-off
    /// height with nobody flying the mission). Once it is airborne before
    /// mxd launched it, it is adopted as the airborne flight it is.
    pub(super) fn adopt_a_takeoff_under_way(&mut self, now: MonoTime, out: &mut Out) {
        if !self.adoption.adopted
            || !matches!(
                self.state,
                FlightState::Connected | FlightState::HealthOk | FlightState::BitOk
            )
            || !adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m)
        {
            return;
        }
        self.ops.cancel();
        self.adopt(now, out);
    }

    /// Takes on what the restart's record says is on board, or asks for
    /// the vehicle's mission when it cannot say exactly.
    fn adopt_on_board(&mut self, now: MonoTime, out: &mut Out) {
        match std::mem::take(&mut self.adoption.resume) {
            Resume::Loaded => {}
            Resume::Known(record) => {
                self.alert(
                    AlertSeverity::Info,
                    AlertKind::Adopted,
                    format!(
                        "the vehicle holds the mission as last uploaded ({} items{}): progress is read against it",
                        record.plan.items.len(),
                        if record.plan == *self.progress.plan { "" } else { ", patched" },
                    ),
                    out,
                );
                self.take_record(*record);
            }
            Resume::Uncertain { candidates, why } => {
                let loaded = self.on_board();
                // The last list known on board (an upload under way is
                // most likely still in transfer, the old list in place).
                let best_guess = usize::from(candidates.len() >= 2);
                let mut all = vec![loaded];
                all.extend(candidates);
                let id = self.ops.ids.mint();
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::Adopted,
                    format!(
                        "{why}: reading the vehicle's mission to tell which of {} plans it flies",
                        all.len()
                    ),
                    out,
                );
                out.push(Output::Command(Command::IdentifyMission {
                    id,
                    candidates: all.iter().map(|c| Arc::new(c.plan.clone())).collect(),
                }));
                let deadline = now
                    + self.transfer_timeout(
                        all.iter().map(|c| c.plan.items.len()).max().unwrap_or(0),
                    );
                self.adoption.identifying = Some(Identify {
                    id,
                    candidates: all,
                    best_guess,
                    deadline,
                });
            }
        }
    }

    pub(super) fn on_identified(
        &mut self,
        id: OpId,
        matched: Result<Identified, String>,
        out: &mut Out,
    ) {
        let Some(identify) = self.adoption.identifying.take_if(|i| i.id == id) else {
            self.counters.late();
            return;
        };
        let count = identify.candidates.len();
        let pick = match matched {
            Ok(Identified::Candidate(i)) if i < count => {
                self.alert(
                    AlertSeverity::Info,
                    AlertKind::Adopted,
                    format!(
                        "the vehicle flies {} ({} items): progress is read against it",
                        if i == 0 {
                            "the mission as loaded"
                        } else {
                            "the mission as last uploaded"
                        },
                        identify.candidates[i].plan.items.len()
                    ),
                    out,
                );
                i
            }
            Ok(Identified::Other(plan)) => {
                let plan = on_board::name_waypoints(*plan, &self.progress.original);
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::Adopted,
                    format!(
                        "the vehicle's mission ({} items) is none of the {count} plans mxd recorded: progress and the landing are read against the list it holds",
                        plan.items.len()
                    ),
                    out,
                );
                let loaded = self.on_board();
                self.take_identified(
                    Identify {
                        candidates: vec![OnBoard { plan, ..loaded }],
                        ..identify
                    },
                    0,
                    out,
                );
                return;
            }
            Ok(Identified::Candidate(_)) => {
                self.alert(
                    AlertSeverity::Critical,
                    AlertKind::Adopted,
                    "the link named a plan mxd did not offer: progress is read against the mission as loaded".to_string(),
                    out,
                );
                0
            }
            Err(reason) => {
                self.not_identified(&identify, reason, out);
                identify.best_guess
            }
        };
        self.take_identified(identify, pick, out);
    }

    pub(super) fn check_identify_deadline(&mut self, now: MonoTime, out: &mut Out) {
        let Some(identify) = self.adoption.identifying.take_if(|i| now >= i.deadline) else {
            return;
        };
        self.out_cancel(identify.id, out);
        self.not_identified(&identify, "no answer in time".to_string(), out);
        let pick = identify.best_guess;
        self.take_identified(identify, pick, out);
    }

    fn not_identified(&self, identify: &Identify, reason: String, out: &mut Out) {
        self.alert(
            AlertSeverity::Warning,
            AlertKind::Adopted,
            format!(
                "the vehicle's mission could not be read ({reason}): progress is read against {}",
                if identify.best_guess == 0 {
                    "the mission as loaded"
                } else {
                    "the mission as last uploaded"
                }
            ),
            out,
        );
    }

    fn take_identified(&mut self, identify: Identify, pick: usize, out: &mut Out) {
        if let Some(record) = identify.candidates.into_iter().nth(pick) {
            self.take_record(record);
        }
        if let Some(current) = self.progress.mission_current {
            self.on_mission_current(current, out);
        }
    }

    fn take_record(&mut self, record: OnBoard) {
        self.progress.original = record.mission;
        self.progress.flown = record.flown;
        self.progress.plan = Arc::new(record.plan);
        self.progress.on_board_version += 1;
    }
}
