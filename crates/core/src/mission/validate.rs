//! Semantic checks of a mission: ranges, counts, fence geometry, and that
//! every waypoint and every leg keeps to the fences.
//!
//! The same checks run on a mission just parsed from JSON or QGC, on a
//! mission the executor has patched with a middle waypoint, and in the
//! pre-flight BIT, so a mission is judged by one set of rules wherever it
//! came from. They work on a [`Draft`], in which a part the parser could not
//! read is absent, so that one broken waypoint does not hide the problems of
//! the others. Fence containment is only checked once every fence is sound,
//! since a broken fence would make every answer about it meaningless.
//!
//! Legs: return point → first waypoint, each waypoint → the next, and last
//! waypoint → return point. The last leg is checked even when the mission
//! lands at its last waypoint, because an RTL may fly it. Redundant reports
//! are left out: a leg is not blamed for leaving an inclusion fence when one
//! of its ends is already reported outside, nor for crossing an exclusion
//! fence that one of its ends is already reported inside.

use std::collections::HashMap;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::error::{Bounds, MissionError, MissionErrorKind as K, MissionErrors};
use super::item::{ItemKind, MissionItem, Nav, alt_frame_of};
use super::model::{Fence, FenceShape, Mission, MissionId, Waypoint, WaypointAction};
use super::route::flown_route;
use crate::geofence::{BreachKind, FenceSet, polygon_self_intersection};
use crate::position::{AltFrame, LatLon, Location};

/// Limits on what a mission may contain.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionLimits {
    pub max_waypoints: usize,
    /// Per polygon.
    pub max_fence_vertices: usize,
    /// The highest altitude allowed above home or terrain, in metres.
    pub max_alt_m: f64,
    /// Upload commands mxd does not know unchanged instead of refusing them.
    /// Set from the configuration's `mission.pass_through_unknown`, not here.
    #[serde(skip)]
    pub pass_through_unknown: bool,
    /// What is known of the ground; from the configuration's `mission.terrain`.
    #[serde(skip)]
    pub terrain: Terrain,
}

/// What mxd knows of the ground under the mission.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Terrain {
    /// No terrain data: terrain-relative altitudes are refused.
    #[default]
    None,
    /// The operator declares the ground flat at the home's height (a flat
    /// field, a simulator): a height above terrain is a height above home,
    /// and mxd answers the autopilot's terrain requests with that height.
    Flat,
}

impl Default for MissionLimits {
    fn default() -> MissionLimits {
        MissionLimits {
            max_waypoints: 500,
            max_fence_vertices: 10_000,
            max_alt_m: 500.0,
            pass_through_unknown: false,
            terrain: Terrain::None,
        }
    }
}

pub(crate) const LAT_BOUNDS: Bounds = Bounds::new(-90.0, 90.0);
pub(crate) const LON_BOUNDS: Bounds = Bounds::new(-180.0, 180.0);
/// Altitudes above mean sea level: from the Dead Sea shore to well above any
/// mission a small UAV flies.
pub(crate) const AMSL_ALT_BOUNDS: Bounds = Bounds::new(-500.0, 10_000.0);
/// Longest hold accepted, in seconds: a day.
pub(crate) const MAX_HOLD_S: f64 = 86_400.0;

/// Runs every semantic check on an already-built mission.
pub fn validate(m: &Mission, limits: &MissionLimits) -> Result<(), MissionErrors> {
    let mut errors = Vec::new();
    Draft::from_mission(m).check(limits, &mut errors);
    MissionErrors::result(errors)
}

/// A mission as far as it could be read; `None` marks a part that could not
/// be, whose problem has already been reported.
#[derive(Clone, Debug, Default)]
pub(crate) struct Draft {
    pub id: Option<String>,
    pub takeoff_alt_m: Option<f64>,
    pub return_point: Option<Location>,
    /// `None` when the waypoint list itself could not be read.
    pub waypoints: Option<Vec<Option<Waypoint>>>,
    pub fences: Vec<Option<Fence>>,
    /// The planned items, for a mission that flies them as planned.
    pub items: Vec<MissionItem>,
    /// The planned home's altitude AMSL, when the file gives one: AMSL
    /// altitudes are then checked against the limits above home.
    pub home_amsl_m: Option<f64>,
    pub areas: Vec<super::model::PlannedArea>,
    pub planned_home: Option<Location>,
    pub plan_meta: Option<super::model::PlanMeta>,
}

impl Draft {
    pub(crate) fn from_mission(m: &Mission) -> Draft {
        Draft {
            id: Some(m.id.0.clone()),
            takeoff_alt_m: Some(m.takeoff_alt_m),
            return_point: Some(m.return_point),
            waypoints: Some(m.waypoints.iter().cloned().map(Some).collect()),
            fences: m.fences.iter().cloned().map(Some).collect(),
            items: m.items.clone(),
            home_amsl_m: None,
            areas: m.areas.clone(),
            planned_home: m.planned_home,
            plan_meta: m.plan_meta,
        }
    }

    /// The mission, if every part of it was read.
    pub(crate) fn into_mission(self) -> Option<Mission> {
        Some(Mission {
            id: MissionId(self.id?),
            takeoff_alt_m: self.takeoff_alt_m?,
            waypoints: self.waypoints?.into_iter().collect::<Option<Vec<_>>>()?,
            fences: self.fences.into_iter().collect::<Option<Vec<_>>>()?,
            return_point: self.return_point?,
            items: self.items,
            areas: self.areas,
            planned_home: self.planned_home,
            plan_meta: self.plan_meta,
        })
    }

    pub(crate) fn check(&self, limits: &MissionLimits, errors: &mut Vec<MissionError>) {
        if let Some(id) = &self.id {
            check_id(id, errors);
        }
        if let Some(alt_m) = self.takeoff_alt_m {
            check_positive_in("takeoff_alt_m", alt_m, limits.max_alt_m, errors);
        }
        let return_ok = self
            .return_point
            .map(|rp| check_location("return_point", &rp, limits, errors));
        let waypoints_ok = self.check_waypoints(limits, errors);
        let items_ok = self.check_items(limits, errors);
        let fences_ok = self.check_fences(limits, errors);
        if fences_ok && return_ok == Some(true) {
            if self.items.is_empty() {
                self.check_containment(&waypoints_ok, errors);
            } else if items_ok && waypoints_ok.iter().all(|ok| *ok) {
                self.check_route_containment(errors);
            }
        }
    }

    /// Checks planned items one by one; returns whether they are sound
    /// enough to walk their route.
    fn check_items(&self, limits: &MissionLimits, errors: &mut Vec<MissionError>) -> bool {
        let before = errors.len();
        if self.items.len() > limits.max_waypoints {
            errors.push(MissionError::new(
                "items",
                K::TooManyWaypoints {
                    count: self.items.len(),
                    max: limits.max_waypoints,
                },
            ));
        }
        for (k, it) in self.items.iter().enumerate() {
            check_item(&format!("items[{k}]"), it, self.items.len(), limits, errors);
            if let (Some(home), Some(super::item::frame::GLOBAL | super::item::frame::GLOBAL_INT)) =
                (self.home_amsl_m, it.has_position().then_some(it.frame))
                && it.params[6].is_finite()
                && !it.position_unset()
            {
                let above_home_m = it.params[6] - home;
                if !(0.0..=limits.max_alt_m).contains(&above_home_m) {
                    errors.push(MissionError::new(
                        format!("items[{k}].params[6]"),
                        K::AmslOutsideLimits {
                            alt_m: it.params[6],
                            above_home_m: round3(above_home_m),
                            max_m: limits.max_alt_m,
                        },
                    ));
                }
            }
        }
        errors.len() == before
    }

    /// Planned items: every leg of the route they fly (loops unrolled,
    /// loiter circles and spline curves sampled) keeps to the fences. One
    /// problem per item, fence and kind, however many samples show it.
    fn check_route_containment(&self, errors: &mut Vec<MissionError>) {
        let Some(return_point) = self.return_point else {
            return;
        };
        let fences: Vec<Fence> = self.fences.iter().flatten().cloned().collect();
        let route = match flown_route(&self.items, return_point.lat_lon(), return_point.lat_lon()) {
            Ok(route) => route,
            Err(e) => {
                errors.push(MissionError::new("items", K::Route(e)));
                return;
            }
        };
        if fences.is_empty() {
            return;
        }
        let set = FenceSet::new(&fences);
        let path_of = |item: Option<usize>| {
            item.map_or("return_point".to_string(), |k| format!("items[{k}]"))
        };
        let mut seen: Vec<(String, usize, u8)> = Vec::new();
        let mut report =
            |errors: &mut Vec<MissionError>, path: String, fence: usize, tag: u8, kind: K| {
                if !seen
                    .iter()
                    .any(|(p, f, t)| *p == path && *f == fence && *t == tag)
                {
                    seen.push((path.clone(), fence, tag));
                    errors.push(MissionError::new(path, kind));
                }
            };
        let mut outside = vec![false; route.points.len()];
        let mut inside: Vec<Vec<usize>> = vec![Vec::new(); route.points.len()];
        for (n, point) in route.points.iter().enumerate() {
            for breach in set.point_breaches(point.position) {
                let path = path_of(point.item);
                match breach.breach {
                    BreachKind::OutsideInclusion => {
                        outside[n] = true;
                        report(
                            errors,
                            path,
                            breach.fence_index.unwrap_or(usize::MAX),
                            0,
                            K::OutsideInclusion {
                                fence: breach.fence_index,
                            },
                        );
                    }
                    _ => {
                        let fence = breach.fence_index.unwrap_or(usize::MAX);
                        inside[n].push(fence);
                        report(errors, path, fence, 1, K::InsideExclusion { fence });
                    }
                }
            }
        }
        for n in 1..route.points.len() {
            let (a, b) = (&route.points[n - 1], &route.points[n]);
            for breach in set.leg_breaches(a.position, b.position) {
                let from = path_of(a.item);
                let to = path_of(b.item);
                match breach.breach {
                    BreachKind::LegLeavesInclusion => {
                        if !outside[n - 1] && !outside[n] {
                            let fence = breach.fence_index;
                            report(
                                errors,
                                to,
                                fence.unwrap_or(usize::MAX),
                                2,
                                K::LegLeavesInclusion { from, fence },
                            );
                        }
                    }
                    _ => {
                        let fence = breach.fence_index.unwrap_or(usize::MAX);
                        if !inside[n - 1].contains(&fence) && !inside[n].contains(&fence) {
                            report(errors, to, fence, 3, K::LegCrossesExclusion { from, fence });
                        }
                    }
                }
            }
        }
    }

    /// Checks each waypoint and the list; returns, per waypoint, whether its
    /// position is sound enough to test against the fences.
    fn check_waypoints(&self, limits: &MissionLimits, errors: &mut Vec<MissionError>) -> Vec<bool> {
        let Some(waypoints) = &self.waypoints else {
            return Vec::new();
        };
        if waypoints.is_empty() {
            errors.push(MissionError::new("waypoints", K::NoWaypoints));
        }
        if waypoints.len() > limits.max_waypoints {
            errors.push(MissionError::new(
                "waypoints",
                K::TooManyWaypoints {
                    count: waypoints.len(),
                    max: limits.max_waypoints,
                },
            ));
        }
        let mut first_with_id: HashMap<u32, usize> = HashMap::new();
        let last = waypoints.len().saturating_sub(1);
        let mut sound = Vec::with_capacity(waypoints.len());
        for (i, wp) in waypoints.iter().enumerate() {
            let Some(wp) = wp else {
                sound.push(false);
                continue;
            };
            let path = format!("waypoints[{i}]");
            match first_with_id.get(&wp.id) {
                Some(&first) => errors.push(MissionError::new(
                    format!("{path}.id"),
                    K::DuplicateWaypointId { id: wp.id, first },
                )),
                None => {
                    first_with_id.insert(wp.id, i);
                }
            }
            sound.push(check_location(&path, &wp.location, limits, errors));
            if let Some(speed_m_s) = wp.speed_m_s {
                let path = format!("{path}.speed_m_s");
                if !speed_m_s.is_finite() {
                    errors.push(MissionError::new(path, K::NotFinite(speed_m_s)));
                } else if speed_m_s <= 0.0 {
                    errors.push(MissionError::new(path, K::NotPositive(speed_m_s)));
                }
            }
            if wp.hold > Duration::from_secs_f64(MAX_HOLD_S) {
                errors.push(MissionError::new(
                    format!("{path}.hold_s"),
                    K::HoldTooLong(wp.hold.as_secs_f64()),
                ));
            }
            if wp.action == WaypointAction::Land && i != last && self.items.is_empty() {
                errors.push(MissionError::new(format!("{path}.action"), K::LandNotLast));
            }
        }
        sound
    }

    /// Checks each fence; returns whether all of them are sound.
    fn check_fences(&self, limits: &MissionLimits, errors: &mut Vec<MissionError>) -> bool {
        let before = errors.len();
        let mut all_read = true;
        for (i, fence) in self.fences.iter().enumerate() {
            let Some(fence) = fence else {
                all_read = false;
                continue;
            };
            match &fence.shape {
                FenceShape::Polygon { vertices } => {
                    check_polygon(&format!("geofences[{i}].polygon"), vertices, limits, errors)
                }
                FenceShape::Circle { center, radius_m } => {
                    let path = format!("geofences[{i}].circle");
                    let center_ok = check_lat_lon(&path, *center, errors);
                    let radius_path = format!("{path}.radius_m");
                    if !radius_m.is_finite() {
                        errors.push(MissionError::new(radius_path, K::NotFinite(*radius_m)));
                    } else if *radius_m <= 0.0 {
                        errors.push(MissionError::new(radius_path, K::NotPositive(*radius_m)));
                    } else if center_ok {
                        let half_lon_deg =
                            radius_m / (111_195.0 * center.lat_deg.to_radians().cos().max(1e-9));
                        if center.lon_deg - half_lon_deg < -180.0
                            || center.lon_deg + half_lon_deg > 180.0
                        {
                            errors.push(MissionError::new(
                                path,
                                K::SpansAntimeridian {
                                    span_deg: round3(2.0 * half_lon_deg),
                                },
                            ));
                        }
                    }
                }
            }
        }
        all_read && errors.len() == before
    }

    fn check_containment(&self, waypoints_ok: &[bool], errors: &mut Vec<MissionError>) {
        let (Some(return_point), Some(waypoints)) = (self.return_point, &self.waypoints) else {
            return;
        };
        let fences: Vec<Fence> = self.fences.iter().flatten().cloned().collect();
        if fences.is_empty() {
            return;
        }
        let set = FenceSet::new(&fences);
        // The route as (path, position), `None` where the position is unsound.
        let mut route: Vec<(String, Option<LatLon>)> =
            vec![("return_point".to_string(), Some(return_point.lat_lon()))];
        for (i, wp) in waypoints.iter().enumerate() {
            let sound = waypoints_ok.get(i).copied().unwrap_or(false);
            let position = wp
                .as_ref()
                .filter(|_| sound)
                .map(|wp| wp.location.lat_lon());
            route.push((format!("waypoints[{i}]"), position));
        }
        // Per route node: outside the inclusion fences, and the exclusion fences it is inside.
        let mut outside = vec![false; route.len()];
        let mut inside_exclusions: Vec<Vec<usize>> = vec![Vec::new(); route.len()];
        for (n, (path, position)) in route.iter().enumerate() {
            let Some(p) = position else { continue };
            for breach in set.point_breaches(*p) {
                match breach.breach {
                    BreachKind::OutsideInclusion => {
                        outside[n] = true;
                        errors.push(MissionError::new(
                            path,
                            K::OutsideInclusion {
                                fence: breach.fence_index,
                            },
                        ));
                    }
                    _ => {
                        let fence = breach.fence_index.unwrap_or(usize::MAX);
                        inside_exclusions[n].push(fence);
                        errors.push(MissionError::new(path, K::InsideExclusion { fence }));
                    }
                }
            }
        }
        // Legs: node n-1 → n, then the last waypoint back to the return point.
        let mut legs: Vec<(usize, usize)> = (1..route.len()).map(|n| (n - 1, n)).collect();
        if route.len() > 1 {
            legs.push((route.len() - 1, 0));
        }
        for (from, to) in legs {
            let (Some(a), Some(b)) = (route[from].1, route[to].1) else {
                continue;
            };
            for breach in set.leg_breaches(a, b) {
                let from_path = route[from].0.clone();
                match breach.breach {
                    BreachKind::LegLeavesInclusion => {
                        if !outside[from] && !outside[to] {
                            errors.push(MissionError::new(
                                &route[to].0,
                                K::LegLeavesInclusion {
                                    from: from_path,
                                    fence: breach.fence_index,
                                },
                            ));
                        }
                    }
                    _ => {
                        let fence = breach.fence_index.unwrap_or(usize::MAX);
                        if !inside_exclusions[from].contains(&fence)
                            && !inside_exclusions[to].contains(&fence)
                        {
                            errors.push(MissionError::new(
                                &route[to].0,
                                K::LegCrossesExclusion {
                                    from: from_path,
                                    fence,
                                },
                            ));
                        }
                    }
                }
            }
        }
    }
}

/// One planned item on its own: a known command (or pass-through allowed),
/// params the autopilot can store, a global frame and a sound position where
/// it has one, terrain frames refused (mxd has no terrain data), and a
/// DO_JUMP that lands on an item.
fn check_item(
    path: &str,
    it: &MissionItem,
    count: usize,
    limits: &MissionLimits,
    errors: &mut Vec<MissionError>,
) {
    let kind = it.kind();
    if kind == ItemKind::Unknown && !limits.pass_through_unknown {
        errors.push(MissionError::new(
            format!("{path}.command"),
            K::UnknownCommand { command: it.name() },
        ));
        return;
    }
    let nav = it.nav();
    let positioned = it.has_position();
    for (i, p) in it.params.iter().enumerate() {
        if p.is_infinite() {
            errors.push(MissionError::new(
                format!("{path}.params[{i}]"),
                K::NotFinite(*p),
            ));
        }
    }
    if positioned {
        match alt_frame_of(it.frame) {
            None if kind == ItemKind::PassThrough && it.position_unset() => {}
            None => errors.push(MissionError::new(
                format!("{path}.frame"),
                K::NotGlobalFrame { frame: it.frame },
            )),
            Some(AltFrame::Terrain) if limits.terrain == Terrain::None => errors.push(
                MissionError::new(format!("{path}.frame"), K::TerrainWithoutData),
            ),
            Some(_) => {}
        }
        // One rule for lat/lon 0 (or null): "here" only where ArduPilot
        // and PX4 both read it so, a take-off or a landing; anywhere the
        // vehicle flies to, PX4 would take it as a position.
        let needs_position = matches!(
            nav,
            Some(
                Nav::Waypoint
                    | Nav::SplineWaypoint
                    | Nav::LoiterUnlimited
                    | Nav::LoiterTurns
                    | Nav::LoiterTime
                    | Nav::LoiterToAlt
            )
        );
        if needs_position && it.position_unset() {
            errors.push(MissionError::new(
                path,
                K::NoPosition { command: it.name() },
            ));
        }
    }
    let seconds = match nav {
        Some(Nav::Waypoint | Nav::LoiterTime | Nav::Delay) => Some(it.params[0]),
        _ if it.command == super::item::cmd::CONDITION_DELAY => Some(it.params[0]),
        _ => None,
    };
    if let Some(s) = seconds.filter(|s| s.is_finite()) {
        if s < 0.0 && !(nav == Some(Nav::Delay) && s == -1.0) {
            errors.push(MissionError::new(
                format!("{path}.params[0]"),
                K::Negative(s),
            ));
        } else if s > MAX_HOLD_S {
            errors.push(MissionError::new(
                format!("{path}.params[0]"),
                K::HoldTooLong(s),
            ));
        }
    }
    if it.command == super::item::cmd::DO_CHANGE_SPEED {
        // -1 keeps the speed, -2 returns to the default.
        let speed = it.params[1];
        if speed.is_finite() && speed <= 0.0 && speed != -1.0 && speed != -2.0 {
            errors.push(MissionError::new(
                format!("{path}.params[1]"),
                K::NotPositive(speed),
            ));
        }
    }
    if kind == ItemKind::Jump {
        let (target, repeat) = (it.params[0], it.params[1]);
        if !(target.fract() == 0.0 && target >= 1.0 && target <= count as f64) {
            errors.push(MissionError::new(
                format!("{path}.params[0]"),
                K::JumpTargetOutOfRange { target, count },
            ));
        }
        if !(repeat.fract() == 0.0 && repeat >= -1.0) {
            errors.push(MissionError::new(
                format!("{path}.params[1]"),
                K::BadRepeatCount(repeat),
            ));
        }
    }
}

/// The NaN (QGC `null`) params ArduPilot refuses (`AP_Mission`'s
/// `sanity_check_params`: NaN only as the yaw of a waypoint, take-off or
/// landing, and a VTOL landing's approach altitude). Positions are checked
/// as positions. PX4 reads NaN as "unset", so PX4 plans skip this check.
pub(crate) fn check_nan_params(path: &str, it: &MissionItem, errors: &mut Vec<MissionError>) {
    let nav = it.nav();
    if it.kind() == ItemKind::Unknown {
        return;
    }
    let yaw_may_be_nan = matches!(
        nav,
        Some(Nav::Waypoint | Nav::Takeoff | Nav::Land | Nav::VtolTakeoff | Nav::VtolLand)
    );
    let last = if it.has_position() { 4 } else { 7 };
    for (i, p) in it.params.iter().enumerate().take(last) {
        let allowed = (i == 3 && yaw_may_be_nan) || (i == 2 && nav == Some(Nav::VtolLand));
        if p.is_nan() && !allowed {
            errors.push(MissionError::new(
                format!("{path}.params[{i}]"),
                K::NullParam {
                    number: i as u8 + 1,
                    command: it.name(),
                },
            ));
        }
    }
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn check_id(id: &str, errors: &mut Vec<MissionError>) {
    let ok = (1..=64).contains(&id.len())
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if !ok {
        errors.push(MissionError::new("id", K::BadId(id.to_string())));
    }
}

/// `value` must be finite, in `bounds`; returns whether it is.
fn check_in(path: String, value: f64, bounds: Bounds, errors: &mut Vec<MissionError>) -> bool {
    if !value.is_finite() {
        errors.push(MissionError::new(path, K::NotFinite(value)));
        false
    } else if !bounds.contains(value) {
        errors.push(MissionError::new(path, K::OutOfRange { value, bounds }));
        false
    } else {
        true
    }
}

fn check_positive_in(path: &str, value: f64, max: f64, errors: &mut Vec<MissionError>) {
    if value.is_finite() && value <= 0.0 {
        errors.push(MissionError::new(path, K::NotPositive(value)));
    } else {
        check_in(path.to_string(), value, Bounds::new(0.0, max), errors);
    }
}

/// Checks `lat`/`lon` under `path`; returns whether both are sound.
fn check_lat_lon(path: &str, p: LatLon, errors: &mut Vec<MissionError>) -> bool {
    let lat_ok = check_in(format!("{path}.lat"), p.lat_deg, LAT_BOUNDS, errors);
    let lon_ok = check_in(format!("{path}.lon"), p.lon_deg, LON_BOUNDS, errors);
    lat_ok && lon_ok
}

/// Checks a location under `path`; returns whether its horizontal position
/// is sound. The altitude range depends on the frame.
fn check_location(
    path: &str,
    l: &Location,
    limits: &MissionLimits,
    errors: &mut Vec<MissionError>,
) -> bool {
    let horizontal_ok = check_lat_lon(path, l.lat_lon(), errors);
    let alt_bounds = match l.frame {
        AltFrame::Relative | AltFrame::Terrain => Bounds::new(0.0, limits.max_alt_m),
        AltFrame::Amsl => AMSL_ALT_BOUNDS,
    };
    check_in(format!("{path}.alt_m"), l.alt_m, alt_bounds, errors);
    horizontal_ok
}

fn check_polygon(
    path: &str,
    vertices: &[LatLon],
    limits: &MissionLimits,
    errors: &mut Vec<MissionError>,
) {
    let before = errors.len();
    if vertices.len() < 3 {
        errors.push(MissionError::new(path, K::TooFewVertices(vertices.len())));
    }
    if vertices.len() > limits.max_fence_vertices {
        errors.push(MissionError::new(
            path,
            K::TooManyVertices {
                count: vertices.len(),
                max: limits.max_fence_vertices,
            },
        ));
        return;
    }
    for (j, v) in vertices.iter().enumerate() {
        check_in(format!("{path}[{j}][0]"), v.lat_deg, LAT_BOUNDS, errors);
        check_in(format!("{path}[{j}][1]"), v.lon_deg, LON_BOUNDS, errors);
    }
    if errors.len() > before {
        return;
    }
    let (min_lon, max_lon) = vertices
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v.lon_deg), hi.max(v.lon_deg))
        });
    if max_lon - min_lon > 180.0 {
        errors.push(MissionError::new(
            path,
            K::SpansAntimeridian {
                span_deg: round3(max_lon - min_lon),
            },
        ));
        return;
    }
    let n = vertices.len();
    for j in 1..n {
        if vertices[j] == vertices[j - 1] {
            errors.push(MissionError::new(
                format!("{path}[{j}]"),
                K::RepeatedVertex(j),
            ));
        }
    }
    if n >= 2 && vertices[n - 1] == vertices[0] {
        errors.push(MissionError::new(
            format!("{path}[{}]", n - 1),
            K::ClosingVertexRepeated,
        ));
    }
    if errors.len() > before {
        return;
    }
    if let Some((first, second)) = polygon_self_intersection(vertices) {
        errors.push(MissionError::new(
            path,
            K::SelfIntersecting { first, second },
        ));
    }
}
