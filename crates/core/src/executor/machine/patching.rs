//! In-flight mission changes: middle-waypoint hints, target-follow and the
//! resume after it, each a validated patch uploaded in full and followed by
//! set-current.

use std::sync::Arc;

use crate::executor::commands::{AlertKind, AlertSeverity, Command, Notice, Output};
use crate::executor::events::{CommandOutcome, TargetFollowEvent};
use crate::executor::metrics::Transition;
use crate::executor::on_board::OnBoard;
use crate::executor::state::{FlightState, Variant};
use crate::intent::{Intent, OpId};
use crate::mission::Mission;
use crate::mission::build::{first_nav_index_from, plan_index_of_waypoint, planned_waypoint_index};
use crate::patch::{self, PatchRejected};
use crate::position::Location;
use crate::time::MonoTime;

use super::ops::{Payload, UploadPurpose};
use super::{Executor, LinkStatus, Out};

/// Target-follow's state: whether it is on, and the latest reposition
/// sent (its answer is only reported).
#[derive(Clone, Debug, Default)]
pub(super) struct Patching {
    pub(super) following: bool,
    pub(super) follow_command: Option<OpId>,
}

impl Executor {
    pub(super) fn on_hint(&mut self, now: MonoTime, hint_id: u64, target: Location, out: &mut Out) {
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
        out.push(Output::Notice(Notice::HintResolved { hint_id, result }));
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
        if self.ops.halted.is_some() {
            return Err(PatchRejected::Halted);
        }
        if self.patching.following {
            return Err(PatchRejected::FollowingTarget);
        }
        if self.vehicle.link != LinkStatus::Up
            || self.patch_in_progress()
            || self.adoption.identifying.is_some()
        {
            return Err(PatchRejected::UploadInProgress);
        }
        let current = self.vehicle.location().ok_or(PatchRejected::NoPosition)?;
        let patched = patch::insert_middle_waypoint(
            &self.progress.original,
            self.progress.next_waypoint,
            current,
            target,
            &self.progress.fences,
            &self.cfg.mission_limits,
        )?;
        // A planned mission goes on at its new item; a patched route at
        // its first waypoint, the middle one.
        let resume = patched
            .is_planned()
            .then(|| {
                patched
                    .waypoints
                    .get(self.progress.next_waypoint)
                    .map(|w| w.id)
            })
            .flatten();
        self.start_patch_upload(now, patched, resume, out);
        Ok(())
    }

    pub(super) fn on_target_follow(&mut self, now: MonoTime, e: TargetFollowEvent, out: &mut Out) {
        match e {
            TargetFollowEvent::Started => {
                if self.state != FlightState::FlyMission || self.vehicle.link != LinkStatus::Up {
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
                if !self.patching.following {
                    self.patching.following = true;
                    self.failsafe.ladders.set_target_follow(true, now);
                }
            }
            TargetFollowEvent::Released | TargetFollowEvent::Lost | TargetFollowEvent::TimedOut => {
                if !self.patching.following {
                    return;
                }
                self.stop_following(now);
                if self.state != FlightState::FlyMission || self.vehicle.link != LinkStatus::Up {
                    return;
                }
                let Some(current) = self.vehicle.location() else {
                    self.alert(
                        AlertSeverity::Critical,
                        AlertKind::PatchFailed,
                        "target-follow ended but there is no position to resume from".to_string(),
                        out,
                    );
                    return;
                };
                match patch::resume_after_follow(
                    &self.progress.original,
                    self.progress.next_waypoint,
                    current,
                    &self.progress.fences,
                    &self.cfg.mission_limits,
                ) {
                    Ok(resumed) => {
                        let why = match e {
                            TargetFollowEvent::Lost => "the target was lost",
                            TargetFollowEvent::TimedOut => "the follow timed out",
                            _ => "released by the operator",
                        };
                        self.alert(
                            AlertSeverity::Info,
                            AlertKind::TargetFollowEnded,
                            format!(
                                "target-follow ended ({why}); resuming the route at waypoint id {} from the current position",
                                self.progress.original
                                    .waypoints
                                    .get(self.progress.next_waypoint)
                                    .map_or(0, |w| w.id)
                            ),
                            out,
                        );
                        self.ops.op = None;
                        if resumed.is_planned() {
                            self.resume_planned(now, out);
                        } else {
                            self.start_patch_upload(now, resumed, None, out);
                        }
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

    /// Flies toward the followed target's latest position at the vehicle's
    /// own altitude (a reposition: GUIDED on ArduPilot, the loiter centre
    /// for a plane), unless the target or the leg to it leaves the fences;
    /// then the vehicle holds at the last good target and the operator is
    /// told why.
    pub(super) fn on_follow_target(&mut self, target: Location, out: &mut Out) {
        if !self.patching.following
            || self.state != FlightState::FlyMission
            || self.vehicle.link != LinkStatus::Up
        {
            return;
        }
        let Some(current) = self.vehicle.location() else {
            return;
        };
        let to = target.lat_lon();
        let breach = self
            .progress
            .fences
            .check_point(to)
            .and_then(|()| self.progress.fences.check_leg(current.lat_lon(), to));
        if let Err(breach) = breach {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::TargetFollowRejected,
                format!(
                    "follow target at {:.6}, {:.6} not flown: {breach}; holding at the last target",
                    to.lat_deg, to.lon_deg
                ),
                out,
            );
            return;
        }
        let id = self.ops.ids.mint();
        self.patching.follow_command = Some(id);
        out.push(Output::Command(Command::Autopilot {
            id,
            intent: Intent::Reposition {
                lat_deg: to.lat_deg,
                lon_deg: to.lon_deg,
                alt_rel_m: current.alt_m,
            },
        }));
    }

    /// The autopilot's answer to a follow reposition: only a refusal is
    /// news (the next target update is the retry).
    pub(super) fn on_follow_answer(&mut self, outcome: CommandOutcome, out: &mut Out) {
        if outcome != CommandOutcome::Accepted {
            self.alert(
                AlertSeverity::Warning,
                AlertKind::TargetFollowRejected,
                format!("the autopilot did not take the follow reposition: {outcome:?}"),
                out,
            );
        }
    }

    pub(super) fn stop_following(&mut self, now: MonoTime) {
        self.patching.follow_command = None;
        if self.patching.following {
            self.patching.following = false;
            self.failsafe.ladders.set_target_follow(false, now);
        }
    }

    /// Uploads `patched` and then makes current the item of waypoint
    /// `resume`, or without one the plan's first item that flies somewhere.
    fn start_patch_upload(
        &mut self,
        now: MonoTime,
        patched: Mission,
        resume: Option<u32>,
        out: &mut Out,
    ) {
        let plan = super::plan_for(&self.cfg, &patched, self.landing.approach.as_ref());
        let first = usize::from(self.cfg.variant == Variant::FixedWing);
        let set_current = resume
            .and_then(|id| plan_index_of_waypoint(&plan, id))
            .or_else(|| first_nav_index_from(&plan, first))
            .unwrap_or(0);
        self.start_op_with(
            now,
            Transition::UploadMission,
            Payload::Upload {
                plan: Arc::new(plan),
                purpose: UploadPurpose::Patch { set_current },
                mission: Some(Arc::new(patched)),
            },
            out,
        );
    }

    /// A planned mission after target-follow: its items are still on
    /// board, so the vehicle is only sent back to the next waypoint's item
    /// (or, with every waypoint reached, the navigation item after the
    /// last), in AUTO. Nothing is uploaded, so the autopilot's DO_JUMP
    /// counts carry on.
    fn resume_planned(&mut self, now: MonoTime, out: &mut Out) {
        let next = planned_waypoint_index(&self.progress.plan, self.progress.next_waypoint);
        let after_last = || {
            let count = self.progress.original.waypoints.len();
            let last = planned_waypoint_index(&self.progress.plan, count.checked_sub(1)?)?;
            self.progress
                .plan
                .items
                .iter()
                .enumerate()
                .skip(usize::from(last) + 1)
                .find(|(_, i)| i.is_navigation())
                .and_then(|(i, _)| u16::try_from(i).ok())
        };
        let Some(plan_index) = next.or_else(after_last) else {
            self.alert(
                AlertSeverity::Critical,
                AlertKind::PatchFailed,
                "target-follow ended but the planned mission has no item left to resume at"
                    .to_string(),
                out,
            );
            return;
        };
        self.start_op_with(
            now,
            Transition::SetCurrent,
            Payload::Intent(Intent::SetCurrent { plan_index }),
            out,
        );
    }

    /// A patch the vehicle now holds: a planned one becomes the mission
    /// flown (every item kept, the middle waypoint among them, which the
    /// vehicle was just sent to), a route's is worked into what the report
    /// says was flown.
    pub(super) fn take_on_patch(&mut self, patched: &Mission) {
        if patched.is_planned()
            && let Some(middle) = patched.waypoints.iter().position(|w| {
                !self
                    .progress
                    .original
                    .waypoints
                    .iter()
                    .any(|o| o.id == w.id)
            })
        {
            self.progress.next_waypoint = middle;
        }
        let (mission, flown) = self.after_patch(patched);
        self.progress.original = mission;
        self.progress.flown = flown;
    }

    /// The mission progress indexes and the mission flown once the vehicle
    /// holds `patched`.
    fn after_patch(&self, patched: &Mission) -> (Mission, Mission) {
        if patched.is_planned() {
            return (patched.clone(), patched.clone());
        }
        let mut flown = self.progress.flown.clone();
        let cut = patched
            .waypoints
            .iter()
            .find_map(|p| flown.waypoints.iter().position(|w| w.id == p.id))
            .unwrap_or(flown.waypoints.len());
        flown.waypoints.truncate(cut);
        flown.waypoints.extend(patched.waypoints.iter().cloned());
        (self.progress.original.clone(), flown)
    }

    /// The plan an upload in flight puts on the vehicle, as it will be
    /// flown once verified: what the shell records before sending it.
    pub fn uploading(&self) -> Option<OnBoard> {
        let Some(Payload::Upload { plan, mission, .. }) =
            self.ops.op.as_ref().map(|op| &op.payload)
        else {
            return None;
        };
        let (mission, flown) = match mission {
            Some(patched) => self.after_patch(patched),
            None => (self.progress.original.clone(), self.progress.flown.clone()),
        };
        Some(OnBoard {
            mission,
            flown,
            plan: (**plan).clone(),
        })
    }

    /// A patch's upload (not yet its set-current) is in flight.
    pub(super) fn patch_upload_in_progress(&self) -> bool {
        self.ops.op.as_ref().is_some_and(|op| {
            matches!(
                op.payload,
                Payload::Upload {
                    purpose: UploadPurpose::Patch { .. },
                    ..
                }
            )
        })
    }

    /// A patch upload or its set-current is in flight.
    pub(super) fn patch_in_progress(&self) -> bool {
        self.patch_upload_in_progress()
            || self
                .ops
                .op
                .as_ref()
                .is_some_and(|op| op.transition == Transition::SetCurrent)
    }
}
