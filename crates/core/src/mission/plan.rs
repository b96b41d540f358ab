//! The autopilot-agnostic mission plan: the item list the link layer puts on
//! the wire.
//!
//! A plan never contains a home item. The MAVLink layer adds ArduPilot's
//! seq-0 home on upload and strips it on download, and translates plan
//! indices to wire sequence numbers both ways, so every index the executor
//! sees is a plan index whichever autopilot flies it.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::mission::item::{ItemKind, MissionItem, Nav};
use crate::mission::model::Fence;
use crate::position::Location;

/// The full set of things uploaded to the autopilot for one flight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionPlan {
    pub items: Vec<PlanItem>,
    /// Uploaded as the autopilot's own fence (mission_type FENCE): a second
    /// layer under the executor's enforcement.
    pub fences: Vec<Fence>,
    /// Uploaded as rally points (mission_type RALLY): where RTL goes.
    pub rally: Vec<Location>,
}

/// One mission item.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PlanItem {
    /// NAV_TAKEOFF to `alt_m` above home.
    Takeoff { alt_m: f64 },
    /// NAV_WAYPOINT. `waypoint_id` ties it back to the operator's waypoint;
    /// it is not sent on the wire and is `None` on downloaded plans.
    Waypoint {
        waypoint_id: Option<u32>,
        location: Location,
        hold: Duration,
        acceptance_radius_m: f64,
    },
    /// NAV_LOITER_TIME.
    LoiterTime {
        waypoint_id: Option<u32>,
        location: Location,
        hold: Duration,
    },
    /// DO_CHANGE_SPEED, in the speed a vehicle flies by.
    ChangeSpeed { speed_m_s: f64, kind: SpeedKind },
    /// DO_LAND_START: marks where a fixed-wing landing sequence begins.
    LandStart,
    /// NAV_LAND at a location.
    Land { location: Location },
    /// NAV_RETURN_TO_LAUNCH.
    ReturnToLaunch,
    /// An item as the operator planned it, uploaded unchanged.
    /// `waypoint_id` is the operator waypoint it flies to, as above.
    Planned {
        waypoint_id: Option<u32>,
        item: MissionItem,
    },
}

/// Which speed a DO_CHANGE_SPEED sets (its param1). A multirotor flies
/// waypoints at a ground speed; ArduPlane's cruise is an airspeed, and a
/// ground-speed change only sets its minimum ground speed.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SpeedKind {
    Airspeed,
    Groundspeed,
}

impl PlanItem {
    /// The operator waypoint this item flies to, if any.
    pub fn waypoint_id(&self) -> Option<u32> {
        match self {
            PlanItem::Waypoint { waypoint_id, .. }
            | PlanItem::LoiterTime { waypoint_id, .. }
            | PlanItem::Planned { waypoint_id, .. } => *waypoint_id,
            _ => None,
        }
    }

    /// Whether the vehicle flies to this item (as opposed to a DO item it
    /// runs on the way).
    pub fn is_navigation(&self) -> bool {
        match self {
            PlanItem::Planned { item, .. } => item.is_navigation(),
            other => matches!(
                other,
                PlanItem::Takeoff { .. }
                    | PlanItem::Waypoint { .. }
                    | PlanItem::LoiterTime { .. }
                    | PlanItem::Land { .. }
                    | PlanItem::ReturnToLaunch
            ),
        }
    }

    /// Whether the vehicle lands at this item (NAV_LAND, NAV_VTOL_LAND).
    pub fn is_land(&self) -> bool {
        match self {
            PlanItem::Land { .. } => true,
            PlanItem::Planned { item, .. } => {
                matches!(item.nav(), Some(Nav::Land | Nav::VtolLand))
            }
            _ => false,
        }
    }

    /// Whether this item ends the flight on its own: a landing or an RTL.
    pub fn ends_flight(&self) -> bool {
        self.is_land()
            || matches!(self, PlanItem::ReturnToLaunch)
            || matches!(self, PlanItem::Planned { item, .. } if item.nav() == Some(Nav::ReturnToLaunch))
    }

    /// Whether this is a DO_LAND_START.
    pub fn is_land_start(&self) -> bool {
        match self {
            PlanItem::LandStart => true,
            PlanItem::Planned { item, .. } => item.kind() == ItemKind::LandStart,
            _ => false,
        }
    }

    /// Whether the vehicle flies to a location at this item (a waypoint,
    /// loiter or landing; not a take-off, RTL or DO item).
    pub fn flies_to_location(&self) -> bool {
        match self {
            PlanItem::Waypoint { .. } | PlanItem::LoiterTime { .. } | PlanItem::Land { .. } => true,
            PlanItem::Planned { item, .. } => item.is_waypoint(),
            _ => false,
        }
    }

    /// A DO_JUMP's target as a plan index, if this is one.
    pub fn jump_target(&self) -> Option<usize> {
        match self {
            PlanItem::Planned { item, .. } => item.jump_target(),
            _ => None,
        }
    }

    /// The item with its non-wire labels removed, for comparing an uploaded
    /// plan with what the autopilot hands back.
    pub fn without_labels(&self) -> PlanItem {
        match self.clone() {
            PlanItem::Waypoint {
                location,
                hold,
                acceptance_radius_m,
                ..
            } => PlanItem::Waypoint {
                waypoint_id: None,
                location,
                hold,
                acceptance_radius_m,
            },
            PlanItem::LoiterTime { location, hold, .. } => PlanItem::LoiterTime {
                waypoint_id: None,
                location,
                hold,
            },
            PlanItem::Planned { item, .. } => PlanItem::Planned {
                waypoint_id: None,
                item,
            },
            other => other,
        }
    }
}
