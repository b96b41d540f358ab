//! The project's own mission file: `"format": "mxd-mission", "version": 1`.
//!
//! The document is read as a JSON tree and walked by hand rather than
//! deserialised with serde, so that every unknown field, missing field and
//! wrong type is reported with its path in one go instead of the first one
//! only. What could be read then goes through [`super::validate`]'s checks.
//! `docs/mission.schema.json` describes the same shape for editors and other
//! tools; a test keeps the two in step.
//!
//! A polygon whose last vertex repeats the first (as GeoJSON rings do) is
//! accepted and the repeat dropped. A wrong `format` or `version` stops the
//! reading there: the rest of the document may mean something else.

use std::time::Duration;

use serde::Serialize;
use serde_json::{Map, Value};

use super::error::{MissionError, MissionErrorKind as K, MissionErrors};
use super::model::{Fence, FenceKind, FenceShape, Mission, Waypoint, WaypointAction};
use super::validate::{Draft, MAX_HOLD_S, MissionLimits};
use crate::position::{AltFrame, LatLon, Location};

pub const FORMAT: &str = "mxd-mission";
pub const VERSION: u32 = 1;

/// Parses and validates a mission document; all problems come back at once.
pub fn parse_json(text: &str, limits: &MissionLimits) -> Result<Mission, MissionErrors> {
    let root: Value = serde_json::from_str(text)
        .map_err(|e| MissionErrors(vec![MissionError::new("", K::Syntax(e.to_string()))]))?;
    let mut errors = Vec::new();
    let draft = read_mission(&root, &mut errors);
    if let Some(draft) = draft {
        draft.check(limits, &mut errors);
        if errors.is_empty()
            && let Some(mission) = draft.into_mission()
        {
            return Ok(mission);
        }
    }
    Err(MissionErrors(errors))
}

/// The mission as a pretty-printed document that [`parse_json`] reads back
/// into the same mission.
pub fn to_json(m: &Mission) -> String {
    let doc = DocOut {
        format: FORMAT,
        version: VERSION,
        id: &m.id.0,
        takeoff_alt_m: m.takeoff_alt_m,
        return_point: LocationOut::from(&m.return_point),
        waypoints: m
            .waypoints
            .iter()
            .map(|wp| WaypointOut {
                id: wp.id,
                location: LocationOut::from(&wp.location),
                speed_m_s: wp.speed_m_s,
                hold_s: wp.hold.as_secs_f64(),
                action: wp.action,
            })
            .collect(),
        geofences: m
            .fences
            .iter()
            .map(|f| match &f.shape {
                FenceShape::Polygon { vertices } => FenceOut {
                    kind: f.kind,
                    polygon: Some(vertices.iter().map(|v| [v.lat_deg, v.lon_deg]).collect()),
                    circle: None,
                },
                FenceShape::Circle { center, radius_m } => FenceOut {
                    kind: f.kind,
                    polygon: None,
                    circle: Some(CircleOut {
                        lat: center.lat_deg,
                        lon: center.lon_deg,
                        radius_m: *radius_m,
                    }),
                },
            })
            .collect(),
    };
    let mut text = serde_json::to_string_pretty(&doc).unwrap_or_default();
    text.push('\n');
    text
}

#[derive(Serialize)]
struct DocOut<'a> {
    format: &'static str,
    version: u32,
    id: &'a str,
    takeoff_alt_m: f64,
    return_point: LocationOut,
    waypoints: Vec<WaypointOut>,
    geofences: Vec<FenceOut>,
}

#[derive(Serialize)]
struct LocationOut {
    lat: f64,
    lon: f64,
    alt_m: f64,
    frame: AltFrame,
}

impl From<&Location> for LocationOut {
    fn from(l: &Location) -> LocationOut {
        LocationOut {
            lat: l.lat_deg,
            lon: l.lon_deg,
            alt_m: l.alt_m,
            frame: l.frame,
        }
    }
}

#[derive(Serialize)]
struct WaypointOut {
    id: u32,
    #[serde(flatten)]
    location: LocationOut,
    #[serde(skip_serializing_if = "Option::is_none")]
    speed_m_s: Option<f64>,
    hold_s: f64,
    action: WaypointAction,
}

#[derive(Serialize)]
struct FenceOut {
    kind: FenceKind,
    #[serde(skip_serializing_if = "Option::is_none")]
    polygon: Option<Vec<[f64; 2]>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    circle: Option<CircleOut>,
}

#[derive(Serialize)]
struct CircleOut {
    lat: f64,
    lon: f64,
    radius_m: f64,
}

/// An object being read: hands out its fields by name, remembers which
/// names were asked for, and reports the rest as unknown.
struct Obj<'a, 'e> {
    map: &'a Map<String, Value>,
    path: String,
    known: &'static [&'static str],
    errors: &'e mut Vec<MissionError>,
}

pub(crate) fn type_name(v: &Value) -> String {
    match v {
        Value::Null => "null".to_string(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => n.to_string(),
        Value::String(s) => format!("{s:?}"),
        Value::Array(_) => "an array".to_string(),
        Value::Object(_) => "an object".to_string(),
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

pub(crate) fn as_object<'a>(
    v: &'a Value,
    path: &str,
    errors: &mut Vec<MissionError>,
) -> Option<&'a Map<String, Value>> {
    match v {
        Value::Object(map) => Some(map),
        other => {
            errors.push(MissionError::new(
                path,
                K::WrongType {
                    expected: "an object",
                    found: type_name(other),
                },
            ));
            None
        }
    }
}

pub(crate) fn as_number(v: &Value, path: &str, errors: &mut Vec<MissionError>) -> Option<f64> {
    match v.as_f64() {
        Some(x) if v.is_number() => Some(x),
        _ => {
            errors.push(MissionError::new(
                path,
                K::WrongType {
                    expected: "a number",
                    found: type_name(v),
                },
            ));
            None
        }
    }
}

pub(crate) fn as_array<'a>(
    v: &'a Value,
    path: &str,
    errors: &mut Vec<MissionError>,
) -> Option<&'a Vec<Value>> {
    match v {
        Value::Array(items) => Some(items),
        other => {
            errors.push(MissionError::new(
                path,
                K::WrongType {
                    expected: "an array",
                    found: type_name(other),
                },
            ));
            None
        }
    }
}

impl<'a, 'e> Obj<'a, 'e> {
    fn new(
        v: &'a Value,
        path: String,
        known: &'static [&'static str],
        errors: &'e mut Vec<MissionError>,
    ) -> Option<Obj<'a, 'e>> {
        let map = as_object(v, &path, errors)?;
        let mut obj = Obj {
            map,
            path,
            known,
            errors,
        };
        obj.report_unknown();
        Some(obj)
    }

    fn report_unknown(&mut self) {
        for key in self.map.keys() {
            if !self.known.contains(&key.as_str()) {
                let expected = self.known.join(", ");
                self.errors.push(MissionError::new(
                    join(&self.path, key),
                    K::UnknownField {
                        field: key.clone(),
                        expected,
                    },
                ));
            }
        }
    }

    fn path(&self, key: &str) -> String {
        join(&self.path, key)
    }

    fn required(&mut self, key: &'static str) -> Option<&'a Value> {
        let v = self.map.get(key);
        if v.is_none() {
            self.errors
                .push(MissionError::new(self.path.clone(), K::MissingField(key)));
        }
        v
    }

    fn number(&mut self, key: &'static str) -> Option<f64> {
        let v = self.required(key)?;
        as_number(v, &self.path(key), self.errors)
    }

    fn optional_number(&mut self, key: &'static str) -> Result<Option<f64>, ()> {
        match self.map.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => as_number(v, &self.path(key), self.errors)
                .map(Some)
                .ok_or(()),
        }
    }

    fn string(&mut self, key: &'static str) -> Option<&'a str> {
        let v = self.required(key)?;
        match v {
            Value::String(s) => Some(s),
            other => {
                self.errors.push(MissionError::new(
                    self.path(key),
                    K::WrongType {
                        expected: "a string",
                        found: type_name(other),
                    },
                ));
                None
            }
        }
    }

    /// A string field that must be one of `choices`.
    fn choice<T: Copy>(
        &mut self,
        key: &'static str,
        choices: &[(&str, T)],
        expected: &'static str,
    ) -> Option<T> {
        let s = self.string(key)?;
        let found = choices
            .iter()
            .find(|(name, _)| *name == s)
            .map(|&(_, value)| value);
        if found.is_none() {
            self.errors.push(MissionError::new(
                self.path(key),
                K::WrongType {
                    expected,
                    found: format!("{s:?}"),
                },
            ));
        }
        found
    }
}

const MISSION_FIELDS: &[&str] = &[
    "format",
    "version",
    "id",
    "takeoff_alt_m",
    "return_point",
    "waypoints",
    "geofences",
];
const LOCATION_FIELDS: &[&str] = &["lat", "lon", "alt_m", "frame"];
const WAYPOINT_FIELDS: &[&str] = &[
    "id",
    "lat",
    "lon",
    "alt_m",
    "frame",
    "speed_m_s",
    "hold_s",
    "action",
];
const FENCE_FIELDS: &[&str] = &["kind", "polygon", "circle"];
const CIRCLE_FIELDS: &[&str] = &["lat", "lon", "radius_m"];

const FRAMES: &[(&str, AltFrame)] = &[
    ("relative", AltFrame::Relative),
    ("amsl", AltFrame::Amsl),
    ("terrain", AltFrame::Terrain),
];
const ACTIONS: &[(&str, WaypointAction)] = &[
    ("fly_through", WaypointAction::FlyThrough),
    ("loiter", WaypointAction::Loiter),
    ("land", WaypointAction::Land),
];
const KINDS: &[(&str, FenceKind)] = &[
    ("inclusion", FenceKind::Inclusion),
    ("exclusion", FenceKind::Exclusion),
];

/// Reads the document; `None` when its format or version is wrong, which
/// makes the rest unreadable.
fn read_mission(root: &Value, errors: &mut Vec<MissionError>) -> Option<Draft> {
    let map = as_object(root, "", errors)?;
    let before = errors.len();
    match map.get("format") {
        None => errors.push(MissionError::new("", K::MissingField("format"))),
        Some(Value::String(s)) if s == FORMAT => {}
        Some(other) => errors.push(MissionError::new(
            "format",
            K::WrongFormat {
                found: other
                    .as_str()
                    .map(str::to_string)
                    .unwrap_or_else(|| type_name(other)),
            },
        )),
    }
    match map.get("version") {
        None => errors.push(MissionError::new("", K::MissingField("version"))),
        Some(v) if v.as_u64() == Some(u64::from(VERSION)) => {}
        Some(other) => errors.push(MissionError::new(
            "version",
            K::UnsupportedVersion {
                found: type_name(other),
                supported: VERSION,
            },
        )),
    }
    if errors.len() > before {
        return None;
    }
    let mut obj = Obj::new(root, String::new(), MISSION_FIELDS, errors)?;
    let mut draft = Draft {
        id: obj.string("id").map(str::to_string),
        takeoff_alt_m: obj.number("takeoff_alt_m"),
        ..Draft::default()
    };
    let return_point = obj.required("return_point");
    let waypoints = obj.required("waypoints");
    let geofences = obj.map.get("geofences");
    draft.return_point =
        return_point.and_then(|v| read_location(v, "return_point".to_string(), errors));
    draft.waypoints = waypoints.and_then(|v| {
        let items = as_array(v, "waypoints", errors)?;
        Some(
            items
                .iter()
                .enumerate()
                .map(|(i, item)| read_waypoint(item, format!("waypoints[{i}]"), errors))
                .collect(),
        )
    });
    if let Some(v) = geofences {
        match as_array(v, "geofences", errors) {
            Some(items) => {
                draft.fences = items
                    .iter()
                    .enumerate()
                    .map(|(i, item)| read_fence(item, format!("geofences[{i}]"), errors))
                    .collect()
            }
            // Unreadable fences must not pass for no fences.
            None => draft.fences = vec![None],
        }
    }
    Some(draft)
}

fn read_location(v: &Value, path: String, errors: &mut Vec<MissionError>) -> Option<Location> {
    let mut obj = Obj::new(v, path, LOCATION_FIELDS, errors)?;
    read_location_fields(&mut obj)
}

fn read_location_fields(obj: &mut Obj<'_, '_>) -> Option<Location> {
    let lat_deg = obj.number("lat");
    let lon_deg = obj.number("lon");
    let alt_m = obj.number("alt_m");
    let frame = obj.choice(
        "frame",
        FRAMES,
        "one of \"relative\", \"amsl\", \"terrain\"",
    );
    Some(Location {
        lat_deg: lat_deg?,
        lon_deg: lon_deg?,
        alt_m: alt_m?,
        frame: frame?,
    })
}

fn read_waypoint(v: &Value, path: String, errors: &mut Vec<MissionError>) -> Option<Waypoint> {
    let mut obj = Obj::new(v, path, WAYPOINT_FIELDS, errors)?;
    let id =
        obj.required("id")
            .and_then(|v| match v.as_u64().and_then(|id| u32::try_from(id).ok()) {
                Some(id) => Some(id),
                None => {
                    let found = type_name(v);
                    obj.errors.push(MissionError::new(
                        obj.path("id"),
                        K::WrongType {
                            expected: "a whole number in 0..=4294967295",
                            found,
                        },
                    ));
                    None
                }
            });
    let location = read_location_fields(&mut obj);
    let speed_m_s = obj.optional_number("speed_m_s");
    let hold = match obj.optional_number("hold_s") {
        Ok(None) => Some(Duration::ZERO),
        Ok(Some(s)) if s < 0.0 => {
            obj.errors
                .push(MissionError::new(obj.path("hold_s"), K::Negative(s)));
            None
        }
        Ok(Some(s)) if s > MAX_HOLD_S => {
            obj.errors
                .push(MissionError::new(obj.path("hold_s"), K::HoldTooLong(s)));
            None
        }
        Ok(Some(s)) => Duration::try_from_secs_f64(s).ok(),
        Err(()) => None,
    };
    let action = match obj.map.get("action") {
        None => Some(WaypointAction::FlyThrough),
        Some(_) => obj.choice(
            "action",
            ACTIONS,
            "one of \"fly_through\", \"loiter\", \"land\"",
        ),
    };
    Some(Waypoint {
        id: id?,
        location: location?,
        speed_m_s: speed_m_s.ok()?,
        hold: hold?,
        action: action?,
    })
}

fn read_fence(v: &Value, path: String, errors: &mut Vec<MissionError>) -> Option<Fence> {
    let mut obj = Obj::new(v, path, FENCE_FIELDS, errors)?;
    let kind = obj.choice("kind", KINDS, "one of \"inclusion\", \"exclusion\"");
    let shape = match (obj.map.get("polygon"), obj.map.get("circle")) {
        (Some(polygon), None) => read_polygon(polygon, obj.path("polygon"), obj.errors),
        (None, Some(circle)) => {
            let mut c = Obj::new(circle, obj.path("circle"), CIRCLE_FIELDS, obj.errors)?;
            let lat_deg = c.number("lat");
            let lon_deg = c.number("lon");
            let radius_m = c.number("radius_m");
            Some(FenceShape::Circle {
                center: LatLon::new(lat_deg?, lon_deg?),
                radius_m: radius_m?,
            })
        }
        _ => {
            obj.errors.push(MissionError::new(
                obj.path.clone(),
                K::ExactlyOneOf("`polygon` or `circle`"),
            ));
            None
        }
    };
    Some(Fence {
        kind: kind?,
        shape: shape?,
    })
}

fn read_polygon(v: &Value, path: String, errors: &mut Vec<MissionError>) -> Option<FenceShape> {
    let items = as_array(v, &path, errors)?;
    let mut vertices = Vec::with_capacity(items.len());
    let mut ok = true;
    for (j, item) in items.iter().enumerate() {
        let vertex_path = format!("{path}[{j}]");
        match item.as_array().map(Vec::as_slice) {
            Some([lat, lon]) => {
                let lat = as_number(lat, &format!("{vertex_path}[0]"), errors);
                let lon = as_number(lon, &format!("{vertex_path}[1]"), errors);
                match (lat, lon) {
                    (Some(lat), Some(lon)) => vertices.push(LatLon::new(lat, lon)),
                    _ => ok = false,
                }
            }
            _ => {
                errors.push(MissionError::new(
                    vertex_path,
                    K::WrongType {
                        expected: "a [lat, lon] pair",
                        found: type_name(item),
                    },
                ));
                ok = false;
            }
        }
    }
    if vertices.len() > 3 && vertices.first() == vertices.last() {
        vertices.pop();
    }
    ok.then_some(FenceShape::Polygon { vertices })
}
