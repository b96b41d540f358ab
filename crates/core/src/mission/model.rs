//! The validated mission: what the executor flies once parsing and
//! validation have accepted the input.
//!
//! Values of these types only come out of `mission::parse_json`,
//! `mission::qgc::import_plan` or code that built them on purpose (tests,
//! mission patching); the parsers never hand back a half-valid mission.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::mission::item::{MissionItem, Nav};
use crate::position::{LatLon, Location};

/// The operator-facing identifier of a mission.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct MissionId(pub String);

/// A mission as the executor flies it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    pub id: MissionId,
    /// Take-off altitude above home, in metres.
    pub takeoff_alt_m: f64,
    pub waypoints: Vec<Waypoint>,
    /// INCLUSION and EXCLUSION fences; both kinds are enforced.
    pub fences: Vec<Fence>,
    /// Where the vehicle returns and lands at the end of the mission.
    pub return_point: Location,
    /// The mission items exactly as planned (QGC, Mission Planner), uploaded
    /// as they are. Empty for a mission that is only a route (the project's
    /// JSON), whose items `build_plan` makes. When not empty, `waypoints`
    /// are the positioned navigation items among them (ids: the item's
    /// 1-based number), kept for the fence checks, progress and the report.
    pub items: Vec<MissionItem>,
    /// The areas of QGC complex items (survey polygons, corridor lines,
    /// structure outlines) whose generated items are among `items`.
    pub areas: Vec<PlannedArea>,
    /// The planned home (AMSL) the plan was made for, when it names one.
    pub planned_home: Option<Location>,
    /// The QGC plan's own settings, when the mission came from a `.plan`:
    /// an export writes them back, so QGC reopens it for the same vehicle.
    pub plan_meta: Option<PlanMeta>,
}

/// The plan-level fields of a QGC `.plan` (`mission.firmwareType`, ...),
/// each as the plan gave it; a field it lacked (or gave as anything but a
/// number) is `None`.
#[derive(Copy, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanMeta {
    /// MAV_AUTOPILOT: 3 ArduPilot, 12 PX4.
    pub firmware_type: Option<u64>,
    /// MAV_TYPE: 1 fixed wing, 2 quadrotor, ...
    pub vehicle_type: Option<u64>,
    pub cruise_speed_m_s: Option<f64>,
    pub hover_speed_m_s: Option<f64>,
    /// QGC's altitude mode for new items (`globalPlanAltitudeMode`).
    pub altitude_mode: Option<u64>,
}

/// Where a QGC complex item came from, for the report and the export.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedArea {
    /// `survey`, `CorridorScan` or `StructureScan`.
    pub kind: String,
    /// The polygon (or, for a corridor, the centre line) as planned.
    pub outline: Vec<LatLon>,
    /// The first generated item's index in `items`, and how many there are.
    pub first_item: usize,
    pub item_count: usize,
    /// The `ComplexItem` object as the plan wrote it. The export writes it
    /// back while the items it generated are still the mission's, so QGC
    /// edits the survey as a survey again.
    pub plan_item: serde_json::Value,
}

impl Mission {
    /// Whether the mission flies planned items rather than a built route.
    pub fn is_planned(&self) -> bool {
        !self.items.is_empty()
    }
}

/// One waypoint of the operator's route.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Waypoint {
    /// Unique within the mission.
    pub id: u32,
    pub location: Location,
    /// Ground speed to fly towards this waypoint; `None` keeps the current one.
    pub speed_m_s: Option<f64>,
    /// How long to stay at the waypoint before going on.
    pub hold: Duration,
    pub action: WaypointAction,
}

/// What the vehicle does at a waypoint.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaypointAction {
    /// Pass through (NAV_WAYPOINT), holding for `hold` when it is non-zero.
    FlyThrough,
    /// Loiter for `hold` (NAV_LOITER_TIME): a multirotor hovers, a plane circles.
    Loiter,
    /// Land here (NAV_LAND). Only valid on the last waypoint.
    Land,
}

/// Whether a fence keeps the vehicle in or out.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FenceKind {
    /// The vehicle must stay inside.
    Inclusion,
    /// The vehicle must stay outside.
    Exclusion,
}

/// The area a fence covers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FenceShape {
    /// A simple polygon; the closing edge from the last vertex back to the
    /// first is implied, so the first vertex is not repeated.
    Polygon {
        vertices: Vec<LatLon>,
    },
    Circle {
        center: LatLon,
        radius_m: f64,
    },
}

/// One geofence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fence {
    pub kind: FenceKind,
    pub shape: FenceShape,
}

/// The operator waypoints of a planned mission: its positioned navigation
/// items other than take-offs, each with the item's 1-based number as its
/// id, so progress and reports name the planned item.
pub fn waypoints_of(items: &[MissionItem]) -> Vec<Waypoint> {
    items
        .iter()
        .enumerate()
        .filter_map(|(k, it)| {
            let nav = it.nav().filter(|_| it.is_waypoint())?;
            let location = it.location()?;
            let action = match nav {
                Nav::Land | Nav::VtolLand => WaypointAction::Land,
                Nav::LoiterUnlimited | Nav::LoiterTurns | Nav::LoiterTime | Nav::LoiterToAlt => {
                    WaypointAction::Loiter
                }
                _ => WaypointAction::FlyThrough,
            };
            let hold_s = match nav {
                Nav::Waypoint | Nav::LoiterTime if it.params[0].is_finite() => {
                    it.params[0].max(0.0)
                }
                _ => 0.0,
            };
            Some(Waypoint {
                id: u32::try_from(k + 1).ok()?,
                location,
                speed_m_s: None,
                hold: Duration::try_from_secs_f64(hold_s).unwrap_or(Duration::ZERO),
                action,
            })
        })
        .collect()
}
