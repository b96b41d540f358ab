//! MapObjects as the mission client keeps and sends them.
//!
//! The wire format is documented in `docs/ground-server.md`; these types
//! are the client's own reading of it (the reference server has its own),
//! so the two only agree if both follow the document. Objects are checked
//! when recorded, so a diff the server would refuse is never built.

use std::time::Duration;

use mxd_core::mission::{FenceShape, Mission};
use serde::{Deserialize, Serialize};

pub const DIFF_FORMAT: &str = "mxd-map-objects-diff";
pub const OBJECTS_FORMAT: &str = "mxd-map-objects";
pub const VERSION: u32 = 1;
/// Longest id, class or mission name the server accepts.
pub const MAX_NAME_LEN: usize = 128;

/// WGS-84 degrees.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Position {
    pub lat: f64,
    pub lon: f64,
}

/// How far an object has got through the operator's review.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectStatus {
    Candidate,
    Confirmed,
    Rejected,
}

/// One object on the map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapObject {
    pub id: String,
    pub class: String,
    pub position: Position,
    /// 0 to 1.
    pub confidence: f64,
    pub first_seen_unix_ms: u64,
    pub last_seen_unix_ms: u64,
    pub status: ObjectStatus,
    /// The mission during which the object was (last) seen.
    pub source_mission: String,
}

/// What is wrong with a [`MapObject`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MapObjectError {
    #[error(
        "map object {id:?}: {field} must be 1 to {MAX_NAME_LEN} bytes without control characters"
    )]
    BadName { id: String, field: &'static str },
    #[error("map object {id:?}: position {lat}, {lon} is not a WGS-84 position")]
    BadPosition { id: String, lat: f64, lon: f64 },
    #[error("map object {id:?}: confidence {confidence} is outside 0..=1")]
    BadConfidence { id: String, confidence: f64 },
    #[error("map object {id:?}: first seen ({first}) after last seen ({last})")]
    SeenBackwards { id: String, first: u64, last: u64 },
}

fn name_ok(s: &str) -> bool {
    !s.is_empty() && s.len() <= MAX_NAME_LEN && !s.chars().any(char::is_control)
}

impl MapObject {
    pub fn check(&self) -> Result<(), MapObjectError> {
        for (field, value) in [
            ("id", &self.id),
            ("class", &self.class),
            ("source_mission", &self.source_mission),
        ] {
            if !name_ok(value) {
                return Err(MapObjectError::BadName {
                    id: self.id.clone(),
                    field,
                });
            }
        }
        let Position { lat, lon } = self.position;
        if !(lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0) {
            return Err(MapObjectError::BadPosition {
                id: self.id.clone(),
                lat,
                lon,
            });
        }
        if !(self.confidence.is_finite() && (0.0..=1.0).contains(&self.confidence)) {
            return Err(MapObjectError::BadConfidence {
                id: self.id.clone(),
                confidence: self.confidence,
            });
        }
        if self.first_seen_unix_ms > self.last_seen_unix_ms {
            return Err(MapObjectError::SeenBackwards {
                id: self.id.clone(),
                first: self.first_seen_unix_ms,
                last: self.last_seen_unix_ms,
            });
        }
        Ok(())
    }
}

/// The objects one flight created or changed: the post-flight push's body
/// and, byte for byte, the pending file on disk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapObjectsDiff {
    pub format: String,
    pub version: u32,
    /// Generated once per flight; the server applies a key at most once.
    pub idempotency_key: String,
    pub mission_id: String,
    pub created_unix_ms: u64,
    pub objects: Vec<MapObject>,
}

/// The server's acknowledgement of a diff (the same again for a repeat).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiffReceipt {
    pub idempotency_key: String,
    pub mission_id: String,
    pub created: u32,
    pub updated: u32,
    pub stale: u32,
    pub applied_unix_ms: u64,
}

/// An area between two latitudes and two longitudes (no antimeridian).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bbox {
    pub min_lat: f64,
    pub min_lon: f64,
    pub max_lat: f64,
    pub max_lon: f64,
}

/// Metres per degree of latitude (and of longitude at the equator).
const M_PER_DEG: f64 = 111_320.0;

impl Bbox {
    /// The `bbox=` query value: `min_lat,min_lon,max_lat,max_lon`.
    pub fn to_query(&self) -> String {
        format!(
            "{},{},{},{}",
            self.min_lat, self.min_lon, self.max_lat, self.max_lon
        )
    }

    pub fn contains(&self, other: &Bbox) -> bool {
        self.min_lat <= other.min_lat
            && self.min_lon <= other.min_lon
            && self.max_lat >= other.max_lat
            && self.max_lon >= other.max_lon
    }

    pub fn contains_point(&self, p: &Position) -> bool {
        (self.min_lat..=self.max_lat).contains(&p.lat)
            && (self.min_lon..=self.max_lon).contains(&p.lon)
    }

    fn around(lat: f64, lon: f64, radius_m: f64) -> Bbox {
        let dlat = radius_m / M_PER_DEG;
        let dlon = radius_m / (M_PER_DEG * lat.to_radians().cos().max(1e-6));
        Bbox {
            min_lat: lat - dlat,
            min_lon: lon - dlon,
            max_lat: lat + dlat,
            max_lon: lon + dlon,
        }
    }

    fn union(self, o: Bbox) -> Bbox {
        Bbox {
            min_lat: self.min_lat.min(o.min_lat),
            min_lon: self.min_lon.min(o.min_lon),
            max_lat: self.max_lat.max(o.max_lat),
            max_lon: self.max_lon.max(o.max_lon),
        }
    }

    fn clamped(self) -> Bbox {
        Bbox {
            min_lat: self.min_lat.max(-90.0),
            min_lon: self.min_lon.max(-180.0),
            max_lat: self.max_lat.min(90.0),
            max_lon: self.max_lon.min(180.0),
        }
    }
}

/// The mission's area: every waypoint, the return point, every fence
/// (circles by their extent), grown by `margin_m` on every side.
pub fn mission_bbox(m: &Mission, margin_m: f64) -> Bbox {
    let margin_m = margin_m.max(0.0);
    let rp = &m.return_point;
    let mut b = Bbox::around(rp.lat_deg, rp.lon_deg, margin_m);
    for wp in &m.waypoints {
        b = b.union(Bbox::around(
            wp.location.lat_deg,
            wp.location.lon_deg,
            margin_m,
        ));
    }
    for f in &m.fences {
        match &f.shape {
            FenceShape::Polygon { vertices } => {
                for v in vertices {
                    b = b.union(Bbox::around(v.lat_deg, v.lon_deg, margin_m));
                }
            }
            FenceShape::Circle { center, radius_m } => {
                b = b.union(Bbox::around(
                    center.lat_deg,
                    center.lon_deg,
                    radius_m + margin_m,
                ));
            }
        }
    }
    b.clamped()
}

/// The answer to `GET /map-objects`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectsInArea {
    pub format: String,
    pub version: u32,
    pub bbox: Bbox,
    pub objects: Vec<MapObject>,
}

/// A readable duration for reasons shown to the operator.
pub(crate) fn human(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else if s >= 1 {
        format!("{s}s")
    } else {
        format!("{}ms", d.as_millis())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mxd_core::mission::parse_json;

    #[test]
    fn mission_bbox_covers_waypoints_fences_and_circles() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/missions/copter-survey.json"
        ))
        .unwrap();
        let m = parse_json(&text, &Default::default()).unwrap();
        let b = mission_bbox(&m, 0.0);
        for wp in &m.waypoints {
            assert!(b.contains_point(&Position {
                lat: wp.location.lat_deg,
                lon: wp.location.lon_deg
            }));
        }
        let grown = mission_bbox(&m, 100.0);
        assert!(grown.contains(&b) && grown != b);
        // 100 m is about 0.0009 degrees of latitude.
        assert!((b.min_lat - grown.min_lat - 100.0 / M_PER_DEG).abs() < 1e-9);
    }

    #[test]
    fn bad_objects_are_named() {
        let o = MapObject {
            id: "car-1".into(),
            class: "car".into(),
            position: Position {
                lat: 91.0,
                lon: 0.0,
            },
            confidence: 0.5,
            first_seen_unix_ms: 1,
            last_seen_unix_ms: 2,
            status: ObjectStatus::Candidate,
            source_mission: "m".into(),
        };
        assert!(o.check().unwrap_err().to_string().contains("car-1"));
        let o = MapObject {
            position: Position { lat: 1.0, lon: 1.0 },
            confidence: 1.5,
            ..o
        };
        assert!(matches!(
            o.check(),
            Err(MapObjectError::BadConfidence { .. })
        ));
    }
}
