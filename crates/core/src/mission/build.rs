//! Turning a mission into the item list an airframe variant flies.
//!
//! The operator's mission says where to go; the plan says how this airframe
//! gets there and back down. A multirotor is already airborne when its plan
//! starts (the executor takes off in GUIDED first), so its plan is the route,
//! then a waypoint over the return point and a landing there. A plane takes
//! off and lands inside AUTO, so its plan opens with a take-off item and ends
//! with a DO_LAND_START landing sequence that RTL and the executor can jump
//! to. Fences and the return point travel with the plan so the autopilot's
//! own fence and rally layers match what the executor enforces.

use crate::geofence::FenceSet;
use crate::mission::item::{Nav, cmd};
use crate::mission::landing::{self, Approach, Placement, Wind};
use crate::mission::model::{Mission, Waypoint, WaypointAction};
use crate::mission::plan::{MissionPlan, PlanItem, SpeedKind};
use crate::position::{AltFrame, LatLon, Location};
use crate::vocab::Variant;

/// Waypoint acceptance radius for a multirotor, in metres.
pub const MULTIROTOR_ACCEPTANCE_RADIUS_M: f64 = 2.0;
/// Zero asks the autopilot to use its own radius parameter (WP_RADIUS /
/// NAV_ACC_RAD), which a plane's turn performance dictates.
pub const FIXED_WING_ACCEPTANCE_RADIUS_M: f64 = 0.0;
/// How far before the touchdown point a plane's final approach starts.
pub const FIXED_WING_APPROACH_DISTANCE_M: f64 = 300.0;
/// Altitude above home of the fixed-wing approach waypoint.
pub const FIXED_WING_APPROACH_ALT_M: f64 = 30.0;
/// ArduPlane's default WP_LOITER_RAD, the turn an into-wind final allows
/// for when the plane's own was not read.
pub const FIXED_WING_TURN_RADIUS_M: f64 = 60.0;
/// ArduPlane's default WP_RADIUS, how early it takes a waypoint at a turn,
/// when the plane's own was not read.
pub const FIXED_WING_WP_RADIUS_M: f64 = 90.0;

/// The plan `m` becomes on `variant`. Never fails: a validated mission always
/// has a well-defined plan. A landing sequence mxd adds for a plane has the
/// default approach ([`FIXED_WING_APPROACH_DISTANCE_M`]); see
/// [`build_plan_with`].
pub fn build_plan(m: &Mission, variant: Variant) -> MissionPlan {
    build_plan_with(m, variant, None, None)
}

/// As [`build_plan`], with the approach of an added plane landing sized for
/// the plane (`landing::approach`) when there is one, and turned into
/// `wind` where it fits (`landing::place`).
pub fn build_plan_with(
    m: &Mission,
    variant: Variant,
    approach: Option<&Approach>,
    wind: Option<Wind>,
) -> MissionPlan {
    let landing = added_landing(m, variant, approach, wind);
    if m.is_planned() {
        return build_planned(m, variant, landing);
    }
    let mut items = Vec::with_capacity(m.waypoints.len() * 2 + 4);
    if variant == Variant::FixedWing {
        items.push(PlanItem::Takeoff {
            alt_m: m.takeoff_alt_m,
        });
    }
    let speed_kind = match variant {
        Variant::Multirotor => SpeedKind::Groundspeed,
        Variant::FixedWing => SpeedKind::Airspeed,
    };
    let acceptance_radius_m = match variant {
        Variant::Multirotor => MULTIROTOR_ACCEPTANCE_RADIUS_M,
        Variant::FixedWing => FIXED_WING_ACCEPTANCE_RADIUS_M,
    };
    let lands_on_last = m
        .waypoints
        .last()
        .is_some_and(|w| w.action == WaypointAction::Land);
    let route_len = if lands_on_last {
        m.waypoints.len() - 1
    } else {
        m.waypoints.len()
    };
    for w in &m.waypoints[..route_len] {
        push_waypoint(&mut items, w, acceptance_radius_m, speed_kind);
    }
    let touchdown = match m.waypoints.last() {
        Some(w) if lands_on_last => {
            if let Some(speed_m_s) = w.speed_m_s {
                items.push(PlanItem::ChangeSpeed {
                    speed_m_s,
                    kind: speed_kind,
                });
            }
            w.location
        }
        _ => m.return_point,
    };
    match variant {
        Variant::Multirotor => {
            if !lands_on_last {
                let transit = transit_altitude(m);
                items.push(PlanItem::Waypoint {
                    waypoint_id: None,
                    location: Location {
                        lat_deg: touchdown.lat_deg,
                        lon_deg: touchdown.lon_deg,
                        ..transit
                    },
                    hold: std::time::Duration::ZERO,
                    acceptance_radius_m,
                });
            }
            items.push(PlanItem::Land {
                location: touchdown,
            });
        }
        Variant::FixedWing => {
            if let Some(landing) = landing {
                landing.push(&mut items);
            }
        }
    }
    MissionPlan {
        items,
        fences: m.fences.clone(),
        rally: vec![m.return_point],
    }
}

/// A planned mission flies its items as they are. The one thing mxd adds is
/// what a fixed-wing flight needs and the plan lacks: a take-off first (the
/// plane takes off inside AUTO) and a landing sequence at the end (see
/// [`build_plan`]); DO_JUMP targets move with the items after an added
/// take-off.
fn build_planned(m: &Mission, variant: Variant, landing: Option<AddedLanding>) -> MissionPlan {
    // The waypoints are the waypoint items in order: an item's id is its
    // number as planned, a middle waypoint's the fresh one it was given.
    let mut waypoint_ids = m.waypoints.iter().map(|w| w.id);
    let mut items = Vec::with_capacity(m.items.len() + 4);
    let takes_off = m
        .items
        .iter()
        .find(|i| i.is_navigation())
        .is_some_and(|i| matches!(i.nav(), Some(Nav::Takeoff | Nav::VtolTakeoff)));
    let shift = if variant == Variant::FixedWing && !takes_off {
        items.push(PlanItem::Takeoff {
            alt_m: m.takeoff_alt_m,
        });
        1.0
    } else {
        0.0
    };
    for it in &m.items {
        // A landing is the end of the flight, not a waypoint to reach (an
        // ArduPlane landing never reports reached), as in a built plan.
        let lands_here = matches!(it.nav(), Some(Nav::Land | Nav::VtolLand));
        let id = it
            .is_waypoint()
            .then(|| waypoint_ids.next())
            .flatten()
            .filter(|_| !lands_here);
        let mut item = it.clone();
        if item.command == cmd::DO_JUMP {
            item.params[0] += shift;
        }
        items.push(PlanItem::Planned {
            waypoint_id: id,
            item,
        });
    }
    if let Some(landing) = landing {
        landing.push(&mut items);
    }
    MissionPlan {
        items,
        fences: m.fences.clone(),
        rally: vec![m.return_point],
    }
}

fn push_waypoint(
    items: &mut Vec<PlanItem>,
    w: &Waypoint,
    acceptance_radius_m: f64,
    kind: SpeedKind,
) {
    if let Some(speed_m_s) = w.speed_m_s {
        items.push(PlanItem::ChangeSpeed { speed_m_s, kind });
    }
    let waypoint_id = Some(w.id);
    match w.action {
        WaypointAction::Loiter => {
            items.push(PlanItem::LoiterTime {
                waypoint_id,
                location: w.location,
                hold: w.hold,
            });
        }
        WaypointAction::FlyThrough | WaypointAction::Land => {
            items.push(PlanItem::Waypoint {
                waypoint_id,
                location: w.location,
                hold: w.hold,
                acceptance_radius_m,
            });
        }
    }
}

/// The altitude (and its frame) the multirotor flies home at: that of the
/// last route waypoint, or the take-off altitude when there is none, so the
/// vehicle never descends before it is over the landing point.
fn transit_altitude(m: &Mission) -> Location {
    match m.waypoints.last() {
        Some(w) => w.location,
        None => Location::new(
            m.return_point.lat_deg,
            m.return_point.lon_deg,
            m.takeoff_alt_m,
            AltFrame::Relative,
        ),
    }
}

/// The landing sequence mxd adds at the end of a plane's plan.
#[derive(Clone, Debug, PartialEq)]
pub struct AddedLanding {
    pub placement: Placement,
    /// The approach waypoints' height above the landing point.
    pub height_m: f64,
    /// Where the wheels meet the ground: see [`plane_touchdown`].
    pub touchdown: Location,
}

impl AddedLanding {
    /// DO_LAND_START, the base waypoint when the approach is flown as a
    /// pattern, the entry waypoint when it is turned into the wind, the
    /// approach waypoint, NAV_LAND.
    fn push(&self, items: &mut Vec<PlanItem>) {
        items.push(PlanItem::LandStart);
        let p = &self.placement;
        for point in p.base.iter().chain(&p.entry).chain([&p.approach]) {
            items.push(PlanItem::Waypoint {
                waypoint_id: None,
                location: Location {
                    lat_deg: point.lat_deg,
                    lon_deg: point.lon_deg,
                    alt_m: self.touchdown.alt_m + self.height_m,
                    ..self.touchdown
                },
                hold: std::time::Duration::ZERO,
                acceptance_radius_m: FIXED_WING_ACCEPTANCE_RADIUS_M,
            });
        }
        items.push(PlanItem::Land {
            location: self.touchdown,
        });
    }
}

/// A plane's landing point on the ground. ArduPlane glides down to the
/// NAV_LAND's altitude and flares above it, so it must be the ground's,
/// not the return point's altitude (the height a multirotor flies home at,
/// 60 m in the plane survey: a landing aimed there glides to 60 m and an
/// approach 30 m below it flies into the ground). In the relative frame
/// that is 0 m, home's ground height; AMSL and terrain altitudes are the
/// operator's own statement of the ground and stand.
pub fn plane_touchdown(at: Location) -> Location {
    match at.frame {
        AltFrame::Relative => Location { alt_m: 0.0, ..at },
        AltFrame::Amsl | AltFrame::Terrain => at,
    }
}

/// The landing sequence mxd adds to `m` on `variant`, if it adds one: a
/// plane's plan without its own landing. Its approach is `approach` (the
/// default leg when not sized), on the route's last leg or into `wind`
/// (`landing::place`); the BIT reports what this says.
pub fn added_landing(
    m: &Mission,
    variant: Variant,
    approach: Option<&Approach>,
    wind: Option<Wind>,
) -> Option<AddedLanding> {
    if variant != Variant::FixedWing {
        return None;
    }
    let (route, touchdown) = if m.is_planned() {
        let lands = m
            .items
            .iter()
            .any(|i| matches!(i.nav(), Some(Nav::Land | Nav::VtolLand)));
        if lands {
            return None;
        }
        (&m.waypoints[..], m.return_point)
    } else {
        match m.waypoints.split_last() {
            Some((last, route)) if last.action == WaypointAction::Land => (route, last.location),
            _ => (&m.waypoints[..], m.return_point),
        }
    };
    let touchdown = plane_touchdown(touchdown);
    let route = route.iter().map(|w| w.location.lat_lon());
    let height_m = approach.map_or(FIXED_WING_APPROACH_ALT_M, |a| a.height_m);
    Some(place_landing(
        approach,
        height_m,
        route,
        touchdown,
        wind,
        &FenceSet::new(&m.fences),
    ))
}

/// The landing at `touchdown`, its approach `height_m` up, for a route
/// whose positions are `route` (in order): placed by `landing::place` from
/// the route's last position away from the landing point, with
/// `approach`'s dimensions, else the defaults.
fn place_landing(
    approach: Option<&Approach>,
    height_m: f64,
    route: impl DoubleEndedIterator<Item = LatLon>,
    touchdown: Location,
    wind: Option<Wind>,
    fences: &FenceSet,
) -> AddedLanding {
    let (length_m, turn_radius_m, acceptance_m) = match approach {
        Some(a) => (a.length_m, a.turn_radius_m, a.acceptance_m),
        None => (
            FIXED_WING_APPROACH_DISTANCE_M,
            FIXED_WING_TURN_RADIUS_M,
            FIXED_WING_WP_RADIUS_M,
        ),
    };
    let from = route
        .rev()
        .find(|p| p.distance_m(&touchdown.lat_lon()) > 1.0);
    let placement = landing::place(
        length_m,
        turn_radius_m,
        acceptance_m,
        from,
        touchdown.lat_lon(),
        wind,
        fences,
    );
    AddedLanding {
        placement,
        height_m,
        touchdown,
    }
}

/// The approach leg of the landing sequence mxd added to `plan` (not the
/// plan's own): its length and the height lost along it. The sequence is
/// DO_LAND_START, a base waypoint when flown as a pattern, an entry
/// waypoint when turned into the wind, the approach waypoint and NAV_LAND:
/// the approach is the waypoint right before NAV_LAND.
pub fn added_approach_leg(plan: &MissionPlan) -> Option<ApproachLeg> {
    let start = plan
        .items
        .iter()
        .position(|i| matches!(i, PlanItem::LandStart))?;
    let waypoints = plan.items[start + 1..]
        .iter()
        .take_while(|i| matches!(i, PlanItem::Waypoint { .. }))
        .count();
    if !(1..=3).contains(&waypoints) {
        return None;
    }
    let approach_at = start + waypoints;
    match plan.items.get(approach_at..approach_at + 2)? {
        [
            PlanItem::Waypoint {
                location: approach, ..
            },
            PlanItem::Land {
                location: touchdown,
            },
        ] => Some(ApproachLeg {
            length_m: approach.lat_lon().distance_m(&touchdown.lat_lon()),
            height_m: approach.alt_m - touchdown.alt_m,
            heading_deg: approach.lat_lon().bearing_deg(&touchdown.lat_lon()),
        }),
        _ => None,
    }
}

/// The last leg of an added landing, as uploaded.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ApproachLeg {
    pub length_m: f64,
    /// Lost from the approach waypoint to the landing point.
    pub height_m: f64,
    /// From the approach waypoint to the landing point.
    pub heading_deg: f64,
}

/// `plan` with the landing mxd added to it placed again for `wind` (the
/// autopilot's own estimate, in flight): every item before DO_LAND_START
/// as it was, so the item being flown keeps its index, then the landing
/// sequence `landing::place` makes for that wind from the last position
/// before it. `None` when the plan has no landing mxd added.
pub fn replace_added_landing(
    plan: &MissionPlan,
    approach: Option<&Approach>,
    wind: Option<Wind>,
    fences: &FenceSet,
) -> Option<(MissionPlan, AddedLanding)> {
    let leg = added_approach_leg(plan)?;
    let start = plan.items.iter().position(PlanItem::is_land_start)?;
    let Some(PlanItem::Land {
        location: touchdown,
    }) = plan.items.last()
    else {
        return None;
    };
    let route = plan.items[..start]
        .iter()
        .filter(|i| i.flies_to_location())
        .filter_map(|i| match i {
            PlanItem::Waypoint { location, .. } | PlanItem::LoiterTime { location, .. } => {
                Some(location.lat_lon())
            }
            PlanItem::Planned { item, .. } => item.location().map(|l| l.lat_lon()),
            _ => None,
        });
    let added = place_landing(approach, leg.height_m, route, *touchdown, wind, fences);
    let mut items = plan.items[..start].to_vec();
    added.push(&mut items);
    Some((
        MissionPlan {
            items,
            fences: plan.fences.clone(),
            rally: plan.rally.clone(),
        },
        added,
    ))
}

/// The navigation item a MISSION_ITEM_REACHED for plan index `reported`
/// stands for, given the item that was current before it. ArduCopter and
/// PX4 report the navigation item itself. ArduPilot keeps one "reached"
/// slot that a DO item verified after a navigation item overwrites, so a
/// take-off followed by DO_CHANGE_SPEED comes back as the speed change's
/// index and a loiter followed by DO_LAND_START as the DO_LAND_START's: a
/// DO item's report stands for the navigation item before it, but only if
/// that item was the one being flown. A jump (to the landing sequence, a
/// set-current) reports its DO item too, and reaches nothing.
pub fn reached_navigation_index(
    plan: &MissionPlan,
    reported: u16,
    current: Option<u16>,
) -> Option<u16> {
    let item = plan.items.get(usize::from(reported))?;
    if item.is_navigation() {
        return Some(reported);
    }
    let before = plan.items[..usize::from(reported)]
        .iter()
        .rposition(PlanItem::is_navigation)
        .and_then(|i| u16::try_from(i).ok())?;
    (current == Some(before)).then_some(before)
}

/// The plan index of the item that flies to operator waypoint `waypoint_id`.
pub fn plan_index_of_waypoint(plan: &MissionPlan, waypoint_id: u32) -> Option<u16> {
    plan.items
        .iter()
        .position(|i| i.waypoint_id() == Some(waypoint_id))
        .and_then(|i| u16::try_from(i).ok())
}

/// The plan index of a planned mission's waypoint `k` (its `k`-th
/// waypoint item, a landing included, whatever mxd added around them).
pub fn planned_waypoint_index(plan: &MissionPlan, k: usize) -> Option<u16> {
    plan.items
        .iter()
        .enumerate()
        .filter(|(_, i)| matches!(i, PlanItem::Planned { item, .. } if item.is_waypoint()))
        .nth(k)
        .and_then(|(i, _)| u16::try_from(i).ok())
}

/// The plan index where landing begins: the first landing item on a
/// multirotor, or its NAV_RETURN_TO_LAUNCH (ArduCopter flies it home and
/// lands in AUTO); the DO_LAND_START marker on a plane (or, for a plan that
/// lands without one, its landing item).
pub fn landing_index(plan: &MissionPlan, variant: Variant) -> Option<u16> {
    let first_land = || plan.items.iter().position(PlanItem::is_land);
    let pos = match variant {
        Variant::Multirotor => plan.items.iter().position(PlanItem::ends_flight),
        // A plan's own landing without a DO_LAND_START begins at its NAV_LAND.
        Variant::FixedWing => plan
            .items
            .iter()
            .position(PlanItem::is_land_start)
            .or_else(first_land),
    };
    pos.and_then(|i| u16::try_from(i).ok())
}

/// The plan index of the first item at or after `from` that flies to a
/// location (a waypoint, loiter or land), skipping DO items such as speed
/// changes.
pub fn first_nav_index_from(plan: &MissionPlan, from: usize) -> Option<u16> {
    plan.items
        .iter()
        .enumerate()
        .skip(from)
        .find(|(_, i)| i.flies_to_location())
        .and_then(|(i, _)| u16::try_from(i).ok())
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::mission::model::{Fence, FenceKind, FenceShape, MissionId};

    fn loc(lat_deg: f64, lon_deg: f64) -> Location {
        Location::new(lat_deg, lon_deg, 40.0, AltFrame::Relative)
    }

    fn wp(id: u32, l: Location, action: WaypointAction, speed_m_s: Option<f64>) -> Waypoint {
        Waypoint {
            id,
            location: l,
            speed_m_s,
            hold: Duration::from_secs(2),
            action,
        }
    }

    fn mission(waypoints: Vec<Waypoint>) -> Mission {
        Mission {
            id: MissionId("m".into()),
            takeoff_alt_m: 25.0,
            waypoints,
            fences: vec![Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Circle {
                    center: LatLon::new(-35.0, 149.0),
                    radius_m: 5000.0,
                },
            }],
            return_point: Location::new(-35.0, 149.0, 0.0, AltFrame::Relative),
            items: Vec::new(),
            areas: Vec::new(),
            planned_home: None,
            plan_meta: None,
        }
    }

    #[test]
    fn multirotor_route_then_return_waypoint_and_land() {
        let m = mission(vec![
            wp(
                1,
                loc(-35.001, 149.0),
                WaypointAction::FlyThrough,
                Some(8.0),
            ),
            wp(2, loc(-35.002, 149.0), WaypointAction::Loiter, None),
        ]);
        let plan = build_plan(&m, Variant::Multirotor);
        assert_eq!(plan.items.len(), 5);
        assert_eq!(
            plan.items[0],
            PlanItem::ChangeSpeed {
                speed_m_s: 8.0,
                kind: SpeedKind::Groundspeed
            }
        );
        assert!(matches!(
            plan.items[1],
            PlanItem::Waypoint {
                waypoint_id: Some(1),
                ..
            }
        ));
        assert!(matches!(
            plan.items[2],
            PlanItem::LoiterTime {
                waypoint_id: Some(2),
                ..
            }
        ));
        match &plan.items[3] {
            PlanItem::Waypoint {
                waypoint_id: None,
                location,
                ..
            } => {
                assert_eq!(location.lat_lon(), m.return_point.lat_lon());
                assert_eq!(
                    location.alt_m, 40.0,
                    "flies home at the last waypoint's altitude"
                );
            }
            other => panic!("expected the return waypoint, got {other:?}"),
        }
        assert_eq!(
            plan.items[4],
            PlanItem::Land {
                location: m.return_point
            }
        );
        assert_eq!(plan.rally, vec![m.return_point]);
        assert_eq!(plan.fences, m.fences);
        assert_eq!(plan_index_of_waypoint(&plan, 2), Some(2));
        assert_eq!(landing_index(&plan, Variant::Multirotor), Some(4));
        assert!(
            !plan
                .items
                .iter()
                .any(|i| matches!(i, PlanItem::Takeoff { .. }))
        );
    }

    #[test]
    fn multirotor_landing_on_last_waypoint_needs_no_return_leg() {
        let last = loc(-35.003, 149.0);
        let m = mission(vec![
            wp(1, loc(-35.001, 149.0), WaypointAction::FlyThrough, None),
            wp(2, last, WaypointAction::Land, None),
        ]);
        let plan = build_plan(&m, Variant::Multirotor);
        assert_eq!(plan.items.len(), 2);
        assert_eq!(plan.items[1], PlanItem::Land { location: last });
    }

    #[test]
    fn fixed_wing_takes_off_and_ends_with_a_landing_sequence() {
        let m = mission(vec![
            wp(1, loc(-35.01, 149.0), WaypointAction::FlyThrough, None),
            wp(
                2,
                loc(-35.02, 149.0),
                WaypointAction::FlyThrough,
                Some(20.0),
            ),
        ]);
        let plan = build_plan(&m, Variant::FixedWing);
        assert_eq!(plan.items[0], PlanItem::Takeoff { alt_m: 25.0 });
        let n = plan.items.len();
        assert_eq!(plan.items[n - 3], PlanItem::LandStart);
        assert_eq!(
            plan.items[n - 1],
            PlanItem::Land {
                location: m.return_point
            }
        );
        let PlanItem::Waypoint {
            location: approach, ..
        } = plan.items[n - 2]
        else {
            panic!("expected an approach waypoint, got {:?}", plan.items[n - 2]);
        };
        let d = approach.lat_lon().distance_m(&m.return_point.lat_lon());
        assert!(
            (d - FIXED_WING_APPROACH_DISTANCE_M).abs() < 1.0,
            "approach {d} m from touchdown"
        );
        let bearing = m.return_point.lat_lon().bearing_deg(&approach.lat_lon());
        assert!(
            bearing > 179.0 && bearing < 181.0,
            "approach lies towards the last waypoint (south): {bearing}"
        );
        assert_eq!(
            landing_index(&plan, Variant::FixedWing),
            Some(u16::try_from(n - 3).unwrap())
        );
        assert!(
            plan.items.contains(&PlanItem::ChangeSpeed {
                speed_m_s: 20.0,
                kind: SpeedKind::Airspeed
            }),
            "ArduPlane's cruise is an airspeed"
        );
    }

    #[test]
    fn reached_reports_past_do_items_stand_for_the_navigation_item_before_them() {
        // The sequence real ArduPlane flew: take-off (1) reported as 2, the
        // loiter before DO_LAND_START reported as the DO_LAND_START.
        let m = mission(vec![
            wp(
                1,
                loc(-35.01, 149.0),
                WaypointAction::FlyThrough,
                Some(18.0),
            ),
            wp(2, loc(-35.02, 149.0), WaypointAction::Loiter, None),
        ]);
        let plan = build_plan(&m, Variant::FixedWing);
        let at = |i: usize| u16::try_from(i).unwrap();
        let speed = plan
            .items
            .iter()
            .position(|i| matches!(i, PlanItem::ChangeSpeed { .. }))
            .unwrap();
        assert_eq!(speed, 1);
        assert_eq!(
            reached_navigation_index(&plan, at(speed), Some(0)),
            Some(0),
            "take-off"
        );
        let land_start = usize::from(landing_index(&plan, Variant::FixedWing).unwrap());
        let loiter_index = at(land_start - 1);
        let loiter = reached_navigation_index(&plan, at(land_start), Some(loiter_index)).unwrap();
        assert_eq!(plan.items[usize::from(loiter)].waypoint_id(), Some(2));
        // A jump to the landing sequence from earlier in the route reports
        // DO_LAND_START too: the loiter was never flown.
        assert_eq!(
            reached_navigation_index(&plan, at(land_start), Some(at(2))),
            None
        );
        // A navigation item's own report is always itself; past the plan, nothing.
        assert_eq!(reached_navigation_index(&plan, at(2), None), Some(at(2)));
        assert_eq!(
            reached_navigation_index(&plan, at(plan.items.len() + 5), None),
            None
        );
    }

    #[test]
    fn fixed_wing_short_last_leg_puts_the_approach_at_its_midpoint() {
        let m = mission(vec![wp(
            1,
            loc(-35.001, 149.0),
            WaypointAction::FlyThrough,
            None,
        )]);
        let plan = build_plan(&m, Variant::FixedWing);
        let PlanItem::Waypoint {
            location: approach, ..
        } = plan.items[plan.items.len() - 2]
        else {
            panic!("expected an approach waypoint");
        };
        let leg = m.waypoints[0]
            .location
            .lat_lon()
            .distance_m(&m.return_point.lat_lon());
        let d = approach.lat_lon().distance_m(&m.return_point.lat_lon());
        assert!((d - leg / 2.0).abs() < 1.0);
    }

    #[test]
    fn a_planes_landing_aims_at_the_ground_not_the_return_altitude() {
        // The plane survey returns at 60 m: its landing still glides from
        // 30 m above the ground to the ground.
        let mut m = mission(vec![wp(
            1,
            loc(-35.01, 149.0),
            WaypointAction::FlyThrough,
            None,
        )]);
        m.return_point.alt_m = 60.0;
        let plan = build_plan(&m, Variant::FixedWing);
        let n = plan.items.len();
        let PlanItem::Land {
            location: touchdown,
        } = plan.items[n - 1]
        else {
            panic!("{:?}", plan.items[n - 1]);
        };
        assert_eq!(touchdown.alt_m, 0.0);
        assert_eq!(touchdown.lat_lon(), m.return_point.lat_lon());
        let PlanItem::Waypoint {
            location: approach, ..
        } = plan.items[n - 2]
        else {
            panic!("{:?}", plan.items[n - 2]);
        };
        assert_eq!(approach.alt_m, FIXED_WING_APPROACH_ALT_M);
        // An AMSL landing point is the operator's ground height.
        m.return_point = Location::new(-35.0, 149.0, 584.0, AltFrame::Amsl);
        let plan = build_plan(&m, Variant::FixedWing);
        let n = plan.items.len();
        assert_eq!(
            plan.items[n - 1],
            PlanItem::Land {
                location: m.return_point
            }
        );
        let PlanItem::Waypoint {
            location: approach, ..
        } = plan.items[n - 2]
        else {
            panic!("{:?}", plan.items[n - 2]);
        };
        assert_eq!((approach.alt_m, approach.frame), (614.0, AltFrame::Amsl));
    }

    #[test]
    fn first_nav_index_skips_speed_changes() {
        let m = mission(vec![wp(
            1,
            loc(-35.001, 149.0),
            WaypointAction::FlyThrough,
            Some(5.0),
        )]);
        let plan = build_plan(&m, Variant::Multirotor);
        assert_eq!(first_nav_index_from(&plan, 0), Some(1));
    }
}
