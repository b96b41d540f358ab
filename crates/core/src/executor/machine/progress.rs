//! The mission and how far the vehicle is through it: the mission as
//! loaded (or last patched) and as flown, the plan believed on board, the
//! waypoint and item the vehicle is at, and the post-flight push that ends
//! it. Patches and adoption replace the mission; progress reads it.

use std::sync::Arc;

use crate::geofence::FenceSet;
use crate::intent::OpId;
use crate::mission::{Mission, MissionPlan};
use crate::time::MonoTime;

#[derive(Clone, Debug)]
pub(super) struct Progress {
    pub(super) fences: FenceSet,
    /// The mission being flown: as loaded, or a planned mission as its last
    /// patch left it (a planned patch keeps every item, so progress still
    /// indexes its waypoints). A route's patches fly only the rest of it
    /// and are made from this one.
    pub(super) original: Mission,
    /// What the vehicle was sent to fly, for the flight report: the
    /// mission with every patch the vehicle took worked in.
    pub(super) flown: Mission,
    /// The plan believed to be on board (the one `mission_current` indexes).
    pub(super) plan: Arc<MissionPlan>,
    /// Index into `original.waypoints` of the first waypoint not yet reached.
    pub(super) next_waypoint: usize,
    pub(super) mission_current: Option<u16>,
    /// Bumped whenever the plan known to be on board changes (an upload
    /// verified, a restart's record taken on): the shell persists it then.
    pub(super) on_board_version: u64,
    pub(super) sync_deadline: Option<MonoTime>,
    /// The post-flight push POST_FLIGHT_SYNC waits for.
    pub(super) sync_id: Option<OpId>,
}

impl Progress {
    pub(super) fn new(mission: Mission, plan: Arc<MissionPlan>) -> Progress {
        Progress {
            fences: FenceSet::new(&mission.fences),
            flown: mission.clone(),
            original: mission,
            plan,
            next_waypoint: 0,
            mission_current: None,
            on_board_version: 0,
            sync_deadline: None,
            sync_id: None,
        }
    }

    /// Where the waypoint `waypoint_id` is in the mission's waypoints.
    pub(super) fn original_index(&self, waypoint_id: u32) -> Option<usize> {
        self.original
            .waypoints
            .iter()
            .position(|w| w.id == waypoint_id)
    }
}
