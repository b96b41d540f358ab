//! Mission patching in flight: a middle waypoint on an operator-confirmed
//! target, and the route resumed after target-follow.
//!
//! Both are pure functions from the original mission and where the vehicle
//! is to a new mission, or a typed reason why not. A route mxd built is
//! patched into the rest of the route flown from where the vehicle is. A
//! planned mission keeps every item as planned: the middle waypoint goes in
//! as one more item, and the resume only makes the next waypoint's item
//! current again, so the camera, speed and jump items the operator planned
//! stay in place and numbered as planned. A patch must pass the same
//! fence and validation rules as the mission it replaces, plus the legs only
//! it flies (current position → target, target → route): a hint that would
//! take the vehicle out of the inclusion fence or through an exclusion fence
//! is refused and the original mission goes on untouched.

use thiserror::Error;

use crate::geofence::{FenceBreach, FenceSet};
use crate::mission::item::{MissionItem, cmd};
use crate::mission::{
    Mission, MissionErrorKind, MissionErrors, MissionLimits, Waypoint, WaypointAction, validate,
};
use crate::position::{LatLon, Location};

/// Why a patch was refused. The original mission is unchanged in every case.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum PatchRejected {
    #[error("next waypoint index {next_index} is past the mission's {waypoint_count} waypoints")]
    NextIndexOutOfRange {
        next_index: usize,
        waypoint_count: usize,
    },
    #[error("target ({lat_deg}, {lon_deg}, {alt_m} m) is not a finite position")]
    TargetNotFinite {
        lat_deg: f64,
        lon_deg: f64,
        alt_m: f64,
    },
    #[error("current position ({lat_deg}, {lon_deg}) is not a finite position")]
    CurrentNotFinite { lat_deg: f64, lon_deg: f64 },
    #[error("target ({lat_deg}, {lon_deg}) is {breach}")]
    TargetOutsideFences {
        lat_deg: f64,
        lon_deg: f64,
        breach: FenceBreach,
    },
    #[error("the leg from the current position to the target: {breach}")]
    LegToTarget { breach: FenceBreach },
    #[error("the leg from the target back to the route: {breach}")]
    LegBackToRoute { breach: FenceBreach },
    #[error("the leg from the current position back to the route: {breach}")]
    LegResumingRoute { breach: FenceBreach },
    #[error("the patched mission is invalid: {reason}")]
    InvalidMission { reason: String },
    #[error("hints are only taken in FLY_MISSION, not in {state}")]
    NotFlyingMission { state: &'static str },
    #[error("the vehicle is following a target; the hint waits for the follow to end")]
    FollowingTarget,
    #[error("a mission upload is already in progress")]
    UploadInProgress,
    #[error("the executor is halted after a failed transition")]
    Halted,
    #[error("no position telemetry yet")]
    NoPosition,
    #[error("a failsafe ({action}) is in command")]
    FailsafeActive { action: &'static str },
    #[error(
        "the middle waypoint would go inside the loop that the DO_JUMP at item {jump_item} repeats, and be flown on every pass"
    )]
    InsideJumpLoop { jump_item: usize },
}

/// The route current position → `target` → the original route from waypoint
/// `next_index` (the first not yet reached) on.
///
/// `fences` must be prepared from `original.fences`. The vehicle flies the
/// returned mission's first waypoint straight from where it is, so that leg is
/// checked here on top of [`validate`].
pub fn insert_middle_waypoint(
    original: &Mission,
    next_index: usize,
    current: Location,
    target: Location,
    fences: &FenceSet,
    limits: &MissionLimits,
) -> Result<Mission, PatchRejected> {
    check_index(original, next_index)?;
    check_current(current)?;
    if !(target.lat_deg.is_finite() && target.lon_deg.is_finite() && target.alt_m.is_finite()) {
        return Err(PatchRejected::TargetNotFinite {
            lat_deg: target.lat_deg,
            lon_deg: target.lon_deg,
            alt_m: target.alt_m,
        });
    }
    let t = target.lat_lon();
    fences
        .check_point(t)
        .map_err(|breach| PatchRejected::TargetOutsideFences {
            lat_deg: t.lat_deg,
            lon_deg: t.lon_deg,
            breach,
        })?;
    fences
        .check_leg(current.lat_lon(), t)
        .map_err(|breach| PatchRejected::LegToTarget { breach })?;
    fences
        .check_leg(t, rejoin_point(original, next_index))
        .map_err(|breach| PatchRejected::LegBackToRoute { breach })?;

    let middle = Waypoint {
        id: fresh_waypoint_id(original),
        location: target,
        speed_m_s: None,
        hold: std::time::Duration::ZERO,
        action: WaypointAction::FlyThrough,
    };
    if original.is_planned() {
        return insert_planned(original, next_index, middle, limits);
    }
    let mut waypoints = Vec::with_capacity(original.waypoints.len() - next_index + 1);
    waypoints.push(middle);
    waypoints.extend(rest_of_route(original, next_index));
    finish(original, waypoints, limits, false)
}

/// The middle waypoint as one more NAV_WAYPOINT item of a planned mission,
/// just before the item of waypoint `next_index`: the DO items before that
/// item ran when the vehicle left the previous one, and run again only if
/// they followed the new item. With every waypoint reached it goes before
/// the navigation item that ends the flight (an RTL), or last. DO_JUMP
/// targets at or after it move up by one; so do the areas after it, and an
/// area it lands in now holds one more item (its export falls back to
/// simple items). Yaw is NaN: the autopilot's own heading rule.
fn insert_planned(
    original: &Mission,
    next_index: usize,
    middle: Waypoint,
    limits: &MissionLimits,
) -> Result<Mission, PatchRejected> {
    let at = insertion_item(&original.items, next_index);
    if let Some(jump) = jump_loop_around(&original.items, at) {
        return Err(PatchRejected::InsideJumpLoop {
            jump_item: jump + 1,
        });
    }
    let mut items = original.items.clone();
    for it in &mut items {
        if it.jump_target().is_some_and(|t| t >= at) {
            it.params[0] += 1.0;
        }
    }
    items.insert(
        at,
        MissionItem::located(
            cmd::NAV_WAYPOINT,
            [0.0, 0.0, 0.0, f64::NAN],
            &middle.location,
        ),
    );
    let mut areas = original.areas.clone();
    for area in &mut areas {
        if area.first_item >= at {
            area.first_item += 1;
        } else if at < area.first_item + area.item_count {
            area.item_count += 1;
        }
    }
    let mut waypoints = original.waypoints.clone();
    waypoints.insert(next_index, middle);
    let patched = Mission {
        waypoints,
        items,
        areas,
        ..original.clone()
    };
    validate(&patched, limits).map_err(|errors| PatchRejected::InvalidMission {
        reason: errors.to_string(),
    })?;
    Ok(patched)
}

/// Where a middle waypoint goes among planned `items`: the index of the
/// item of waypoint `next_index`, or with none left the first navigation
/// item after the last waypoint's, or the end.
fn insertion_item(items: &[MissionItem], next_index: usize) -> usize {
    let waypoint_items: Vec<usize> = items
        .iter()
        .enumerate()
        .filter(|(_, it)| it.is_waypoint())
        .map(|(k, _)| k)
        .collect();
    if let Some(&k) = waypoint_items.get(next_index) {
        return k;
    }
    let after = waypoint_items.last().map_or(0, |k| k + 1);
    items[after..]
        .iter()
        .position(MissionItem::is_navigation)
        .map_or(items.len(), |k| after + k)
}

/// The DO_JUMP (its index) whose loop an item inserted at `at` would sit
/// in: a jump back to `at` or before, from `at` or after. A jump that
/// repeats 0 times never jumps.
fn jump_loop_around(items: &[MissionItem], at: usize) -> Option<usize> {
    items.iter().enumerate().position(|(j, it)| {
        it.jump_target().is_some_and(|t| t < at) && it.params[1] != 0.0 && at <= j
    })
}

/// The original route from waypoint `next_index` on, flown straight from
/// `current`: what the vehicle returns to when target-follow ends. A
/// planned mission comes back unchanged: its next waypoint's item is made
/// current again.
pub fn resume_after_follow(
    original: &Mission,
    next_index: usize,
    current: Location,
    fences: &FenceSet,
    limits: &MissionLimits,
) -> Result<Mission, PatchRejected> {
    check_index(original, next_index)?;
    check_current(current)?;
    fences
        .check_leg(current.lat_lon(), rejoin_point(original, next_index))
        .map_err(|breach| PatchRejected::LegResumingRoute { breach })?;
    if original.is_planned() {
        return Ok(original.clone());
    }
    finish(original, rest_of_route(original, next_index), limits, true)
}

fn check_index(original: &Mission, next_index: usize) -> Result<(), PatchRejected> {
    if next_index > original.waypoints.len() {
        return Err(PatchRejected::NextIndexOutOfRange {
            next_index,
            waypoint_count: original.waypoints.len(),
        });
    }
    Ok(())
}

fn check_current(current: Location) -> Result<(), PatchRejected> {
    if current.lat_deg.is_finite() && current.lon_deg.is_finite() {
        Ok(())
    } else {
        Err(PatchRejected::CurrentNotFinite {
            lat_deg: current.lat_deg,
            lon_deg: current.lon_deg,
        })
    }
}

/// Where the route picks up again: the next unvisited waypoint, or the
/// return point when every waypoint has been reached.
fn rejoin_point(original: &Mission, next_index: usize) -> LatLon {
    original
        .waypoints
        .get(next_index)
        .map_or(original.return_point.lat_lon(), |w| w.location.lat_lon())
}

/// The waypoints from `next_index` on. The speed the original route had set
/// by then is carried onto the first of them, since the DO_CHANGE_SPEED items
/// before it are not in the patched plan.
fn rest_of_route(original: &Mission, next_index: usize) -> Vec<Waypoint> {
    let mut rest: Vec<Waypoint> = original.waypoints[next_index..].to_vec();
    let speed_in_force = original.waypoints[..next_index]
        .iter()
        .rev()
        .find_map(|w| w.speed_m_s);
    if let (Some(first), Some(speed)) = (rest.first_mut(), speed_in_force) {
        first.speed_m_s.get_or_insert(speed);
    }
    rest
}

/// One more than any waypoint id and, for a planned mission, than any item
/// number, so a middle waypoint is never named like a planned item.
fn fresh_waypoint_id(original: &Mission) -> u32 {
    let items = u32::try_from(original.items.len()).unwrap_or(u32::MAX);
    let max = original
        .waypoints
        .iter()
        .map(|w| w.id)
        .max()
        .unwrap_or(0)
        .max(items);
    match max.checked_add(1) {
        Some(id) => id,
        None => (0..=u32::MAX)
            .find(|id| !original.waypoints.iter().any(|w| w.id == *id))
            .unwrap_or(0),
    }
}

/// Builds the patched mission and validates it. The validator's leg from the
/// return point to the first waypoint is not flown by a patch (the vehicle
/// starts from where it is, and that leg is checked by the caller), so its
/// complaints are dropped; so is "no waypoints" when resuming after the last
/// one, which simply flies home.
fn finish(
    original: &Mission,
    waypoints: Vec<Waypoint>,
    limits: &MissionLimits,
    may_be_empty: bool,
) -> Result<Mission, PatchRejected> {
    let patched = Mission {
        id: original.id.clone(),
        takeoff_alt_m: original.takeoff_alt_m,
        waypoints,
        fences: original.fences.clone(),
        return_point: original.return_point,
        items: Vec::new(),
        areas: Vec::new(),
        planned_home: original.planned_home,
        plan_meta: original.plan_meta,
    };
    if let Err(errors) = validate(&patched, limits) {
        let relevant: Vec<_> = errors
            .0
            .into_iter()
            .filter(|e| match &e.reason {
                MissionErrorKind::LegLeavesInclusion { from, .. }
                | MissionErrorKind::LegCrossesExclusion { from, .. } => {
                    !(from == "return_point" && e.path == "waypoints[0]")
                }
                MissionErrorKind::NoWaypoints => !may_be_empty,
                _ => true,
            })
            .collect();
        if !relevant.is_empty() {
            return Err(PatchRejected::InvalidMission {
                reason: MissionErrors(relevant).to_string(),
            });
        }
    }
    Ok(patched)
}
