//! The autopilot's copy of the fences, a margin looser than mxd's own.
//!
//! With the backup fence on, the autopilot enforces the fences it holds
//! (ArduPilot FENCE_ENABLE, PX4 GF_ACTION), so it still turns the vehicle
//! back if mxd or the companion computer dies. Both enforcing the same line
//! would make them act at once and then argue over the recovery (mxd's Land
//! for a worsening RTL, a pilot's takeover): so the autopilot gets every
//! inclusion fence moved `margin_m` outward and every exclusion fence
//! `margin_m` inward, and mxd's RTL, at its own line, always comes first.
//! Neither autopilot has a parameter that moves its fence outward
//! (ArduPilot's FENCE_MARGIN keeps the vehicle *inside* the line).

use super::local::{LocalFrame, Xy, orient};
use crate::mission::{Fence, FenceKind, FenceShape};
use crate::position::LatLon;

/// `fences` as the autopilot should hold them. An exclusion fence that
/// shrinks to nothing (a circle of radius at most `margin_m`, a polygon
/// whose moved edges turn over) is left out: only mxd enforces it.
pub fn expanded(fences: &[Fence], margin_m: f64) -> Vec<Fence> {
    if margin_m <= 0.0 {
        return fences.to_vec();
    }
    fences
        .iter()
        .filter_map(|f| {
            let outward = match f.kind {
                FenceKind::Inclusion => margin_m,
                FenceKind::Exclusion => -margin_m,
            };
            let shape = match &f.shape {
                FenceShape::Circle { center, radius_m } => {
                    let radius_m = radius_m + outward;
                    (radius_m > 0.0).then_some(FenceShape::Circle {
                        center: *center,
                        radius_m,
                    })
                }
                FenceShape::Polygon { vertices } => {
                    offset(vertices, outward).map(|vertices| FenceShape::Polygon { vertices })
                }
            }?;
            Some(Fence {
                kind: f.kind,
                shape,
            })
        })
        .collect()
}

/// Every edge moved `outward_m` away from the polygon's inside (inward
/// when negative), the corners where neighbouring moved edges meet; a
/// corner sharper than 60° is cut square, at the margin, by two points
/// each edge's margin on past it, so no spike reaches far out. `None` when the result turns over (an edge
/// reverses) or collapses.
fn offset(vertices: &[LatLon], outward_m: f64) -> Option<Vec<LatLon>> {
    let n = vertices.len();
    if n < 3 {
        return None;
    }
    let frame = LocalFrame::new(vertices[0]);
    let pts: Vec<Xy> = vertices.iter().map(|v| frame.project(*v)).collect();
    let area2: f64 = (0..n)
        .map(|i| {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum();
    if area2.abs() < 1e-9 {
        return None;
    }
    // Counter-clockwise: the outside is to the right of each edge.
    let side = if area2 > 0.0 { 1.0 } else { -1.0 };
    let normal = |a: Xy, b: Xy| {
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let len = dx.hypot(dy);
        Xy::new(dy / len * side, -dx / len * side)
    };
    let mut out: Vec<Xy> = Vec::with_capacity(n);
    // Where each vertex's points start in `out`.
    let mut starts = Vec::with_capacity(n);
    for i in 0..n {
        starts.push(out.len());
        let (prev, here, next) = (pts[(i + n - 1) % n], pts[i], pts[(i + 1) % n]);
        let (n1, n2) = (normal(prev, here), normal(here, next));
        let cos = (n1.x * n2.x + n1.y * n2.y).clamp(-1.0, 1.0);
        let bisector = Xy::new(n1.x + n2.x, n1.y + n2.y);
        let blen = bisector.norm();
        // A convex corner moved outward (or a reflex one moved inward)
        // opens; sharp ones are cut, the others mitred.
        let opens = orient(prev, here, next) * side * outward_m.signum() > 0.0;
        if opens && cos < -0.5 {
            let m = outward_m.abs();
            let (d1, d2) = (Xy::new(n1.y, -n1.x), Xy::new(n2.y, -n2.x));
            let s = side;
            out.push(Xy::new(
                here.x + n1.x * outward_m - d1.x * m * s,
                here.y + n1.y * outward_m - d1.y * m * s,
            ));
            out.push(Xy::new(
                here.x + n2.x * outward_m + d2.x * m * s,
                here.y + n2.y * outward_m + d2.y * m * s,
            ));
        } else if blen < 1e-9 {
            return None;
        } else {
            let miter = outward_m / (1.0 + cos).max(1e-9).sqrt() * std::f64::consts::SQRT_2;
            out.push(Xy::new(
                here.x + bisector.x / blen * miter,
                here.y + bisector.y / blen * miter,
            ));
        }
    }
    // Every moved edge keeps its direction, or the polygon turned over.
    let m = out.len();
    for i in 0..n {
        let j = (i + 1) % n;
        let (from, to) = (out[(starts[j] + m - 1) % m], out[starts[j]]);
        let (a, b) = (pts[i], pts[j]);
        if (to.x - from.x) * (b.x - a.x) + (to.y - from.y) * (b.y - a.y) <= 0.0 {
            return None;
        }
    }
    // The copy must keep the original's turning sense and not cross itself.
    let area2_out: f64 = (0..m)
        .map(|i| {
            let (a, b) = (out[i], out[(i + 1) % m]);
            a.x * b.y - b.x * a.y
        })
        .sum();
    if area2_out * area2 <= 0.0 || (outward_m < 0.0 && area2_out.abs() >= area2.abs()) {
        return None;
    }
    let lat_lon = |p: Xy| {
        LatLon::new(
            vertices[0].lat_deg + p.y / frame.m_per_deg_lat(),
            vertices[0].lon_deg + p.x / frame.m_per_deg_lon(),
        )
    };
    let polygon: Vec<LatLon> = out.into_iter().map(lat_lon).collect();
    super::polygon_self_intersection(&polygon)
        .is_none()
        .then_some(polygon)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geofence::FenceSet;

    const HOME: LatLon = LatLon {
        lat_deg: -35.363,
        lon_deg: 149.165,
    };

    fn square(kind: FenceKind, half_m: f64, clockwise: bool) -> Fence {
        let mut v = vec![
            HOME.destination(225.0, half_m * std::f64::consts::SQRT_2),
            HOME.destination(135.0, half_m * std::f64::consts::SQRT_2),
            HOME.destination(45.0, half_m * std::f64::consts::SQRT_2),
            HOME.destination(315.0, half_m * std::f64::consts::SQRT_2),
        ];
        if clockwise {
            v.reverse();
        }
        Fence {
            kind,
            shape: FenceShape::Polygon { vertices: v },
        }
    }

    #[test]
    fn an_inclusion_square_moves_out_by_the_margin_either_way_round() {
        for clockwise in [false, true] {
            let f = square(FenceKind::Inclusion, 200.0, clockwise);
            let copy = expanded(std::slice::from_ref(&f), 50.0);
            let set = FenceSet::new(&copy);
            // 240 m east is outside mxd's fence, inside the autopilot's.
            assert!(set.check_point(HOME.destination(90.0, 240.0)).is_ok());
            assert!(set.check_point(HOME.destination(90.0, 260.0)).is_err());
            assert!(
                FenceSet::new(&[f])
                    .check_point(HOME.destination(90.0, 240.0))
                    .is_err()
            );
            // A right-angle corner is mitred: the copy's corner is 50√2 m out.
            let corner = HOME.destination(45.0, 250.0 * std::f64::consts::SQRT_2 - 1.0);
            assert!(set.check_point(corner).is_ok(), "clockwise {clockwise}");
        }
    }

    #[test]
    fn an_exclusion_shrinks_and_one_too_small_is_left_to_mxd() {
        let f = square(FenceKind::Exclusion, 100.0, false);
        let copy = expanded(&[f], 30.0);
        let set = FenceSet::new(&copy);
        assert!(set.check_point(HOME.destination(90.0, 80.0)).is_ok());
        assert!(set.check_point(HOME.destination(90.0, 60.0)).is_err());
        assert!(expanded(&[square(FenceKind::Exclusion, 20.0, true)], 30.0).is_empty());
        let circle = |kind, radius_m| Fence {
            kind,
            shape: FenceShape::Circle {
                center: HOME,
                radius_m,
            },
        };
        assert_eq!(
            expanded(
                &[
                    circle(FenceKind::Inclusion, 300.0),
                    circle(FenceKind::Exclusion, 20.0)
                ],
                50.0
            ),
            vec![circle(FenceKind::Inclusion, 350.0)]
        );
    }

    #[test]
    fn a_sharp_corner_is_cut_not_spiked() {
        // A 20° wedge: a mitre would reach 50 / sin 10° = 288 m out.
        let tip = HOME.destination(0.0, 1000.0);
        let f = Fence {
            kind: FenceKind::Inclusion,
            shape: FenceShape::Polygon {
                vertices: vec![
                    HOME.destination(190.0, 10.0),
                    tip,
                    HOME.destination(170.0, 10.0),
                ],
            },
        };
        let copy = expanded(&[f], 50.0);
        let FenceShape::Polygon { vertices } = &copy[0].shape else {
            panic!("{copy:?}");
        };
        let furthest = vertices
            .iter()
            .map(|v| HOME.distance_m(v))
            .fold(0.0, f64::max);
        assert!(furthest < 1000.0 + 75.0, "{furthest}");
        assert!(
            FenceSet::new(&copy)
                .check_point(HOME.destination(0.0, 1040.0))
                .is_ok()
        );
    }
}
