//! The route a list of planned items actually flies, as points joined by
//! straight legs, for the fence checks.
//!
//! The item order is not the route: a DO_JUMP goes back (and is flown its
//! repeat count of times), a loiter circles its centre at its radius, a
//! spline waypoint is reached on a curve, and the route ends at a landing or
//! an RTL. Walking the items the way the autopilot does and sampling the
//! curves gives legs every fence check can use unchanged. Curves are sampled
//! in degrees, which over the few kilometres of a mission is within a metre
//! or two of the curve the autopilot flies; plan a few metres of margin.

use crate::mission::item::{ItemKind, MissionItem, Nav};
use crate::position::LatLon;

/// Points a loiter circle is sampled at.
pub const LOITER_CIRCLE_POINTS: usize = 16;
/// Points a spline leg is sampled at (the waypoint itself included).
pub const SPLINE_LEG_POINTS: usize = 8;
/// A route longer than this (loops unrolled) is refused rather than walked.
pub const MAX_ROUTE_POINTS: usize = 200_000;

/// One point of the flown route.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct RoutePoint {
    /// The item the vehicle flies while on the leg into this point; `None`
    /// for the start and the return at the end.
    pub item: Option<usize>,
    pub position: LatLon,
}

/// How the route ends.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum RouteEnd {
    /// A landing item (the vehicle is down where the route ends).
    Land,
    /// An RTL item: the last point is the return point.
    ReturnToLaunch,
    /// The items ran out: the executor (or the autopilot's end of mission)
    /// brings the vehicle back, so the leg home is part of the route.
    Finished,
    /// A loiter without end: the vehicle circles until told otherwise.
    LoiterForever,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    pub points: Vec<RoutePoint>,
    pub end: RouteEnd,
}

/// Why a route cannot be walked.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RouteError {
    #[error("the route unrolls to more than {max} points (DO_JUMP loops too long)")]
    TooLong { max: usize },
}

/// The route `items` fly from `start` (the take-off point), returning to
/// `home` after an RTL. Items without a usable position (an unset take-off
/// or landing position means "here") add no point.
pub fn flown_route(
    items: &[MissionItem],
    start: LatLon,
    home: LatLon,
) -> Result<Route, RouteError> {
    let mut points = vec![RoutePoint {
        item: None,
        position: start,
    }];
    let mut remaining: Vec<Option<i64>> = vec![None; items.len()];
    let mut pc = 0usize;
    let mut steps = 0usize;
    let end = loop {
        let Some(it) = items.get(pc) else {
            break RouteEnd::Finished;
        };
        steps += 1;
        if steps > MAX_ROUTE_POINTS || points.len() > MAX_ROUTE_POINTS {
            return Err(RouteError::TooLong {
                max: MAX_ROUTE_POINTS,
            });
        }
        let here = points.last().map_or(start, |p| p.position);
        match it.kind() {
            ItemKind::Jump => {
                let target = it.params[0] as i64 - 1;
                let left = remaining[pc].get_or_insert(it.params[1] as i64);
                // A jump repeated for ever (-1) is flown once here: every leg
                // of the loop is then checked, and more passes add none.
                if *left != 0 && target >= 0 && (target as usize) < items.len() {
                    *left = if *left < 0 { 0 } else { *left - 1 };
                    pc = target as usize;
                    continue;
                }
            }
            ItemKind::Navigation(nav) => {
                let position = it.location().map(|l| l.lat_lon());
                match nav {
                    Nav::ReturnToLaunch => {
                        points.push(RoutePoint {
                            item: Some(pc),
                            position: home,
                        });
                        break RouteEnd::ReturnToLaunch;
                    }
                    Nav::Land | Nav::VtolLand => {
                        points.push(RoutePoint {
                            item: Some(pc),
                            position: position.unwrap_or(here),
                        });
                        break RouteEnd::Land;
                    }
                    Nav::SplineWaypoint => {
                        if let Some(p) = position {
                            let before = points
                                .len()
                                .checked_sub(2)
                                .map_or(here, |i| points[i].position);
                            let after = next_position(items, pc + 1).unwrap_or(p);
                            for k in 1..=SPLINE_LEG_POINTS {
                                let t = k as f64 / SPLINE_LEG_POINTS as f64;
                                points.push(RoutePoint {
                                    item: Some(pc),
                                    position: catmull_rom(before, here, p, after, t),
                                });
                            }
                        }
                    }
                    Nav::LoiterUnlimited
                    | Nav::LoiterTurns
                    | Nav::LoiterTime
                    | Nav::LoiterToAlt => {
                        let center = position.unwrap_or(here);
                        points.push(RoutePoint {
                            item: Some(pc),
                            position: center,
                        });
                        let radius_m = it.loiter_radius_m().unwrap_or(0.0).abs();
                        if radius_m > 0.0 && radius_m.is_finite() {
                            for k in 0..=LOITER_CIRCLE_POINTS {
                                let bearing = 360.0 * k as f64 / LOITER_CIRCLE_POINTS as f64;
                                points.push(RoutePoint {
                                    item: Some(pc),
                                    position: center.destination(bearing, radius_m),
                                });
                            }
                            // Back over the centre: the next leg leaves from
                            // the circle, which these radii already cover.
                            points.push(RoutePoint {
                                item: Some(pc),
                                position: center,
                            });
                        }
                        if nav == Nav::LoiterUnlimited {
                            break RouteEnd::LoiterForever;
                        }
                    }
                    Nav::Takeoff | Nav::VtolTakeoff | Nav::Waypoint | Nav::Delay => {
                        if let Some(p) = position {
                            points.push(RoutePoint {
                                item: Some(pc),
                                position: p,
                            });
                        }
                    }
                }
            }
            ItemKind::LandStart | ItemKind::PassThrough | ItemKind::Unknown => {}
        }
        pc += 1;
    };
    if end == RouteEnd::Finished {
        points.push(RoutePoint {
            item: None,
            position: home,
        });
    }
    Ok(Route { points, end })
}

fn next_position(items: &[MissionItem], from: usize) -> Option<LatLon> {
    items
        .iter()
        .skip(from)
        .filter(|i| i.is_navigation())
        .find_map(|i| i.location().map(|l| l.lat_lon()))
}

/// The Catmull-Rom curve from `p1` to `p2` at `t` in 0..=1.
fn catmull_rom(p0: LatLon, p1: LatLon, p2: LatLon, p3: LatLon, t: f64) -> LatLon {
    let f = |a: f64, b: f64, c: f64, d: f64| {
        0.5 * ((2.0 * b)
            + (-a + c) * t
            + (2.0 * a - 5.0 * b + 4.0 * c - d) * t * t
            + (-a + 3.0 * b - 3.0 * c + d) * t * t * t)
    };
    LatLon::new(
        f(p0.lat_deg, p1.lat_deg, p2.lat_deg, p3.lat_deg),
        f(p0.lon_deg, p1.lon_deg, p2.lon_deg, p3.lon_deg),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::item::{cmd, frame};
    use crate::position::{AltFrame, Location};

    const HOME: LatLon = LatLon::new(-35.0, 149.0);

    fn at(command: u16, north_m: f64) -> MissionItem {
        let p = HOME.destination(0.0, north_m);
        MissionItem::located(
            command,
            [0.0; 4],
            &Location::new(p.lat_deg, p.lon_deg, 30.0, AltFrame::Relative),
        )
    }

    fn jump(to: usize, repeat: f64) -> MissionItem {
        let mut j = MissionItem::new(cmd::DO_JUMP, frame::MISSION);
        j.params[0] = to as f64;
        j.params[1] = repeat;
        j
    }

    #[test]
    fn a_jump_is_flown_its_repeat_count_then_the_route_goes_on() {
        let items = vec![
            at(cmd::NAV_WAYPOINT, 100.0),
            at(cmd::NAV_WAYPOINT, 200.0),
            jump(1, 2.0),
            at(cmd::NAV_WAYPOINT, 300.0),
        ];
        let r = flown_route(&items, HOME, HOME).unwrap();
        let flown: Vec<Option<usize>> = r.points.iter().map(|p| p.item).collect();
        assert_eq!(
            flown,
            vec![
                None,
                Some(0),
                Some(1),
                Some(0),
                Some(1),
                Some(0),
                Some(1),
                Some(3),
                None
            ]
        );
        assert_eq!(r.end, RouteEnd::Finished);
    }

    #[test]
    fn a_loiter_covers_its_circle_and_a_landing_ends_the_route() {
        let mut loiter = at(cmd::NAV_LOITER_TURNS, 500.0);
        loiter.params[2] = 80.0;
        let items = vec![loiter, at(cmd::NAV_LAND, 0.0), at(cmd::NAV_WAYPOINT, 900.0)];
        let r = flown_route(&items, HOME, HOME).unwrap();
        let center = HOME.destination(0.0, 500.0);
        let far = r
            .points
            .iter()
            .filter(|p| p.item == Some(0))
            .map(|p| p.position.distance_m(&center))
            .fold(0.0, f64::max);
        assert!((far - 80.0).abs() < 0.5, "{far}");
        assert_eq!(r.end, RouteEnd::Land);
        assert!(r.points.iter().all(|p| p.item != Some(2)));
    }

    #[test]
    fn a_spline_leg_bends_and_ends_at_its_waypoint() {
        let east = HOME.destination(90.0, 300.0);
        let spline = MissionItem::located(
            cmd::NAV_SPLINE_WAYPOINT,
            [0.0; 4],
            &Location::new(east.lat_deg, east.lon_deg, 30.0, AltFrame::Relative),
        );
        let items = vec![
            at(cmd::NAV_WAYPOINT, 300.0),
            spline,
            at(cmd::NAV_WAYPOINT, 0.0),
        ];
        let r = flown_route(&items, HOME, HOME).unwrap();
        let legs: Vec<LatLon> = r
            .points
            .iter()
            .filter(|p| p.item == Some(1))
            .map(|p| p.position)
            .collect();
        assert_eq!(legs.len(), SPLINE_LEG_POINTS);
        assert!(legs.last().unwrap().distance_m(&east) < 0.01);
        // The midpoint lies off the straight chord.
        let chord_mid = LatLon::new(
            (legs.last().unwrap().lat_deg + HOME.destination(0.0, 300.0).lat_deg) / 2.0,
            (legs.last().unwrap().lon_deg + HOME.destination(0.0, 300.0).lon_deg) / 2.0,
        );
        assert!(legs[SPLINE_LEG_POINTS / 2 - 1].distance_m(&chord_mid) > 5.0);
    }

    #[test]
    fn an_endless_loop_is_walked_once_and_a_huge_one_refused() {
        let items = vec![at(cmd::NAV_WAYPOINT, 100.0), jump(1, -1.0)];
        let r = flown_route(&items, HOME, HOME).unwrap();
        assert_eq!(r.points.iter().filter(|p| p.item == Some(0)).count(), 2);
        let items = vec![at(cmd::NAV_WAYPOINT, 100.0), jump(1, 1e9)];
        assert_eq!(
            flown_route(&items, HOME, HOME),
            Err(RouteError::TooLong {
                max: MAX_ROUTE_POINTS
            })
        );
    }
}
