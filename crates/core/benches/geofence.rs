//! How fast the geofence answers, for fences of 10, 1 000 and 10 000
//! vertices: the executor checks every telemetry update, and the validator
//! every leg of every mission, so both must stay cheap on large polygons.
//!
//! Each case is an inclusion polygon (a noisy circle of ~1 km radius) plus an
//! exclusion square, queried with points and legs scattered over the fence.
//! Run with `cargo bench -p mxd-core --bench geofence`.

use std::hint::black_box;
use std::time::Instant;

use mxd_core::geofence::FenceSet;
use mxd_core::mission::{Fence, FenceKind, FenceShape};
use mxd_core::position::LatLon;

const HOME: LatLon = LatLon::new(-35.363261, 149.165230);
const RUNS: usize = 5;

/// A small deterministic generator, so every run measures the same queries.
struct XorShift(u64);

impl XorShift {
    fn next_unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn offset(east_m: f64, north_m: f64) -> LatLon {
    let m_per_deg = 111_195.08;
    LatLon::new(
        HOME.lat_deg + north_m / m_per_deg,
        HOME.lon_deg + east_m / (m_per_deg * HOME.lat_deg.to_radians().cos()),
    )
}

fn fences(vertices: usize, rng: &mut XorShift) -> Vec<Fence> {
    let ring = (0..vertices)
        .map(|i| {
            let angle = i as f64 / vertices as f64 * std::f64::consts::TAU;
            let radius_m = 1000.0 + 30.0 * (rng.next_unit() - 0.5);
            offset(radius_m * angle.cos(), radius_m * angle.sin())
        })
        .collect();
    let square = [
        (200.0, 200.0),
        (300.0, 200.0),
        (300.0, 300.0),
        (200.0, 300.0),
    ];
    vec![
        Fence {
            kind: FenceKind::Inclusion,
            shape: FenceShape::Polygon { vertices: ring },
        },
        Fence {
            kind: FenceKind::Exclusion,
            shape: FenceShape::Polygon {
                vertices: square.iter().map(|&(e, n)| offset(e, n)).collect(),
            },
        },
    ]
}

fn scattered(n: usize, rng: &mut XorShift) -> Vec<LatLon> {
    (0..n)
        .map(|_| {
            offset(
                2400.0 * (rng.next_unit() - 0.5),
                2400.0 * (rng.next_unit() - 0.5),
            )
        })
        .collect()
}

/// Legs of 50 to 400 m from a point near the fence.
fn legs(n: usize, rng: &mut XorShift) -> Vec<(LatLon, LatLon)> {
    scattered(n, rng)
        .into_iter()
        .map(|a| {
            let length_m = 50.0 + 350.0 * rng.next_unit();
            (a, a.destination(360.0 * rng.next_unit(), length_m))
        })
        .collect()
}

/// Checks per second, the median of [`RUNS`] runs of `iterations` passes.
fn median_rate(queries: usize, iterations: usize, mut pass: impl FnMut() -> usize) -> f64 {
    let mut rates: Vec<f64> = (0..RUNS)
        .map(|_| {
            let start = Instant::now();
            let mut breaches = 0;
            for _ in 0..iterations {
                breaches += pass();
            }
            black_box(breaches);
            (queries * iterations) as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    rates[RUNS / 2]
}

fn format_rate(rate: f64) -> String {
    if rate >= 1e6 {
        format!("{:.1} M checks/s", rate / 1e6)
    } else {
        format!("{:.1} k checks/s", rate / 1e3)
    }
}

fn main() {
    let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
    for vertices in [10, 1_000, 10_000] {
        let set = FenceSet::new(&fences(vertices, &mut rng));
        let points = scattered(10_000, &mut rng);
        let legs = legs(2_000, &mut rng);
        let point_iterations = 20;
        let rate = median_rate(points.len(), point_iterations, || {
            points
                .iter()
                .filter(|&&p| set.check_point(black_box(p)).is_err())
                .count()
        });
        println!(
            "geofence point check, {vertices} vertices: {} (N={}, median of {RUNS} runs)",
            format_rate(rate),
            points.len() * point_iterations
        );
        let leg_iterations = if vertices >= 10_000 { 2 } else { 10 };
        let rate = median_rate(legs.len(), leg_iterations, || {
            legs.iter()
                .filter(|&&(a, b)| set.check_leg(black_box(a), black_box(b)).is_err())
                .count()
        });
        println!(
            "geofence leg check, {vertices} vertices: {} (N={}, median of {RUNS} runs)",
            format_rate(rate),
            legs.len() * leg_iterations
        );
        let few = &points[..1_000];
        let rate = median_rate(few.len(), 2, || {
            few.iter()
                .filter(|&&p| set.distance_to_boundary_m(black_box(p)).is_some())
                .count()
        });
        println!(
            "geofence distance to boundary, {vertices} vertices: {} (N={}, median of {RUNS} runs)",
            format_rate(rate),
            few.len() * 2
        );
    }
}
