//! The mission to fly and the map objects pulled for its area.

use super::{BitItem, BitItemId, MapObjectsPull, human_duration};
use crate::mission::item::{MissionItem, cmd};
use crate::mission::{FenceKind, Mission, MissionLimits, validate};
use crate::vocab::AutopilotKind;

/// How many validation errors the one-line reason quotes before "and N more".
const QUOTED_ERRORS: usize = 2;

/// Valid (every waypoint and leg inside an inclusion fence and clear of
/// every exclusion fence, return point valid) → PASS. A valid mission with no
/// inclusion fence is DEGRADED: nothing bounds the flight, so an operator
/// must accept that explicitly. A planned item the autopilot does not store
/// is a FAIL: the upload would be refused whole after take-off.
pub(super) fn mission(
    mission: Option<&Mission>,
    limits: &MissionLimits,
    autopilot: Option<AutopilotKind>,
) -> BitItem {
    let id = BitItemId::Mission;
    let Some(mission) = mission else {
        return BitItem::fail(id, "no mission loaded");
    };
    if let Err(errors) = validate(mission, limits) {
        let quoted: Vec<String> = errors
            .iter()
            .take(QUOTED_ERRORS)
            .map(ToString::to_string)
            .collect();
        let mut reason = format!("mission {} is invalid: {}", mission.id.0, quoted.join("; "));
        if errors.len() > QUOTED_ERRORS {
            reason.push_str(&format!("; and {} more", errors.len() - QUOTED_ERRORS));
        }
        return BitItem::fail(id, reason);
    }
    if let Some((k, why)) = mission
        .items
        .iter()
        .enumerate()
        .find_map(|(k, it)| refused_by(autopilot, it).map(|why| (k, why)))
    {
        return BitItem::fail(
            id,
            format!(
                "mission {}: items[{k}] {} {why}",
                mission.id.0,
                mission.items[k].name()
            ),
        );
    }
    if !mission
        .fences
        .iter()
        .any(|f| f.kind == FenceKind::Inclusion)
    {
        return BitItem::degraded(id, "no inclusion fence: operator must acknowledge");
    }
    BitItem::pass(
        id,
        format!(
            "mission {}: {} waypoints, {} fences",
            mission.id.0,
            mission.waypoints.len(),
            mission.fences.len()
        ),
    )
}

/// Why `autopilot` will not store a planned item, for the items known to
/// be refused (`every_pass_through_kind_is_stored_as_the_storage_model_says`
/// shows real ArduCopter and ArduPlane answering MAV_MISSION_UNSUPPORTED).
fn refused_by(autopilot: Option<AutopilotKind>, it: &MissionItem) -> Option<&'static str> {
    match (autopilot?, it.command) {
        (AutopilotKind::ArduPilot, cmd::DO_SET_ROI_WPNEXT_OFFSET) => Some(
            "is not stored by ArduPilot (the upload would be refused MAV_MISSION_UNSUPPORTED); \
             QGC's structure scan points the camera so in a plan made for PX4: plan it for ArduPilot",
        ),
        _ => None,
    }
}

/// F8: a failed pull with a cache to fall back on is DEGRADED, with no
/// cache it is a FAIL.
pub(super) fn map_objects(pull: &MapObjectsPull) -> BitItem {
    let id = BitItemId::MapObjects;
    match pull {
        MapObjectsPull::Fresh => BitItem::pass(id, "pulled for this mission"),
        MapObjectsPull::Cached { age } => BitItem::degraded(
            id,
            format!(
                "pull failed; using the cached copy from {} ago: operator must acknowledge",
                human_duration(*age)
            ),
        ),
        MapObjectsPull::Unavailable { reason } => {
            BitItem::fail(id, format!("pull failed and no cache: {reason}"))
        }
    }
}
