//! A fence polygon prepared for fast point and segment queries.
//!
//! The ring is projected once into the fence's local metric frame and its
//! edges are bucketed into horizontal bands, so a query only looks at the
//! edges whose latitude range overlaps its own. A point query then touches a
//! few edges even on a 10 000-vertex polygon, and no query allocates (except
//! the rare leg that grazes more than a handful of vertices).

use super::local::{Xy, closest_on_segment, orient, point_segment_distance};

/// Points closer than this to a fence edge count as on the boundary, in
/// metres. It absorbs the rounding of the projection, nothing more.
pub(crate) const BOUNDARY_TOLERANCE_M: f64 = 1e-3;

/// At most this many band entries per edge on average; keeps the index
/// linear in size even for polygons with long edges.
const MAX_ENTRIES_PER_EDGE: usize = 8;

#[derive(Clone, Debug)]
pub(crate) struct PreparedPolygon {
    /// The ring, closed: `ring[n] == ring[0]`, so edge `i` is `ring[i]..ring[i + 1]`.
    ring: Vec<Xy>,
    min: Xy,
    max: Xy,
    band_height_m: f64,
    /// Edge indices of band `k` are `band_edges[band_start[k]..band_start[k + 1]]`.
    band_start: Vec<u32>,
    band_edges: Vec<u32>,
}

impl PreparedPolygon {
    /// Prepares a ring given without its closing vertex. Fewer than three
    /// vertices make an empty polygon that contains nothing.
    pub(crate) fn new(vertices: &[Xy]) -> PreparedPolygon {
        let mut ring: Vec<Xy> = if vertices.len() >= 3 {
            vertices.to_vec()
        } else {
            Vec::new()
        };
        if let Some(&first) = ring.first() {
            ring.push(first);
        }
        let mut min = Xy::new(f64::INFINITY, f64::INFINITY);
        let mut max = Xy::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for p in &ring {
            min = Xy::new(min.x.min(p.x), min.y.min(p.y));
            max = Xy::new(max.x.max(p.x), max.y.max(p.y));
        }
        let mut polygon = PreparedPolygon {
            ring,
            min,
            max,
            band_height_m: 1.0,
            band_start: vec![0, 0],
            band_edges: Vec::new(),
        };
        polygon.build_bands();
        polygon
    }

    fn edge_count(&self) -> usize {
        self.ring.len().saturating_sub(1)
    }

    fn edge(&self, i: usize) -> (Xy, Xy) {
        (self.ring[i], self.ring[i + 1])
    }

    fn band_count(&self) -> usize {
        self.band_start.len() - 1
    }

    fn band_of(&self, y: f64, bands: usize) -> usize {
        let k = ((y - self.min.y) / self.band_height_m).floor();
        if k.is_nan() || k < 0.0 {
            0
        } else {
            (k as usize).min(bands - 1)
        }
    }

    fn build_bands(&mut self) {
        let edges = self.edge_count();
        let height = self.max.y - self.min.y;
        if edges == 0 || !height.is_finite() || height <= 0.0 {
            self.band_height_m = 1.0;
            self.band_start = vec![0, edges as u32];
            self.band_edges = (0..edges as u32).collect();
            return;
        }
        let mut bands = (edges / 2).clamp(1, 4096);
        loop {
            self.band_height_m = height / bands as f64;
            let entries: usize = (0..edges)
                .map(|i| {
                    let (a, b) = self.edge(i);
                    self.band_of(a.y.max(b.y), bands) - self.band_of(a.y.min(b.y), bands) + 1
                })
                .sum();
            if entries <= MAX_ENTRIES_PER_EDGE * edges || bands == 1 {
                break;
            }
            bands /= 2;
        }
        let mut counts = vec![0u32; bands + 1];
        for i in 0..edges {
            let (a, b) = self.edge(i);
            for k in self.band_of(a.y.min(b.y), bands)..=self.band_of(a.y.max(b.y), bands) {
                counts[k + 1] += 1;
            }
        }
        for k in 0..bands {
            counts[k + 1] += counts[k];
        }
        let mut fill = counts.clone();
        let mut band_edges = vec![0u32; counts[bands] as usize];
        for i in 0..edges {
            let (a, b) = self.edge(i);
            for k in self.band_of(a.y.min(b.y), bands)..=self.band_of(a.y.max(b.y), bands) {
                band_edges[fill[k] as usize] = i as u32;
                fill[k] += 1;
            }
        }
        self.band_start = counts;
        self.band_edges = band_edges;
    }

    fn band(&self, k: usize) -> &[u32] {
        &self.band_edges[self.band_start[k] as usize..self.band_start[k + 1] as usize]
    }

    /// The edges of every band overlapping `lo..=hi`; an edge may come up
    /// more than once.
    fn edges_in_y_range(&self, lo: f64, hi: f64) -> impl Iterator<Item = usize> + '_ {
        let bands = self.band_count();
        let (first, last) = (self.band_of(lo, bands), self.band_of(hi, bands));
        (first..=last).flat_map(move |k| self.band(k).iter().map(|&i| i as usize))
    }

    fn outside_box(&self, lo: Xy, hi: Xy, pad: f64) -> bool {
        hi.x < self.min.x - pad
            || lo.x > self.max.x + pad
            || hi.y < self.min.y - pad
            || lo.y > self.max.y + pad
    }

    /// Inside or within [`BOUNDARY_TOLERANCE_M`] of the boundary.
    pub(crate) fn contains_closed(&self, p: Xy) -> bool {
        let tol = BOUNDARY_TOLERANCE_M;
        if self.edge_count() == 0 || self.outside_box(p, p, tol) {
            return false;
        }
        self.on_boundary(p) || self.crosses_odd(p)
    }

    fn on_boundary(&self, p: Xy) -> bool {
        let tol = BOUNDARY_TOLERANCE_M;
        self.edges_in_y_range(p.y - tol, p.y + tol).any(|i| {
            let (a, b) = self.edge(i);
            a.x.min(b.x) - tol <= p.x
                && p.x <= a.x.max(b.x) + tol
                && a.y.min(b.y) - tol <= p.y
                && p.y <= a.y.max(b.y) + tol
                && point_segment_distance(p, a, b) <= tol
        })
    }

    /// Crossing-number test with a ray towards +x. Every edge the ray can
    /// cross spans `p.y`, so it is listed (once) in `p.y`'s band.
    fn crosses_odd(&self, p: Xy) -> bool {
        let k = self.band_of(p.y, self.band_count());
        let mut inside = false;
        for &i in self.band(k) {
            let (a, b) = self.edge(i as usize);
            if (a.y > p.y) != (b.y > p.y) {
                let x_cross = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
                if p.x < x_cross {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// Whether segment `p q` meets the closed polygon anywhere.
    pub(crate) fn touches_segment(&self, p: Xy, q: Xy) -> bool {
        let tol = BOUNDARY_TOLERANCE_M;
        let lo = Xy::new(p.x.min(q.x), p.y.min(q.y));
        let hi = Xy::new(p.x.max(q.x), p.y.max(q.y));
        if self.edge_count() == 0 || self.outside_box(lo, hi, tol) {
            return false;
        }
        if self.contains_closed(p) {
            return true;
        }
        // With `p` outside, the segment meets the polygon iff it meets the ring.
        self.edges_in_y_range(lo.y - tol, hi.y + tol).any(|i| {
            let (a, b) = self.edge(i);
            boxes_overlap(lo, hi, a, b, tol) && segments_within(p, q, a, b, tol)
        })
    }

    /// Whether the whole segment `p q` lies in the closed polygon.
    ///
    /// A proper crossing of an edge means the segment leaves. Otherwise the
    /// segment can only leave through a vertex it grazes, so it is cut at
    /// every such vertex and the middle of each piece is tested.
    pub(crate) fn contains_segment(&self, p: Xy, q: Xy) -> bool {
        let tol = BOUNDARY_TOLERANCE_M;
        if !self.contains_closed(p) || !self.contains_closed(q) {
            return false;
        }
        let lo = Xy::new(p.x.min(q.x), p.y.min(q.y));
        let hi = Xy::new(p.x.max(q.x), p.y.max(q.y));
        let mut cuts = Cuts::new();
        for i in self.edges_in_y_range(lo.y - tol, hi.y + tol) {
            let (a, b) = self.edge(i);
            if !boxes_overlap(lo, hi, a, b, tol) {
                continue;
            }
            let (t_a, d_a) = closest_on_segment(a, p, q);
            let grazes = d_a <= tol
                || point_segment_distance(b, p, q) <= tol
                || point_segment_distance(p, a, b) <= tol
                || point_segment_distance(q, a, b) <= tol;
            if !grazes && crosses_properly(p, q, a, b) {
                return false;
            }
            if d_a <= tol {
                cuts.push(t_a);
            }
        }
        cuts.pieces_all(|t| {
            self.contains_closed(Xy::new(p.x + t * (q.x - p.x), p.y + t * (q.y - p.y)))
        })
    }

    /// Distance from `p` to the nearest edge, in metres; infinite for an
    /// empty polygon. Bands are scanned outwards from `p`'s latitude until
    /// the next band is farther away than the nearest edge found.
    pub(crate) fn distance_to_boundary_m(&self, p: Xy) -> f64 {
        if self.edge_count() == 0 {
            return f64::INFINITY;
        }
        let bands = self.band_count();
        let start = self.band_of(p.y, bands);
        let gap_to = |k: usize| {
            let lo = self.min.y + k as f64 * self.band_height_m;
            (lo - p.y).max(p.y - (lo + self.band_height_m)).max(0.0)
        };
        let mut best = f64::INFINITY;
        for step in 0..bands {
            let below = start.checked_sub(step);
            let above = Some(start + step).filter(|&k| k < bands && step > 0);
            let nearest_gap = below
                .into_iter()
                .chain(above)
                .map(gap_to)
                .fold(f64::INFINITY, f64::min);
            if step > 0 && nearest_gap > best {
                break;
            }
            for k in below.into_iter().chain(above) {
                for &i in self.band(k) {
                    let (a, b) = self.edge(i as usize);
                    best = best.min(point_segment_distance(p, a, b));
                }
            }
        }
        best
    }

    /// Whether any two non-adjacent edges meet: the polygon is not simple.
    /// Returns the first offending pair of edge indices. O(n²) in the worst
    /// case; meant for validation, not for flight.
    pub(crate) fn first_self_intersection(&self) -> Option<(usize, usize)> {
        let n = self.edge_count();
        for i in 0..n {
            let (a, b) = self.edge(i);
            let lo = Xy::new(a.x.min(b.x), a.y.min(b.y));
            let hi = Xy::new(a.x.max(b.x), a.y.max(b.y));
            for j in self.edges_in_y_range(lo.y, hi.y) {
                if j <= i {
                    continue;
                }
                let adjacent = j == i + 1 || (i == 0 && j == n - 1);
                let (c, d) = self.edge(j);
                if !boxes_overlap(lo, hi, c, d, 0.0) {
                    continue;
                }
                let hit = if adjacent {
                    let (shared, other_i, other_j) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                    // Adjacent edges share a vertex; they only go wrong by folding back on each other.
                    orient(other_i, shared, other_j) == 0.0
                        && (other_j.x - shared.x) * (other_i.x - shared.x)
                            + (other_j.y - shared.y) * (other_i.y - shared.y)
                            > 0.0
                } else {
                    segments_within(a, b, c, d, 0.0)
                };
                if hit {
                    return Some((i, j));
                }
            }
        }
        None
    }
}

fn boxes_overlap(lo: Xy, hi: Xy, a: Xy, b: Xy, pad: f64) -> bool {
    a.x.max(b.x) >= lo.x - pad
        && a.x.min(b.x) <= hi.x + pad
        && a.y.max(b.y) >= lo.y - pad
        && a.y.min(b.y) <= hi.y + pad
}

fn crosses_properly(p: Xy, q: Xy, a: Xy, b: Xy) -> bool {
    let (o1, o2) = (orient(p, q, a), orient(p, q, b));
    let (o3, o4) = (orient(a, b, p), orient(a, b, q));
    ((o1 > 0.0 && o2 < 0.0) || (o1 < 0.0 && o2 > 0.0))
        && ((o3 > 0.0 && o4 < 0.0) || (o3 < 0.0 && o4 > 0.0))
}

/// Whether segments `p q` and `a b` come within `tol` of each other. For
/// segments that do not cross, the closest pair of points always includes an
/// end of one of them.
fn segments_within(p: Xy, q: Xy, a: Xy, b: Xy, tol: f64) -> bool {
    crosses_properly(p, q, a, b)
        || point_segment_distance(a, p, q) <= tol
        || point_segment_distance(b, p, q) <= tol
        || point_segment_distance(p, a, b) <= tol
        || point_segment_distance(q, a, b) <= tol
}

/// Cut parameters along a segment, on the stack for the usual few.
struct Cuts {
    inline: [f64; 16],
    len: usize,
    spill: Vec<f64>,
}

impl Cuts {
    fn new() -> Cuts {
        Cuts {
            inline: [0.0; 16],
            len: 0,
            spill: Vec::new(),
        }
    }

    fn push(&mut self, t: f64) {
        if self.len < self.inline.len() {
            self.inline[self.len] = t;
            self.len += 1;
        } else {
            self.spill.push(t);
        }
    }

    /// Whether `test` holds at the middle of every piece between cuts
    /// (the segment's ends count as cuts).
    fn pieces_all(mut self, mut test: impl FnMut(f64) -> bool) -> bool {
        if self.len == 0 {
            return true;
        }
        let mut all: Vec<f64>;
        let ts: &mut [f64] = if self.spill.is_empty() {
            &mut self.inline[..self.len]
        } else {
            all = self.inline[..self.len].to_vec();
            all.append(&mut self.spill);
            &mut all
        };
        ts.sort_unstable_by(f64::total_cmp);
        let mut previous = 0.0;
        for &t in ts.iter().chain(std::iter::once(&1.0)) {
            if t - previous > 1e-12 && !test(0.5 * (previous + t)) {
                return false;
            }
            previous = previous.max(t);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> PreparedPolygon {
        PreparedPolygon::new(&[
            Xy::new(0.0, 0.0),
            Xy::new(100.0, 0.0),
            Xy::new(100.0, 100.0),
            Xy::new(0.0, 100.0),
        ])
    }

    #[test]
    fn bands_list_every_edge_that_spans_them() {
        let n = 1000;
        let ring: Vec<Xy> = (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                let r = if i % 2 == 0 { 1000.0 } else { 950.0 };
                Xy::new(r * a.cos(), r * a.sin())
            })
            .collect();
        let polygon = PreparedPolygon::new(&ring);
        assert!(polygon.band_count() > 1);
        for y in [-999.0, -500.0, 0.0, 3.3, 700.0, 949.0] {
            let brute = (0..polygon.edge_count()).filter(|&i| {
                let (a, b) = polygon.edge(i);
                (a.y > y) != (b.y > y)
            });
            let band = polygon.band(polygon.band_of(y, polygon.band_count()));
            for i in brute {
                assert!(
                    band.contains(&(i as u32)),
                    "edge {i} missing from the band of y = {y}"
                );
            }
        }
    }

    #[test]
    fn a_graze_along_an_edge_stays_inside_but_a_graze_out_through_a_vertex_does_not() {
        let s = square();
        assert!(s.contains_segment(Xy::new(0.0, 0.0), Xy::new(100.0, 0.0)));
        assert!(s.contains_segment(Xy::new(0.0, 0.0), Xy::new(100.0, 100.0)));
        // A triangle-shaped notch whose tip sits on the segment: the segment
        // grazes the tip from inside and stays inside.
        let notched = PreparedPolygon::new(&[
            Xy::new(0.0, 0.0),
            Xy::new(40.0, 0.0),
            Xy::new(50.0, 50.0),
            Xy::new(60.0, 0.0),
            Xy::new(100.0, 0.0),
            Xy::new(100.0, 100.0),
            Xy::new(0.0, 100.0),
        ]);
        assert!(notched.contains_segment(Xy::new(10.0, 50.0), Xy::new(90.0, 50.0)));
        assert!(!notched.contains_segment(Xy::new(10.0, 40.0), Xy::new(90.0, 40.0)));
    }

    #[test]
    fn banded_distance_matches_a_full_scan() {
        let n = 2000;
        let ring: Vec<Xy> = (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                let r = 1000.0 + 40.0 * ((i * 7919) % 13) as f64 / 13.0;
                Xy::new(r * a.cos(), r * a.sin())
            })
            .collect();
        let polygon = PreparedPolygon::new(&ring);
        for p in [
            Xy::new(0.0, 0.0),
            Xy::new(990.0, 10.0),
            Xy::new(-3000.0, 2500.0),
            Xy::new(10.0, -1100.0),
            Xy::new(0.0, 5000.0),
        ] {
            let full = (0..polygon.edge_count())
                .map(|i| {
                    let (a, b) = polygon.edge(i);
                    point_segment_distance(p, a, b)
                })
                .fold(f64::INFINITY, f64::min);
            assert_eq!(polygon.distance_to_boundary_m(p), full, "{p:?}");
        }
    }

    #[test]
    fn self_intersections_are_found() {
        let bow_tie = PreparedPolygon::new(&[
            Xy::new(0.0, 0.0),
            Xy::new(10.0, 10.0),
            Xy::new(10.0, 0.0),
            Xy::new(0.0, 10.0),
        ]);
        assert!(bow_tie.first_self_intersection().is_some());
        assert_eq!(square().first_self_intersection(), None);
        let folded = PreparedPolygon::new(&[
            Xy::new(0.0, 0.0),
            Xy::new(10.0, 0.0),
            Xy::new(5.0, 0.0),
            Xy::new(5.0, 5.0),
        ]);
        assert!(folded.first_self_intersection().is_some());
    }
}
