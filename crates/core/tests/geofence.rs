//! The geofence against an independent reference: the `geo` crate's planar
//! predicates on the same polygons in degrees. The local equirectangular
//! frame is an affine map of degrees, so inside/outside and crossing answers
//! must agree exactly, except within a hair of the boundary, where ours
//! counts the boundary (±1 mm) as part of the fence.

use geo::{Contains, Coord, Distance, Euclidean, Intersects, Line, LineString, Polygon};
use mxd_core::geofence::{BreachKind, FenceSet};
use mxd_core::mission::{Fence, FenceKind, FenceShape};
use mxd_core::position::LatLon;

const HOME: LatLon = LatLon::new(-35.363261, 149.165230);
/// Closer than this to the boundary (in degrees, ~1 cm) the two may differ.
const NEAR_DEG: f64 = 1e-7;

struct XorShift(u64);

impl XorShift {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A star-shaped, strongly concave polygon of `n` vertices around `HOME`.
fn spiky_polygon(n: usize, rng: &mut XorShift) -> Vec<LatLon> {
    (0..n)
        .map(|i| {
            let angle = i as f64 / n as f64 * std::f64::consts::TAU;
            let radius_m = 300.0 + 700.0 * rng.unit();
            HOME.destination(angle.to_degrees(), radius_m)
        })
        .collect()
}

fn reference(vertices: &[LatLon]) -> Polygon<f64> {
    let ring: Vec<Coord<f64>> = vertices
        .iter()
        .map(|v| Coord {
            x: v.lon_deg,
            y: v.lat_deg,
        })
        .collect();
    Polygon::new(LineString::from(ring), vec![])
}

fn random_point(rng: &mut XorShift) -> LatLon {
    HOME.destination(360.0 * rng.unit(), 1100.0 * rng.unit().sqrt())
}

fn coord(p: LatLon) -> Coord<f64> {
    Coord {
        x: p.lon_deg,
        y: p.lat_deg,
    }
}

fn near_boundary_point(polygon: &Polygon<f64>, p: LatLon) -> bool {
    Euclidean.distance(&geo::Point::from(coord(p)), polygon.exterior()) < NEAR_DEG
}

fn near_boundary_leg(polygon: &Polygon<f64>, line: &Line<f64>) -> bool {
    !line.intersects(polygon.exterior()) && Euclidean.distance(line, polygon.exterior()) < NEAR_DEG
}

fn agree_on_random_queries(vertices: usize, points: usize, legs: usize, seed: u64) {
    let mut rng = XorShift(seed);
    let ring = spiky_polygon(vertices, &mut rng);
    let geo_polygon = reference(&ring);
    let inclusion = FenceSet::new(&[Fence {
        kind: FenceKind::Inclusion,
        shape: FenceShape::Polygon {
            vertices: ring.clone(),
        },
    }]);
    let exclusion = FenceSet::new(&[Fence {
        kind: FenceKind::Exclusion,
        shape: FenceShape::Polygon { vertices: ring },
    }]);
    let (mut inside, mut crossing) = (0, 0);
    for _ in 0..points {
        let p = random_point(&mut rng);
        if near_boundary_point(&geo_polygon, p) {
            continue;
        }
        let expected = geo_polygon.contains(&geo::Point::from(coord(p)));
        inside += usize::from(expected);
        assert_eq!(
            inclusion.check_point(p).is_ok(),
            expected,
            "seed {seed}: point {p:?}"
        );
        assert_eq!(
            exclusion.check_point(p).is_err(),
            expected,
            "seed {seed}: point {p:?}"
        );
    }
    for _ in 0..legs {
        let a = random_point(&mut rng);
        let b = a.destination(360.0 * rng.unit(), 600.0 * rng.unit());
        let line = Line::new(coord(a), coord(b));
        if near_boundary_leg(&geo_polygon, &line) {
            continue;
        }
        // Away from the boundary, a leg meets it only by crossing it.
        let a_inside = geo_polygon.contains(&geo::Point::from(coord(a)));
        let b_inside = geo_polygon.contains(&geo::Point::from(coord(b)));
        let crosses = line.intersects(geo_polygon.exterior());
        let contained = a_inside && b_inside && !crosses;
        let touches = a_inside || b_inside || crosses;
        crossing += usize::from(touches && !contained);
        assert_eq!(
            inclusion.check_leg(a, b).is_ok(),
            contained,
            "seed {seed}: leg {a:?} → {b:?}"
        );
        assert_eq!(
            exclusion.check_leg(a, b).is_err(),
            touches,
            "seed {seed}: leg {a:?} → {b:?}"
        );
    }
    // The queries must exercise both answers, or the comparison proves nothing.
    assert!(
        inside > points / 10 && inside < points * 9 / 10,
        "{inside} of {points} inside"
    );
    assert!(
        crossing > legs / 20,
        "{crossing} of {legs} legs cross the boundary"
    );
}

#[test]
fn agrees_with_geo_on_a_concave_polygon() {
    for seed in [1, 2, 3, 0xdead_beef] {
        agree_on_random_queries(60, 3_000, 3_000, seed);
    }
}

#[test]
fn agrees_with_geo_on_a_ten_thousand_vertex_polygon() {
    agree_on_random_queries(10_000, 1_000, 300, 42);
}

#[test]
fn a_long_leg_between_two_exclusions_is_judged_against_each() {
    let circle = |east_m: f64, radius_m: f64| Fence {
        kind: FenceKind::Exclusion,
        shape: FenceShape::Circle {
            center: HOME.destination(90.0, east_m),
            radius_m,
        },
    };
    let set = FenceSet::new(&[circle(1000.0, 50.0), circle(3000.0, 50.0)]);
    let a = HOME.destination(0.0, 60.0);
    let b = HOME.destination(90.0, 4000.0).destination(0.0, 60.0);
    assert_eq!(set.check_leg(a, b), Ok(()));
    let breaches = set.leg_breaches(a, HOME.destination(90.0, 4000.0));
    assert_eq!(
        breaches
            .iter()
            .map(|b| (b.fence_index, b.breach))
            .collect::<Vec<_>>(),
        [
            (Some(0), BreachKind::LegCrossesExclusion),
            (Some(1), BreachKind::LegCrossesExclusion)
        ]
    );
}
