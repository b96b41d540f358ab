//! The mission to fly and the map objects pulled for its area.

use super::{BitItem, BitItemId, MapObjectsPull, human_duration};
use crate::mission::{FenceKind, Mission, MissionLimits, validate};

/// How many validation errors the one-line reason quotes before "and N more".
const QUOTED_ERRORS: usize = 2;

/// Valid (every waypoint and leg inside an inclusion fence and clear of
/// every exclusion fence, return point valid) → PASS. A valid mission with no
/// inclusion fence is DEGRADED: nothing bounds the flight, so an operator
/// must accept that explicitly.
pub(super) fn mission(mission: Option<&Mission>, limits: &MissionLimits) -> BitItem {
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
