//! What can be wrong with a mission, said precisely enough to fix it.
//!
//! Parsing and validation never stop at the first problem: an operator who
//! fixes one line should not find the next one only on the next upload. Every
//! problem carries the JSON path of the value at fault (`waypoints[3].lat`)
//! and a typed reason whose text names the value and the rule it broke.

use std::fmt;

/// One problem with a mission, at one place in it.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}", DisplayError(self))]
pub struct MissionError {
    /// Where the problem is, as a JSON path such as `waypoints[3].lat`;
    /// empty for the document as a whole.
    pub path: String,
    pub reason: MissionErrorKind,
}

struct DisplayError<'a>(&'a MissionError);

impl fmt::Display for DisplayError<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.path.is_empty() {
            write!(f, "{}", self.0.reason)
        } else {
            write!(f, "{}: {}", self.0.path, self.0.reason)
        }
    }
}

impl MissionError {
    pub fn new(path: impl Into<String>, reason: MissionErrorKind) -> MissionError {
        MissionError {
            path: path.into(),
            reason,
        }
    }
}

/// An inclusive range of allowed values, shown as `-90..=90`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Bounds {
    pub min: f64,
    pub max: f64,
}

impl Bounds {
    pub const fn new(min: f64, max: f64) -> Bounds {
        Bounds { min, max }
    }

    pub fn contains(&self, value: f64) -> bool {
        self.min <= value && value <= self.max
    }
}

impl fmt::Display for Bounds {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}..={}", self.min, self.max)
    }
}

/// Why a value was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MissionErrorKind {
    #[error("not valid JSON: {0}")]
    Syntax(String),
    #[error(
        "not a mission file: it starts {0:?}; mxd reads its own JSON, a QGroundControl plan (JSON with \"fileType\": \"Plan\") or a \"QGC WPL 110\" waypoints file, whatever the file is called"
    )]
    NotAMissionFile(String),
    #[error("unknown field `{field}`; expected one of: {expected}")]
    UnknownField { field: String, expected: String },
    #[error("missing field `{0}`")]
    MissingField(&'static str),
    #[error("expected {expected}, found {found}")]
    WrongType {
        expected: &'static str,
        found: String,
    },
    #[error("expected exactly one of {0}")]
    ExactlyOneOf(&'static str),
    #[error("format is {found:?}, expected \"mxd-mission\"")]
    WrongFormat { found: String },
    #[error("version {found} is not supported; this build reads version {supported}")]
    UnsupportedVersion { found: String, supported: u32 },
    #[error("{0} is not a finite number")]
    NotFinite(f64),
    #[error("{value} is outside {bounds}")]
    OutOfRange { value: f64, bounds: Bounds },
    #[error("{0} must be greater than 0")]
    NotPositive(f64),
    #[error("{0} is negative")]
    Negative(f64),
    #[error("{0} s is too long a hold")]
    HoldTooLong(f64),
    #[error("{0:?} must be 1 to 64 letters, digits, '.', '_' or '-'")]
    BadId(String),
    #[error("the mission has no waypoints")]
    NoWaypoints,
    #[error("{count} waypoints exceed the limit of {max}")]
    TooManyWaypoints { count: usize, max: usize },
    #[error("waypoint id {id} is already used by waypoints[{first}]")]
    DuplicateWaypointId { id: u32, first: usize },
    #[error("`land` is only allowed on the last waypoint")]
    LandNotLast,
    #[error("a polygon needs at least 3 vertices, found {0}")]
    TooFewVertices(usize),
    #[error("{count} vertices exceed the limit of {max}")]
    TooManyVertices { count: usize, max: usize },
    #[error("vertex {0} repeats the one before it")]
    RepeatedVertex(usize),
    #[error("the last vertex repeats the first; leave it out, the ring closes itself")]
    ClosingVertexRepeated,
    #[error(
        "the polygon crosses itself: the edge from vertex {first} meets the edge from vertex {second}"
    )]
    SelfIntersecting { first: usize, second: usize },
    #[error(
        "the fence spans {span_deg}° of longitude; fences wider than 180° or across the antimeridian are not supported"
    )]
    SpansAntimeridian { span_deg: f64 },
    #[error("outside {}", inclusion_name(*.fence))]
    OutsideInclusion { fence: Option<usize> },
    #[error("inside the exclusion fence geofences[{fence}]")]
    InsideExclusion { fence: usize },
    #[error("the leg from {from} leaves {}", inclusion_name(*.fence))]
    LegLeavesInclusion { from: String, fence: Option<usize> },
    #[error("the leg from {from} crosses the exclusion fence geofences[{fence}]")]
    LegCrossesExclusion { from: String, fence: usize },
    #[error("{0}")]
    Plan(#[from] PlanImportError),
    #[error(
        "{command} is not known to mxd; set mission.pass_through_unknown = true to upload it unchanged"
    )]
    UnknownCommand { command: String },
    #[error("param {number} of {command} is null (NaN), which the autopilot cannot store")]
    NullParam { number: u8, command: String },
    #[error(
        "frame {frame} is not a global frame; a positioned item needs 0 (AMSL), 3 (relative) or 10 (terrain)"
    )]
    NotGlobalFrame { frame: u8 },
    #[error(
        "a terrain-relative altitude (frame 10) needs terrain data, and mxd has none here: the height above ground of this item cannot be checked; plan it relative to home or AMSL, or, where the ground really is flat at home's height (a flat field, a simulator), declare it with `[mission] terrain = \"flat\"` in the daemon's configuration"
    )]
    TerrainWithoutData,
    #[error(
        "{command} has no position (lat/lon 0 or null): ArduPilot would fly it wherever the vehicle is when the item starts and PX4 does not read it so, so mxd refuses it for every item the vehicle flies to (waypoints, spline waypoints, loiters); give it its position (only a take-off or a landing may be \"here\")"
    )]
    NoPosition { command: String },
    #[error("DO_JUMP to item {target}, but the mission has items 1..={count}")]
    JumpTargetOutOfRange { target: f64, count: usize },
    #[error("DO_JUMP repeat count {0} must be a whole number, -1 (for ever) or more")]
    BadRepeatCount(f64),
    #[error("{alt_m} m AMSL is {above_home_m} m above the planned home; allowed 0..={max_m}")]
    AmslOutsideLimits {
        alt_m: f64,
        above_home_m: f64,
        max_m: f64,
    },
    #[error("{0}")]
    Route(#[from] crate::mission::route::RouteError),
}

fn inclusion_name(fence: Option<usize>) -> String {
    match fence {
        Some(i) => format!("the inclusion fence geofences[{i}]"),
        None => "every inclusion fence".to_string(),
    }
}

/// Problems particular to QGroundControl `.plan` files.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanImportError {
    #[error("command {command} is not a MAVLink command number (0..=65535)")]
    UnsupportedCommand { command: u64 },
    #[error(
        "AltitudeMode 3 (calculated above terrain) with a null altitude: QGC had no terrain data to compute the AMSL altitude, and mxd has none either; where the ground is flat at home's height, declare it with `[mission] terrain = \"flat\"` in the daemon's configuration, else plan the item relative to home or AMSL"
    )]
    TerrainAltitudeNotComputed,
    #[error("expected the header \"QGC WPL 110\", found {0:?}")]
    NotWaypointsFile(String),
    #[error("complex item {0:?} has no generated items (TransectStyleComplexItem.Items)")]
    ComplexWithoutItems(String),
    #[error("StructureScan: {0}")]
    StructureScan(#[from] crate::mission::structure::StructureScanError),
    #[error(
        "item type {0:?} is not supported (\"SimpleItem\", or a \"ComplexItem\" survey, CorridorScan or StructureScan)"
    )]
    UnsupportedItemType(String),
    #[error(
        "frame {frame} is not supported (supported: 0 global, 2 mission, 3 relative, 10 terrain)"
    )]
    UnsupportedFrame { frame: u64 },
    #[error("item after NAV_RETURN_TO_LAUNCH or NAV_LAND: the route has ended")]
    ItemAfterEnd,
    #[error("no return point: the file has neither a rally point nor a planned home position")]
    NoReturnPoint,
    #[error("fileType is {0}, expected \"Plan\"")]
    WrongFileType(String),
    #[error("the mission has no NAV_TAKEOFF (22) item, so its take-off altitude is unknown")]
    NoTakeoff,
    #[error("NAV_LAND without a position and no waypoint before it to land at")]
    LandWithoutPosition,
    #[error("expected 7 params (numbers or null), found {0}")]
    BadParams(String),
    #[error("a speed change type {0} is not supported (0 airspeed or 1 ground speed)")]
    UnsupportedSpeedType(f64),
}

/// Every problem found in one mission.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub struct MissionErrors(pub Vec<MissionError>);

impl MissionErrors {
    pub fn iter(&self) -> std::slice::Iter<'_, MissionError> {
        self.0.iter()
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The problems reported at exactly `path`.
    pub fn at<'a>(&'a self, path: &'a str) -> impl Iterator<Item = &'a MissionError> + 'a {
        self.0.iter().filter(move |e| e.path == path)
    }

    pub(crate) fn result(errors: Vec<MissionError>) -> Result<(), MissionErrors> {
        if errors.is_empty() {
            Ok(())
        } else {
            Err(MissionErrors(errors))
        }
    }
}

impl fmt::Display for MissionErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl<'a> IntoIterator for &'a MissionErrors {
    type Item = &'a MissionError;
    type IntoIter = std::slice::Iter<'a, MissionError>;

    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}
