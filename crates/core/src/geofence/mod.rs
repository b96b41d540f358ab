//! Geofence checks: is a point, or a straight leg between two points, where
//! the fences allow?
//!
//! The executor asks this on every telemetry update and the validator asks it
//! for every waypoint and leg of a mission, so a [`FenceSet`] is prepared once
//! (per-fence bounding box, local metric projection, edge index) and then
//! answers without allocating.
//!
//! # Semantics
//!
//! Fences are closed sets: the boundary belongs to the fence.
//!
//! - A **point** is fine iff (there is no inclusion fence, or it lies inside
//!   or on the boundary of at least one inclusion fence) and it is not inside
//!   or on the boundary of any exclusion fence.
//! - A **leg** (the straight segment from `a` to `b`) is fine iff (there is no
//!   inclusion fence, or *one* inclusion fence contains the whole segment) and
//!   the segment touches no exclusion fence — even when both ends are outside
//!   it. Requiring one inclusion fence to hold the whole leg is conservative:
//!   a leg that runs from one inclusion fence into an overlapping one is
//!   refused. Overlapping inclusion fences should be merged into one polygon.
//! - "On the boundary" means within 1 mm of it, which absorbs rounding.
//! - Circles are tested by metric distance from their centre in the local
//!   frame; a leg against a circle is the distance from the centre to the
//!   segment.
//! - A fence given with fewer than three vertices, or a non-positive radius,
//!   contains nothing. [`crate::mission::validate`] rejects such fences, and
//!   fences spanning more than 180° of longitude (the antimeridian is out of
//!   scope), before they get here.
//!
//! # Accuracy
//!
//! Each fence is projected to a local equirectangular frame (metres east and
//! north) about the centre of its bounding box, and a leg is taken as a
//! straight line in that frame. Against the sphere this is off by about
//! L²/8R, L being the size of the fence or the length of the leg and R the
//! Earth's radius: ~2 cm at 1 km, ~2 m at 10 km, ~50 m at 50 km. Keep fences
//! and legs to a few kilometres where centimetres matter, and leave margins
//! of a few metres.
//!
//! # Cost
//!
//! Before any exact test a query is checked against the fence's bounding box
//! in degrees. Polygon edges are bucketed into latitude bands, so a point
//! check touches only the edges crossing its latitude and a leg check only
//! those in its latitude range. [`FenceSet::distance_to_boundary_m`] is a plain
//! scan of every edge.

pub mod backup;
mod local;
mod polygon;

use std::ops::ControlFlow;

use crate::mission::{Fence, FenceKind, FenceShape};
use crate::position::LatLon;

use local::{LocalFrame, Xy, point_segment_distance};
use polygon::{BOUNDARY_TOLERANCE_M, PreparedPolygon};

/// What is wrong with a point or a leg.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum BreachKind {
    /// The point is in no inclusion fence.
    OutsideInclusion,
    /// The point is inside (or on) an exclusion fence.
    InsideExclusion,
    /// No single inclusion fence holds the whole leg.
    LegLeavesInclusion,
    /// The leg touches an exclusion fence.
    LegCrossesExclusion,
}

/// One breach of the fences.
#[derive(Clone, Debug, PartialEq)]
pub struct FenceBreach {
    /// The fence breached, as an index into [`FenceSet::fences`]. For an
    /// inclusion breach it is the only inclusion fence, or for a leg the
    /// inclusion fence holding the leg's start; `None` when the breach is
    /// against several inclusion fences at once.
    pub fence_index: Option<usize>,
    pub kind: FenceKind,
    pub breach: BreachKind,
}

impl std::fmt::Display for FenceBreach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = match self.breach {
            BreachKind::OutsideInclusion => "outside the inclusion fence",
            BreachKind::InsideExclusion => "inside exclusion fence",
            BreachKind::LegLeavesInclusion => "leg leaves the inclusion fence",
            BreachKind::LegCrossesExclusion => "leg crosses exclusion fence",
        };
        match (self.breach, self.fence_index) {
            (BreachKind::OutsideInclusion | BreachKind::LegLeavesInclusion, None) => {
                write!(f, "{what}s")
            }
            (_, Some(i)) => write!(f, "{what} geofences[{i}]"),
            (_, None) => write!(f, "{what}"),
        }
    }
}

/// A set of fences prepared for repeated checks.
#[derive(Clone, Debug)]
pub struct FenceSet {
    fences: Vec<Fence>,
    prepared: Vec<PreparedFence>,
    inclusion_count: usize,
}

#[derive(Clone, Debug)]
struct PreparedFence {
    kind: FenceKind,
    bbox: DegreeBox,
    frame: LocalFrame,
    shape: PreparedShape,
}

#[derive(Clone, Debug)]
enum PreparedShape {
    Polygon(PreparedPolygon),
    /// Centred on the frame's origin.
    Circle {
        radius_m: f64,
    },
    Empty,
}

/// A latitude/longitude box, padded a little beyond the fence so that
/// boundary points are never filtered out.
#[derive(Copy, Clone, Debug)]
struct DegreeBox {
    min_lat: f64,
    max_lat: f64,
    min_lon: f64,
    max_lon: f64,
}

impl DegreeBox {
    fn contains(&self, p: LatLon) -> bool {
        self.min_lat <= p.lat_deg
            && p.lat_deg <= self.max_lat
            && self.min_lon <= p.lon_deg
            && p.lon_deg <= self.max_lon
    }

    fn overlaps_segment(&self, a: LatLon, b: LatLon) -> bool {
        a.lat_deg.max(b.lat_deg) >= self.min_lat
            && a.lat_deg.min(b.lat_deg) <= self.max_lat
            && a.lon_deg.max(b.lon_deg) >= self.min_lon
            && a.lon_deg.min(b.lon_deg) <= self.max_lon
    }
}

/// Padding of the degree boxes: about 1 cm, well over the boundary tolerance.
const BOX_PAD_DEG: f64 = 1e-7;

impl PreparedFence {
    fn new(fence: &Fence) -> PreparedFence {
        let empty = |center: LatLon| PreparedFence {
            kind: fence.kind,
            bbox: DegreeBox {
                min_lat: 1.0,
                max_lat: -1.0,
                min_lon: 1.0,
                max_lon: -1.0,
            },
            frame: LocalFrame::new(center),
            shape: PreparedShape::Empty,
        };
        match &fence.shape {
            FenceShape::Polygon { vertices } => {
                let finite = vertices
                    .iter()
                    .all(|v| v.lat_deg.is_finite() && v.lon_deg.is_finite());
                if vertices.len() < 3 || !finite {
                    return empty(LatLon::new(0.0, 0.0));
                }
                let mut b = DegreeBox {
                    min_lat: f64::INFINITY,
                    max_lat: f64::NEG_INFINITY,
                    min_lon: f64::INFINITY,
                    max_lon: f64::NEG_INFINITY,
                };
                for v in vertices {
                    b.min_lat = b.min_lat.min(v.lat_deg);
                    b.max_lat = b.max_lat.max(v.lat_deg);
                    b.min_lon = b.min_lon.min(v.lon_deg);
                    b.max_lon = b.max_lon.max(v.lon_deg);
                }
                let frame = LocalFrame::new(LatLon::new(
                    0.5 * (b.min_lat + b.max_lat),
                    0.5 * (b.min_lon + b.max_lon),
                ));
                let ring: Vec<Xy> = vertices.iter().map(|&v| frame.project(v)).collect();
                let bbox = DegreeBox {
                    min_lat: b.min_lat - BOX_PAD_DEG,
                    max_lat: b.max_lat + BOX_PAD_DEG,
                    min_lon: b.min_lon - BOX_PAD_DEG,
                    max_lon: b.max_lon + BOX_PAD_DEG,
                };
                PreparedFence {
                    kind: fence.kind,
                    bbox,
                    frame,
                    shape: PreparedShape::Polygon(PreparedPolygon::new(&ring)),
                }
            }
            &FenceShape::Circle { center, radius_m } => {
                let finite = center.lat_deg.is_finite()
                    && center.lon_deg.is_finite()
                    && radius_m.is_finite();
                if !finite || radius_m <= 0.0 {
                    return empty(LatLon::new(0.0, 0.0));
                }
                let frame = LocalFrame::new(center);
                let reach_m = radius_m * 1.01 + 0.01;
                let half_lat = reach_m / frame.m_per_deg_lat();
                let half_lon = if frame.m_per_deg_lon() > 1.0 {
                    reach_m / frame.m_per_deg_lon()
                } else {
                    360.0
                };
                let bbox = DegreeBox {
                    min_lat: center.lat_deg - half_lat,
                    max_lat: center.lat_deg + half_lat,
                    min_lon: center.lon_deg - half_lon,
                    max_lon: center.lon_deg + half_lon,
                };
                PreparedFence {
                    kind: fence.kind,
                    bbox,
                    frame,
                    shape: PreparedShape::Circle { radius_m },
                }
            }
        }
    }

    /// Inside or on the boundary.
    fn contains_point(&self, p: LatLon) -> bool {
        if !self.bbox.contains(p) {
            return false;
        }
        let local = self.frame.project(p);
        match &self.shape {
            PreparedShape::Polygon(polygon) => polygon.contains_closed(local),
            PreparedShape::Circle { radius_m } => local.norm() <= radius_m + BOUNDARY_TOLERANCE_M,
            PreparedShape::Empty => false,
        }
    }

    fn contains_segment(&self, a: LatLon, b: LatLon) -> bool {
        if !self.bbox.contains(a) || !self.bbox.contains(b) {
            return false;
        }
        let (pa, pb) = (self.frame.project(a), self.frame.project(b));
        match &self.shape {
            PreparedShape::Polygon(polygon) => polygon.contains_segment(pa, pb),
            // A disc is convex: it holds the segment iff it holds both ends.
            PreparedShape::Circle { radius_m } => {
                pa.norm().max(pb.norm()) <= radius_m + BOUNDARY_TOLERANCE_M
            }
            PreparedShape::Empty => false,
        }
    }

    fn touches_segment(&self, a: LatLon, b: LatLon) -> bool {
        if !self.bbox.overlaps_segment(a, b) {
            return false;
        }
        let (pa, pb) = (self.frame.project(a), self.frame.project(b));
        match &self.shape {
            PreparedShape::Polygon(polygon) => polygon.touches_segment(pa, pb),
            PreparedShape::Circle { radius_m } => {
                point_segment_distance(Xy::new(0.0, 0.0), pa, pb) <= radius_m + BOUNDARY_TOLERANCE_M
            }
            PreparedShape::Empty => false,
        }
    }

    fn distance_to_boundary_m(&self, p: LatLon) -> f64 {
        let local = self.frame.project(p);
        match &self.shape {
            PreparedShape::Polygon(polygon) => polygon.distance_to_boundary_m(local),
            PreparedShape::Circle { radius_m } => (local.norm() - radius_m).abs(),
            PreparedShape::Empty => f64::INFINITY,
        }
    }
}

impl FenceSet {
    /// Prepares `fences` for checking. The fences should already be
    /// validated; degenerate ones do not panic but contain nothing.
    pub fn new(fences: &[Fence]) -> FenceSet {
        FenceSet {
            fences: fences.to_vec(),
            prepared: fences.iter().map(PreparedFence::new).collect(),
            inclusion_count: fences
                .iter()
                .filter(|f| f.kind == FenceKind::Inclusion)
                .count(),
        }
    }

    pub fn fences(&self) -> &[Fence] {
        &self.fences
    }

    pub fn has_inclusion(&self) -> bool {
        self.inclusion_count > 0
    }

    /// The first breach at `p`, if any.
    pub fn check_point(&self, p: LatLon) -> Result<(), FenceBreach> {
        match self.visit_point(p, ControlFlow::Break) {
            ControlFlow::Break(breach) => Err(breach),
            ControlFlow::Continue(()) => Ok(()),
        }
    }

    /// The first breach along the straight leg from `a` to `b`, if any.
    pub fn check_leg(&self, a: LatLon, b: LatLon) -> Result<(), FenceBreach> {
        match self.visit_leg(a, b, ControlFlow::Break) {
            ControlFlow::Break(breach) => Err(breach),
            ControlFlow::Continue(()) => Ok(()),
        }
    }

    /// Every breach at `p`: the inclusion breach first, then each exclusion
    /// fence in order. For reports; flight code wants [`FenceSet::check_point`].
    pub fn point_breaches(&self, p: LatLon) -> Vec<FenceBreach> {
        let mut all = Vec::new();
        let _ = self.visit_point(p, |breach| {
            all.push(breach);
            ControlFlow::<()>::Continue(())
        });
        all
    }

    /// Every breach along the leg from `a` to `b`, in the same order as
    /// [`FenceSet::point_breaches`].
    pub fn leg_breaches(&self, a: LatLon, b: LatLon) -> Vec<FenceBreach> {
        let mut all = Vec::new();
        let _ = self.visit_leg(a, b, |breach| {
            all.push(breach);
            ControlFlow::<()>::Continue(())
        });
        all
    }

    /// Distance to the nearest fence boundary (any kind), metres; None if no fences.
    pub fn distance_to_boundary_m(&self, p: LatLon) -> Option<f64> {
        if self.prepared.is_empty() {
            return None;
        }
        Some(
            self.prepared
                .iter()
                .map(|f| f.distance_to_boundary_m(p))
                .fold(f64::INFINITY, f64::min),
        )
    }

    /// How far `p` is outside the allowed area, metres; 0 where the fences
    /// allow it. Outside every inclusion fence it is the distance to the
    /// nearest one; inside exclusion fences, the distance out of the
    /// deepest. The failsafes compare it over time (getting further out or
    /// not), so it is the size of the breach, not an exact way back.
    pub fn distance_outside_m(&self, p: LatLon) -> f64 {
        let mut outside = 0.0;
        if self.has_inclusion() && !self.inclusions().any(|(_, f)| f.contains_point(p)) {
            outside = self
                .inclusions()
                .map(|(_, f)| f.distance_to_boundary_m(p))
                .fold(f64::INFINITY, f64::min);
        }
        for (_, f) in self.exclusions() {
            if f.contains_point(p) {
                outside = f64::max(outside, f.distance_to_boundary_m(p));
            }
        }
        outside
    }

    fn lone_inclusion(&self) -> Option<usize> {
        if self.inclusion_count == 1 {
            self.prepared
                .iter()
                .position(|f| f.kind == FenceKind::Inclusion)
        } else {
            None
        }
    }

    fn inclusions(&self) -> impl Iterator<Item = (usize, &PreparedFence)> {
        self.prepared
            .iter()
            .enumerate()
            .filter(|(_, f)| f.kind == FenceKind::Inclusion)
    }

    fn exclusions(&self) -> impl Iterator<Item = (usize, &PreparedFence)> {
        self.prepared
            .iter()
            .enumerate()
            .filter(|(_, f)| f.kind == FenceKind::Exclusion)
    }

    fn visit_point<B>(
        &self,
        p: LatLon,
        mut on_breach: impl FnMut(FenceBreach) -> ControlFlow<B>,
    ) -> ControlFlow<B> {
        if self.has_inclusion() && !self.inclusions().any(|(_, f)| f.contains_point(p)) {
            on_breach(FenceBreach {
                fence_index: self.lone_inclusion(),
                kind: FenceKind::Inclusion,
                breach: BreachKind::OutsideInclusion,
            })?;
        }
        for (i, f) in self.exclusions() {
            if f.contains_point(p) {
                on_breach(FenceBreach {
                    fence_index: Some(i),
                    kind: FenceKind::Exclusion,
                    breach: BreachKind::InsideExclusion,
                })?;
            }
        }
        ControlFlow::Continue(())
    }

    fn visit_leg<B>(
        &self,
        a: LatLon,
        b: LatLon,
        mut on_breach: impl FnMut(FenceBreach) -> ControlFlow<B>,
    ) -> ControlFlow<B> {
        if self.has_inclusion() && !self.inclusions().any(|(_, f)| f.contains_segment(a, b)) {
            let fence_index = self.lone_inclusion().or_else(|| {
                self.inclusions()
                    .find(|(_, f)| f.contains_point(a))
                    .map(|(i, _)| i)
            });
            on_breach(FenceBreach {
                fence_index,
                kind: FenceKind::Inclusion,
                breach: BreachKind::LegLeavesInclusion,
            })?;
        }
        for (i, f) in self.exclusions() {
            if f.touches_segment(a, b) {
                on_breach(FenceBreach {
                    fence_index: Some(i),
                    kind: FenceKind::Exclusion,
                    breach: BreachKind::LegCrossesExclusion,
                })?;
            }
        }
        ControlFlow::Continue(())
    }
}

/// The first pair of edges of the polygon `vertices` that meet although
/// they are not neighbours (or that fold back on each other), as indices of
/// the edges' first vertices; `None` for a simple polygon. Edges are tested
/// in the polygon's local frame. For validation: the cost is up to O(n²).
pub fn polygon_self_intersection(vertices: &[LatLon]) -> Option<(usize, usize)> {
    let fence = Fence {
        kind: FenceKind::Inclusion,
        shape: FenceShape::Polygon {
            vertices: vertices.to_vec(),
        },
    };
    match PreparedFence::new(&fence).shape {
        PreparedShape::Polygon(polygon) => polygon.first_self_intersection(),
        PreparedShape::Circle { .. } | PreparedShape::Empty => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

    /// `p` moved `east_m` east and `north_m` north of `HOME`.
    fn at(east_m: f64, north_m: f64) -> LatLon {
        let frame = LocalFrame::new(HOME);
        LatLon::new(
            HOME.lat_deg + north_m / frame.m_per_deg_lat(),
            HOME.lon_deg + east_m / frame.m_per_deg_lon(),
        )
    }

    fn polygon(kind: FenceKind, corners_m: &[(f64, f64)]) -> Fence {
        Fence {
            kind,
            shape: FenceShape::Polygon {
                vertices: corners_m.iter().map(|&(e, n)| at(e, n)).collect(),
            },
        }
    }

    fn circle(kind: FenceKind, east_m: f64, north_m: f64, radius_m: f64) -> Fence {
        Fence {
            kind,
            shape: FenceShape::Circle {
                center: at(east_m, north_m),
                radius_m,
            },
        }
    }

    fn square_inclusion() -> Fence {
        polygon(
            FenceKind::Inclusion,
            &[
                (-500.0, -500.0),
                (500.0, -500.0),
                (500.0, 500.0),
                (-500.0, 500.0),
            ],
        )
    }

    fn breach(
        fence_index: Option<usize>,
        kind: FenceKind,
        breach: BreachKind,
    ) -> Result<(), FenceBreach> {
        Err(FenceBreach {
            fence_index,
            kind,
            breach,
        })
    }

    #[test]
    fn points_inside_outside_and_on_an_inclusion_boundary() {
        let set = FenceSet::new(&[square_inclusion()]);
        assert_eq!(set.check_point(at(0.0, 0.0)), Ok(()));
        assert_eq!(set.check_point(at(499.0, 499.0)), Ok(()));
        assert_eq!(
            set.check_point(at(501.0, 0.0)),
            breach(Some(0), FenceKind::Inclusion, BreachKind::OutsideInclusion)
        );
        assert_eq!(
            set.check_point(at(0.0, -500.5)),
            breach(Some(0), FenceKind::Inclusion, BreachKind::OutsideInclusion)
        );
        // The vertices themselves and a point on an edge are on the boundary: inside.
        let FenceShape::Polygon { vertices } = &set.fences()[0].shape else {
            unreachable!()
        };
        for v in vertices {
            assert_eq!(set.check_point(*v), Ok(()));
        }
        let mid = LatLon::new(
            vertices[1].lat_deg,
            0.5 * (vertices[0].lon_deg + vertices[1].lon_deg),
        );
        assert_eq!(set.check_point(mid), Ok(()));
    }

    #[test]
    fn no_fences_allow_everything() {
        let set = FenceSet::new(&[]);
        assert!(!set.has_inclusion());
        assert_eq!(set.check_point(at(1e5, 1e5)), Ok(()));
        assert_eq!(set.check_leg(at(-1e5, 0.0), at(1e5, 0.0)), Ok(()));
        assert_eq!(set.distance_to_boundary_m(HOME), None);
    }

    #[test]
    fn only_exclusions_allow_everything_outside_them() {
        let set = FenceSet::new(&[circle(FenceKind::Exclusion, 0.0, 0.0, 50.0)]);
        assert!(!set.has_inclusion());
        assert_eq!(set.check_point(at(3000.0, 0.0)), Ok(()));
        assert_eq!(
            set.check_point(at(49.0, 0.0)),
            breach(Some(0), FenceKind::Exclusion, BreachKind::InsideExclusion)
        );
        assert_eq!(
            set.check_point(at(50.0, 0.0)),
            breach(Some(0), FenceKind::Exclusion, BreachKind::InsideExclusion)
        );
        assert_eq!(set.check_point(at(50.1, 0.0)), Ok(()));
    }

    #[test]
    fn a_leg_with_both_ends_inside_can_still_cut_a_concave_notch() {
        // A U shape: the notch is the open square (-100..100, 0..500].
        let u = polygon(
            FenceKind::Inclusion,
            &[
                (-500.0, -500.0),
                (500.0, -500.0),
                (500.0, 500.0),
                (100.0, 500.0),
                (100.0, 0.0),
                (-100.0, 0.0),
                (-100.0, 500.0),
                (-500.0, 500.0),
            ],
        );
        let set = FenceSet::new(&[u]);
        let (left, right) = (at(-300.0, 300.0), at(300.0, 300.0));
        assert_eq!(set.check_point(left), Ok(()));
        assert_eq!(set.check_point(right), Ok(()));
        assert_eq!(
            set.check_leg(left, right),
            breach(
                Some(0),
                FenceKind::Inclusion,
                BreachKind::LegLeavesInclusion
            )
        );
        assert_eq!(set.check_leg(at(-300.0, -300.0), at(300.0, -300.0)), Ok(()));
        // Along the bottom of the notch: on the boundary all the way, so allowed.
        assert_eq!(set.check_leg(at(-100.0, 0.0), at(100.0, 0.0)), Ok(()));
        // Through the notch's corner vertices, just under the notch: inside.
        assert_eq!(set.check_leg(at(-300.0, -0.5), at(300.0, -0.5)), Ok(()));
        // Along the top edge and across the notch's mouth: no edge is crossed
        // properly, yet the middle of the leg is outside.
        assert_eq!(
            set.check_leg(at(-300.0, 500.0), at(300.0, 500.0)),
            breach(
                Some(0),
                FenceKind::Inclusion,
                BreachKind::LegLeavesInclusion
            )
        );
        assert_eq!(set.check_leg(at(-300.0, 500.0), at(-100.0, 500.0)), Ok(()));
    }

    #[test]
    fn a_leg_through_an_exclusion_is_caught_even_with_both_ends_outside_it() {
        let no_fly = polygon(
            FenceKind::Exclusion,
            &[(-50.0, -50.0), (50.0, -50.0), (50.0, 50.0), (-50.0, 50.0)],
        );
        let set = FenceSet::new(&[square_inclusion(), no_fly]);
        let (west, east) = (at(-200.0, 0.0), at(200.0, 0.0));
        assert_eq!(set.check_point(west), Ok(()));
        assert_eq!(set.check_point(east), Ok(()));
        assert_eq!(
            set.check_leg(west, east),
            breach(
                Some(1),
                FenceKind::Exclusion,
                BreachKind::LegCrossesExclusion
            )
        );
        // Touching the exclusion's corner counts as entering it.
        assert_eq!(
            set.check_leg(at(-100.0, 0.0), at(0.0, 100.0)),
            breach(
                Some(1),
                FenceKind::Exclusion,
                BreachKind::LegCrossesExclusion
            )
        );
        assert_eq!(set.check_leg(at(-200.0, 60.0), at(200.0, 60.0)), Ok(()));
        // A leg that ends inside it.
        assert_eq!(
            set.check_leg(west, HOME),
            breach(
                Some(1),
                FenceKind::Exclusion,
                BreachKind::LegCrossesExclusion
            )
        );
    }

    #[test]
    fn circles_use_metric_distance() {
        let set = FenceSet::new(&[
            circle(FenceKind::Inclusion, 0.0, 0.0, 1000.0),
            circle(FenceKind::Exclusion, 0.0, 300.0, 40.0),
        ]);
        assert_eq!(set.check_point(at(0.0, 999.0)), Ok(()));
        assert_eq!(set.check_point(at(707.0, 707.0)), Ok(()));
        assert_eq!(
            set.check_point(at(710.0, 710.0)),
            breach(Some(0), FenceKind::Inclusion, BreachKind::OutsideInclusion)
        );
        assert_eq!(
            set.check_point(at(0.0, 330.0)),
            breach(Some(1), FenceKind::Exclusion, BreachKind::InsideExclusion)
        );
        // Both ends in the disc: the leg is in it; one end out: it leaves.
        assert_eq!(set.check_leg(at(-900.0, 0.0), at(900.0, 0.0)), Ok(()));
        assert_eq!(
            set.check_leg(at(-900.0, 0.0), at(0.0, 1001.0)),
            breach(
                Some(0),
                FenceKind::Inclusion,
                BreachKind::LegLeavesInclusion
            )
        );
        // Passing 39 m from the exclusion's centre cuts it; 41 m does not.
        assert_eq!(
            set.check_leg(at(-500.0, 339.0), at(500.0, 339.0)),
            breach(
                Some(1),
                FenceKind::Exclusion,
                BreachKind::LegCrossesExclusion
            )
        );
        assert_eq!(set.check_leg(at(-500.0, 341.0), at(500.0, 341.0)), Ok(()));
    }

    #[test]
    fn a_leg_must_stay_in_one_inclusion_fence() {
        let west = polygon(
            FenceKind::Inclusion,
            &[
                (-500.0, -100.0),
                (0.0, -100.0),
                (0.0, 100.0),
                (-500.0, 100.0),
            ],
        );
        let east = polygon(
            FenceKind::Inclusion,
            &[(0.0, -100.0), (500.0, -100.0), (500.0, 100.0), (0.0, 100.0)],
        );
        let set = FenceSet::new(&[west, east]);
        assert_eq!(set.check_point(at(-200.0, 0.0)), Ok(()));
        assert_eq!(set.check_point(at(200.0, 0.0)), Ok(()));
        assert_eq!(set.check_point(at(0.0, 0.0)), Ok(()));
        assert_eq!(
            set.check_point(at(0.0, 300.0)),
            breach(None, FenceKind::Inclusion, BreachKind::OutsideInclusion)
        );
        assert_eq!(set.check_leg(at(-200.0, 0.0), at(-10.0, 0.0)), Ok(()));
        assert_eq!(
            set.check_leg(at(-200.0, 0.0), at(200.0, 0.0)),
            breach(
                Some(0),
                FenceKind::Inclusion,
                BreachKind::LegLeavesInclusion
            )
        );
    }

    #[test]
    fn all_breaches_are_listed_in_order() {
        let a = circle(FenceKind::Exclusion, 0.0, 0.0, 30.0);
        let b = circle(FenceKind::Exclusion, 10.0, 0.0, 30.0);
        let set = FenceSet::new(&[square_inclusion(), a, b]);
        let found: Vec<_> = set
            .leg_breaches(at(-1000.0, 0.0), at(5.0, 0.0))
            .into_iter()
            .map(|b| (b.fence_index, b.breach))
            .collect();
        assert_eq!(
            found,
            [
                (Some(0), BreachKind::LegLeavesInclusion),
                (Some(1), BreachKind::LegCrossesExclusion),
                (Some(2), BreachKind::LegCrossesExclusion)
            ]
        );
        assert_eq!(set.point_breaches(at(5.0, 0.0)).len(), 2);
    }

    #[test]
    fn distance_to_the_nearest_boundary_of_any_kind() {
        let set = FenceSet::new(&[
            square_inclusion(),
            circle(FenceKind::Exclusion, 0.0, 0.0, 40.0),
        ]);
        let d = set.distance_to_boundary_m(at(0.0, 100.0)).unwrap();
        assert!((d - 60.0).abs() < 0.01, "{d}");
        let d = set.distance_to_boundary_m(at(0.0, 450.0)).unwrap();
        assert!((d - 50.0).abs() < 0.01, "{d}");
        let d = set.distance_to_boundary_m(at(0.0, 600.0)).unwrap();
        assert!((d - 100.0).abs() < 0.01, "{d}");
    }

    #[test]
    fn degenerate_fences_contain_nothing_and_do_not_panic() {
        let line = polygon(FenceKind::Exclusion, &[(0.0, 0.0), (10.0, 0.0)]);
        let nan = Fence {
            kind: FenceKind::Exclusion,
            shape: FenceShape::Circle {
                center: HOME,
                radius_m: f64::NAN,
            },
        };
        let set = FenceSet::new(&[line, nan]);
        assert_eq!(set.check_point(HOME), Ok(()));
        assert_eq!(set.check_leg(at(-10.0, 0.0), at(10.0, 0.0)), Ok(()));
    }
}
