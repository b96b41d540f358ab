//! The local metric frame each fence is tested in.
//!
//! An equirectangular projection about one reference point turns degrees into
//! metres east (`x`) and north (`y`) so that segment and circle tests are plain
//! planar geometry. Over the extent of a fence the projection differs from the
//! sphere by about L²/8R (L the extent, R the Earth's radius): ~2 cm at 1 km,
//! ~2 m at 10 km. Each fence gets its own reference point so the error is set
//! by the fence's size, not by its distance from anything else.

use crate::position::LatLon;

/// Mean Earth radius (IUGG), the same one `geo`'s haversine uses.
pub(crate) const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// A point in a local frame: metres east and north of the reference point.
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct Xy {
    pub x: f64,
    pub y: f64,
}

impl Xy {
    pub(crate) const fn new(x: f64, y: f64) -> Xy {
        Xy { x, y }
    }

    fn sub(self, o: Xy) -> Xy {
        Xy::new(self.x - o.x, self.y - o.y)
    }

    fn dot(self, o: Xy) -> f64 {
        self.x * o.x + self.y * o.y
    }

    pub(crate) fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
}

/// Twice the signed area of the triangle `a b c`: positive when `c` is left
/// of the directed line `a → b`.
pub(crate) fn orient(a: Xy, b: Xy, c: Xy) -> f64 {
    (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)
}

/// Where the point of segment `a b` closest to `p` lies, as a parameter in
/// `0..=1`, and its distance from `p`.
pub(crate) fn closest_on_segment(p: Xy, a: Xy, b: Xy) -> (f64, f64) {
    let ab = b.sub(a);
    let len2 = ab.dot(ab);
    let t = if len2 > 0.0 {
        (p.sub(a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = Xy::new(a.x + t * ab.x, a.y + t * ab.y);
    (t, p.sub(q).norm())
}

pub(crate) fn point_segment_distance(p: Xy, a: Xy, b: Xy) -> f64 {
    closest_on_segment(p, a, b).1
}

/// An equirectangular projection about `origin`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct LocalFrame {
    origin: LatLon,
    m_per_deg_lat: f64,
    m_per_deg_lon: f64,
}

impl LocalFrame {
    pub(crate) fn new(origin: LatLon) -> LocalFrame {
        let m_per_deg_lat = EARTH_RADIUS_M * std::f64::consts::PI / 180.0;
        LocalFrame {
            origin,
            m_per_deg_lat,
            m_per_deg_lon: m_per_deg_lat * origin.lat_deg.to_radians().cos(),
        }
    }

    pub(crate) fn project(&self, p: LatLon) -> Xy {
        Xy::new(
            (p.lon_deg - self.origin.lon_deg) * self.m_per_deg_lon,
            (p.lat_deg - self.origin.lat_deg) * self.m_per_deg_lat,
        )
    }

    pub(crate) fn m_per_deg_lat(&self) -> f64 {
        self.m_per_deg_lat
    }

    pub(crate) fn m_per_deg_lon(&self) -> f64 {
        self.m_per_deg_lon
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_distances_match_haversine_within_the_documented_bound() {
        let origin = LatLon::new(-35.363261, 149.165230);
        let frame = LocalFrame::new(origin);
        for (bearing_deg, distance_m, bound_m) in [
            (0.0, 1000.0, 0.05),
            (45.0, 1000.0, 0.05),
            (90.0, 5000.0, 1.0),
        ] {
            let q = origin.destination(bearing_deg, distance_m);
            let local = frame.project(q).norm();
            assert!(
                (local - distance_m).abs() < bound_m,
                "{bearing_deg}° {distance_m} m: local {local} m"
            );
        }
    }

    #[test]
    fn segment_distance_clamps_to_the_ends() {
        let a = Xy::new(0.0, 0.0);
        let b = Xy::new(10.0, 0.0);
        assert_eq!(point_segment_distance(Xy::new(5.0, 3.0), a, b), 3.0);
        assert_eq!(point_segment_distance(Xy::new(13.0, 4.0), a, b), 5.0);
        assert_eq!(point_segment_distance(Xy::new(1.0, 1.0), a, a), 2f64.sqrt());
    }
}
