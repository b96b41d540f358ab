//! Flat-earth conversions between WGS-84 degrees and local north/east metres
//! around the EKF origin. The vehicle model works in metres (simple, exact
//! kinematics); the wire speaks degrees. Errors are centimetres over a few km,
//! far below anything a companion daemon can observe.

/// Mean equatorial radius used by ArduPilot's own `Location` maths.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// A geodetic point: latitude/longitude in degrees and altitude above mean sea level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoPoint {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_amsl_m: f64,
}

impl GeoPoint {
    /// ArduPilot's default SITL location (CMAC, Canberra).
    pub const CMAC: GeoPoint = GeoPoint {
        lat_deg: -35.363261,
        lon_deg: 149.165230,
        alt_amsl_m: 584.0,
    };
}

/// North/east offset in metres of `(lat_deg, lon_deg)` from `origin`.
pub fn to_local_m(origin: &GeoPoint, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
    let north_m = (lat_deg - origin.lat_deg).to_radians() * EARTH_RADIUS_M;
    let east_m = (lon_deg - origin.lon_deg).to_radians()
        * EARTH_RADIUS_M
        * origin.lat_deg.to_radians().cos();
    (north_m, east_m)
}

/// Latitude/longitude in degrees of a north/east offset in metres from `origin`.
pub fn to_global_deg(origin: &GeoPoint, north_m: f64, east_m: f64) -> (f64, f64) {
    let lat_deg = origin.lat_deg + (north_m / EARTH_RADIUS_M).to_degrees();
    let lon_deg = origin.lon_deg
        + (east_m / (EARTH_RADIUS_M * origin.lat_deg.to_radians().cos())).to_degrees();
    (lat_deg, lon_deg)
}

/// Degrees ×1e7 as MAVLink's `*_INT` messages carry them.
pub fn deg_to_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

pub fn e7_to_deg(e7: i32) -> f64 {
    f64::from(e7) / 1e7
}

/// Horizontal distance in metres between two local points.
pub fn dist_m(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

/// Bearing in radians (0 = north, clockwise) from `a` to `b` in local metres.
pub fn bearing_rad(a: (f64, f64), b: (f64, f64)) -> f64 {
    (b.1 - a.1).atan2(b.0 - a.0)
}

/// Wraps an angle to (-π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let mut a = angle_rad % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// Even-odd point-in-polygon test on local (north, east) vertices.
pub fn point_in_polygon(p: (f64, f64), vertices: &[(f64, f64)]) -> bool {
    if vertices.len() < 3 {
        return false;
    }
    let mut inside = false;
    let mut j = vertices.len() - 1;
    for i in 0..vertices.len() {
        let (yi, xi) = vertices[i];
        let (yj, xj) = vertices[j];
        if (yi > p.0) != (yj > p.0) && p.1 < (xj - xi) * (p.0 - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_centimetre_exact() {
        let o = GeoPoint::CMAC;
        let (lat, lon) = to_global_deg(&o, 1234.5, -987.25);
        let (n, e) = to_local_m(&o, lat, lon);
        assert!((n - 1234.5).abs() < 0.01 && (e + 987.25).abs() < 0.01);
    }

    #[test]
    fn polygon_contains_centre_not_outside() {
        let sq = [(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)];
        assert!(point_in_polygon((5.0, 5.0), &sq));
        assert!(!point_in_polygon((15.0, 5.0), &sq));
    }
}
