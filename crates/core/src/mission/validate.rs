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
use super::model::{Fence, FenceShape, Mission, MissionId, Waypoint, WaypointAction};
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
}

impl Default for MissionLimits {
    fn default() -> MissionLimits {
        MissionLimits {
            max_waypoints: 500,
            max_fence_vertices: 10_000,
            max_alt_m: 500.0,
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
}

impl Draft {
    pub(crate) fn from_mission(m: &Mission) -> Draft {
        Draft {
            id: Some(m.id.0.clone()),
            takeoff_alt_m: Some(m.takeoff_alt_m),
            return_point: Some(m.return_point),
            waypoints: Some(m.waypoints.iter().cloned().map(Some).collect()),
            fences: m.fences.iter().cloned().map(Some).collect(),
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
        let fences_ok = self.check_fences(limits, errors);
        if fences_ok && return_ok == Some(true) {
            self.check_containment(&waypoints_ok, errors);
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
            if wp.action == WaypointAction::Land && i != last {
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
