//! A mission file read by what it holds, not what it is called.
//!
//! ArduPilot's own missions are `QGC WPL 110` text saved as `*.txt`, QGC
//! plans get renamed, and an operator should not have to know which
//! extension picks which reader. The first non-blank text decides: the
//! `QGC WPL` header is a Mission Planner file, a JSON object with
//! `"fileType": "Plan"` a QGroundControl plan, any other JSON object the
//! project's own format.

use serde_json::Value;

use super::error::{MissionError, MissionErrorKind as K, MissionErrors};
use super::model::Mission;
use super::validate::MissionLimits;

/// The mission file formats mxd reads.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum MissionFormat {
    /// The project's versioned JSON (`docs/mission.schema.json`).
    Json,
    /// A QGroundControl `.plan`.
    QgcPlan,
    /// A Mission Planner / ArduPilot `QGC WPL 110` file.
    Waypoints,
}

impl MissionFormat {
    pub fn name(self) -> &'static str {
        match self {
            MissionFormat::Json => "mxd mission JSON",
            MissionFormat::QgcPlan => "QGroundControl plan",
            MissionFormat::Waypoints => "QGC WPL 110 waypoints file",
        }
    }
}

/// Which format `text` is in; `None` when it is none of them (the reader
/// for JSON then reports why it is not JSON).
pub fn detect_format(text: &str) -> Option<MissionFormat> {
    let start = text.trim_start_matches('\u{feff}').trim_start();
    if start.starts_with("QGC WPL") {
        return Some(MissionFormat::Waypoints);
    }
    if !start.starts_with('{') {
        return None;
    }
    match serde_json::from_str::<Value>(start) {
        Ok(Value::Object(o)) if o.get("fileType").and_then(Value::as_str) == Some("Plan") => {
            Some(MissionFormat::QgcPlan)
        }
        _ => Some(MissionFormat::Json),
    }
}

/// Reads a mission file in whichever format it is; `id` names a plan or
/// waypoints file's mission (the project's JSON carries its own).
pub fn import_mission(
    text: &str,
    id: &str,
    limits: &MissionLimits,
) -> Result<(MissionFormat, Mission), MissionErrors> {
    let text = text.trim_start_matches('\u{feff}');
    let Some(format) = detect_format(text) else {
        return Err(MissionErrors(vec![MissionError::new(
            "",
            K::NotAMissionFile(text.trim_start().chars().take(40).collect()),
        )]));
    };
    let mission = match format {
        MissionFormat::Waypoints => super::wpl::import_waypoints(text, id, limits),
        MissionFormat::QgcPlan => super::qgc::import_plan(text, id, limits),
        MissionFormat::Json => super::json::parse_json(text, limits),
    }?;
    Ok((format, mission))
}
