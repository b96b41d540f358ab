//! The validated mission: what the executor flies once parsing and
//! validation have accepted the input.
//!
//! Values of these types only come out of `mission::parse_json`,
//! `mission::qgc::import_plan` or code that built them on purpose (tests,
//! mission patching); the parsers never hand back a half-valid mission.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::position::{LatLon, Location};

/// The operator-facing identifier of a mission.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct MissionId(pub String);

/// A mission as the executor flies it.
#[derive(Clone, Debug, PartialEq)]
pub struct Mission {
    pub id: MissionId,
    /// Take-off altitude above home, in metres.
    pub takeoff_alt_m: f64,
    pub waypoints: Vec<Waypoint>,
    /// INCLUSION and EXCLUSION fences; both kinds are enforced.
    pub fences: Vec<Fence>,
    /// Where the vehicle returns and lands at the end of the mission.
    pub return_point: Location,
}

/// One waypoint of the operator's route.
#[derive(Clone, Debug, PartialEq)]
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
#[derive(Clone, Debug, PartialEq)]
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
#[derive(Clone, Debug, PartialEq)]
pub struct Fence {
    pub kind: FenceKind,
    pub shape: FenceShape,
}
