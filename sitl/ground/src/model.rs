//! The MapObjects wire format as the server reads and writes it.
//!
//! Written from `docs/ground-server.md` alone and shared with no client, so
//! a client that drifts from the documented format fails against this
//! server instead of agreeing with itself. Input is read strictly (unknown
//! fields refused) and every problem is reported with its JSON path.

use serde::{Deserialize, Serialize};

pub const OBJECTS_FORMAT: &str = "mxd-map-objects";
pub const DIFF_FORMAT: &str = "mxd-map-objects-diff";
pub const VERSION: u32 = 1;

/// Most objects one diff may carry.
pub const MAX_DIFF_OBJECTS: usize = 10_000;
/// Longest id, class, key or mission id accepted.
pub const MAX_NAME_LEN: usize = 128;

/// Where an object is, WGS-84 degrees.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Position {
    pub lat: f64,
    pub lon: f64,
}

/// How far an object has got through the operator's review.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectStatus {
    Candidate,
    Confirmed,
    Rejected,
}

impl ObjectStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            ObjectStatus::Candidate => "candidate",
            ObjectStatus::Confirmed => "confirmed",
            ObjectStatus::Rejected => "rejected",
        }
    }

    pub fn parse(s: &str) -> Option<ObjectStatus> {
        match s {
            "candidate" => Some(ObjectStatus::Candidate),
            "confirmed" => Some(ObjectStatus::Confirmed),
            "rejected" => Some(ObjectStatus::Rejected),
            _ => None,
        }
    }
}

/// One object on the map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapObject {
    pub id: String,
    pub class: String,
    pub position: Position,
    /// 0 to 1.
    pub confidence: f64,
    pub first_seen_unix_ms: u64,
    pub last_seen_unix_ms: u64,
    pub status: ObjectStatus,
    pub source_mission: String,
}

/// The objects one flight created or changed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapObjectsDiff {
    pub format: String,
    pub version: u32,
    /// May instead (or also, with the same value) come as the
    /// `Idempotency-Key` header.
    #[serde(default)]
    pub idempotency_key: Option<String>,
    pub mission_id: String,
    pub created_unix_ms: u64,
    pub objects: Vec<MapObject>,
}

/// The server's answer to an applied diff; a repeated key gets the same one.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiffReceipt {
    pub idempotency_key: String,
    pub mission_id: String,
    /// Objects the server did not have.
    pub created: u32,
    /// Objects replaced by the diff's newer sighting.
    pub updated: u32,
    /// Objects the server had seen more recently than the diff; only their
    /// `first_seen_unix_ms` may have moved earlier.
    pub stale: u32,
    pub applied_unix_ms: u64,
}

/// The answer to `GET /map-objects`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectsInArea {
    pub format: String,
    pub version: u32,
    pub bbox: Bbox,
    pub objects: Vec<MapObject>,
}

/// An area between two latitudes and two longitudes (no antimeridian).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bbox {
    pub min_lat: f64,
    pub min_lon: f64,
    pub max_lat: f64,
    pub max_lon: f64,
}

impl Bbox {
    /// Reads `min_lat,min_lon,max_lat,max_lon`.
    pub fn parse(text: &str) -> Result<Bbox, String> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(format!(
                "bbox {text:?}: expected min_lat,min_lon,max_lat,max_lon (4 numbers), found {}",
                parts.len()
            ));
        }
        let mut v = [0.0; 4];
        for (i, p) in parts.iter().enumerate() {
            v[i] = p
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("bbox {text:?}: {p:?} is not a number"))?;
        }
        let b = Bbox {
            min_lat: v[0],
            min_lon: v[1],
            max_lat: v[2],
            max_lon: v[3],
        };
        if !(-90.0..=90.0).contains(&b.min_lat) || !(-90.0..=90.0).contains(&b.max_lat) {
            return Err(format!("bbox {text:?}: latitudes must be within -90..=90"));
        }
        if !(-180.0..=180.0).contains(&b.min_lon) || !(-180.0..=180.0).contains(&b.max_lon) {
            return Err(format!(
                "bbox {text:?}: longitudes must be within -180..=180"
            ));
        }
        if b.min_lat > b.max_lat || b.min_lon > b.max_lon {
            return Err(format!(
                "bbox {text:?}: min must not exceed max (an area across the antimeridian is not supported)"
            ));
        }
        Ok(b)
    }
}

/// One problem with a request body, at a JSON path.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FieldError {
    pub path: String,
    pub reason: String,
}

fn err(errors: &mut Vec<FieldError>, path: impl Into<String>, reason: impl Into<String>) {
    errors.push(FieldError {
        path: path.into(),
        reason: reason.into(),
    });
}

fn check_name(errors: &mut Vec<FieldError>, path: &str, value: &str) {
    if value.is_empty() || value.len() > MAX_NAME_LEN {
        err(
            errors,
            path,
            format!(
                "must be 1 to {MAX_NAME_LEN} bytes long, found {}",
                value.len()
            ),
        );
    } else if value.chars().any(char::is_control) {
        err(errors, path, "must not contain control characters");
    }
}

/// Characters allowed in an idempotency key: it names rows and, on the
/// drone, files.
pub fn check_key(key: &str) -> Result<(), String> {
    if key.is_empty() || key.len() > MAX_NAME_LEN {
        return Err(format!(
            "idempotency key must be 1 to {MAX_NAME_LEN} characters long, found {}",
            key.len()
        ));
    }
    if !key
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
    {
        return Err(format!(
            "idempotency key {key:?} may only contain letters, digits, '.', '_' and '-'"
        ));
    }
    Ok(())
}

impl MapObject {
    pub fn check(&self, path: &str, errors: &mut Vec<FieldError>) {
        check_name(errors, &format!("{path}.id"), &self.id);
        check_name(errors, &format!("{path}.class"), &self.class);
        check_name(
            errors,
            &format!("{path}.source_mission"),
            &self.source_mission,
        );
        if !(self.position.lat.is_finite() && (-90.0..=90.0).contains(&self.position.lat)) {
            err(
                errors,
                format!("{path}.position.lat"),
                format!("{} is outside -90..=90", self.position.lat),
            );
        }
        if !(self.position.lon.is_finite() && (-180.0..=180.0).contains(&self.position.lon)) {
            err(
                errors,
                format!("{path}.position.lon"),
                format!("{} is outside -180..=180", self.position.lon),
            );
        }
        if !(self.confidence.is_finite() && (0.0..=1.0).contains(&self.confidence)) {
            err(
                errors,
                format!("{path}.confidence"),
                format!("{} is outside 0..=1", self.confidence),
            );
        }
        if self.first_seen_unix_ms > self.last_seen_unix_ms {
            err(
                errors,
                format!("{path}.first_seen_unix_ms"),
                format!(
                    "{} is after last_seen_unix_ms {}",
                    self.first_seen_unix_ms, self.last_seen_unix_ms
                ),
            );
        }
    }
}

impl MapObjectsDiff {
    /// Every problem with the diff; empty when it can be applied.
    pub fn check(&self) -> Vec<FieldError> {
        let mut errors = Vec::new();
        if self.format != DIFF_FORMAT {
            err(
                &mut errors,
                "format",
                format!("is {:?}, expected {DIFF_FORMAT:?}", self.format),
            );
        }
        if self.version != VERSION {
            err(
                &mut errors,
                "version",
                format!("is {}, expected {VERSION}", self.version),
            );
        }
        check_name(&mut errors, "mission_id", &self.mission_id);
        if self.objects.len() > MAX_DIFF_OBJECTS {
            err(
                &mut errors,
                "objects",
                format!(
                    "{} objects; at most {MAX_DIFF_OBJECTS} per diff",
                    self.objects.len()
                ),
            );
        }
        let mut seen = std::collections::HashSet::new();
        for (i, o) in self.objects.iter().enumerate() {
            let path = format!("objects[{i}]");
            o.check(&path, &mut errors);
            if !seen.insert(o.id.as_str()) {
                err(
                    &mut errors,
                    format!("{path}.id"),
                    format!("{:?} appears twice in the diff", o.id),
                );
            }
        }
        errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bbox_parses_and_names_what_is_wrong() {
        let b = Bbox::parse("-35.4,149.1,-35.3,149.2").unwrap();
        assert_eq!(b.max_lon, 149.2);
        assert!(Bbox::parse("1,2,3").unwrap_err().contains("4 numbers"));
        assert!(Bbox::parse("1,x,3,4").unwrap_err().contains("\"x\""));
        assert!(
            Bbox::parse("1,170,2,-170")
                .unwrap_err()
                .contains("antimeridian")
        );
        assert!(Bbox::parse("95,1,96,2").unwrap_err().contains("-90..=90"));
    }

    #[test]
    fn keys_are_file_name_safe() {
        assert!(check_key("survey.1766000000000.0a1b").is_ok());
        assert!(check_key("../etc").is_err());
        assert!(check_key("").is_err());
    }
}
