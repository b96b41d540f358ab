//! Positions on the Earth as the rest of the core uses them.
//!
//! Latitude and longitude are kept in degrees with their units in the field
//! names; the `geo` crate's `x = lon, y = lat` convention is confined to the
//! geofence module so the two orders never meet in application code.

use serde::{Deserialize, Serialize};

/// A horizontal position in WGS-84 degrees.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatLon {
    pub lat_deg: f64,
    pub lon_deg: f64,
}

impl LatLon {
    pub const fn new(lat_deg: f64, lon_deg: f64) -> LatLon {
        LatLon { lat_deg, lon_deg }
    }
}

/// What an altitude is measured from.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AltFrame {
    /// Above the home position (MAV_FRAME_GLOBAL_RELATIVE_ALT).
    Relative,
    /// Above mean sea level (MAV_FRAME_GLOBAL).
    Amsl,
    /// Above the terrain under the vehicle (MAV_FRAME_GLOBAL_TERRAIN_ALT).
    Terrain,
}

/// A three-dimensional position: a point and an altitude in a stated frame.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Location {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub frame: AltFrame,
}

impl Location {
    pub const fn new(lat_deg: f64, lon_deg: f64, alt_m: f64, frame: AltFrame) -> Location {
        Location {
            lat_deg,
            lon_deg,
            alt_m,
            frame,
        }
    }

    pub const fn lat_lon(&self) -> LatLon {
        LatLon {
            lat_deg: self.lat_deg,
            lon_deg: self.lon_deg,
        }
    }
}

impl LatLon {
    /// Great-circle (haversine) distance to `other`, in metres.
    pub fn distance_m(&self, other: &LatLon) -> f64 {
        use geo::{Distance, Haversine, Point};
        Haversine.distance(
            Point::new(self.lon_deg, self.lat_deg),
            Point::new(other.lon_deg, other.lat_deg),
        )
    }

    /// Initial bearing towards `other`, in degrees clockwise from north (0..360).
    pub fn bearing_deg(&self, other: &LatLon) -> f64 {
        use geo::{Bearing, Haversine, Point};
        let b = Haversine.bearing(
            Point::new(self.lon_deg, self.lat_deg),
            Point::new(other.lon_deg, other.lat_deg),
        );
        b.rem_euclid(360.0)
    }

    /// The point `distance_m` away along `bearing_deg`.
    pub fn destination(&self, bearing_deg: f64, distance_m: f64) -> LatLon {
        use geo::{Destination, Haversine, Point};
        let p = Haversine.destination(
            Point::new(self.lon_deg, self.lat_deg),
            bearing_deg,
            distance_m,
        );
        LatLon {
            lat_deg: p.y(),
            lon_deg: p.x(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn destination_and_distance_agree() {
        let home = LatLon::new(-35.363261, 149.165230);
        let there = home.destination(90.0, 500.0);
        assert!((home.distance_m(&there) - 500.0).abs() < 0.01);
        assert!((home.bearing_deg(&there) - 90.0).abs() < 0.01);
    }
}
