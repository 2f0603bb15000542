//! Bird's-eye-view (BEV) rotated boxes and their intersection over union.
//!
//! A [`Box2`] is a rectangle on the ground plane: centre, length along its heading,
//! width across it, heading angle. The intersection of two such rectangles is a
//! convex polygon; [`intersection_area`] computes it exactly by clipping one
//! rectangle against the other's four edges (Sutherland-Hodgman) and measuring the
//! result with the shoelace formula. [`iou`] divides by the union, after a cheap
//! axis-aligned bounding-box reject. [`iou_matrix`] fills an N x M table.
//!
//! Numerics: the boxes are translated so that the first box's centre is the origin
//! before any corner is computed, so boxes far from the origin of the `map` frame
//! (thousands of metres) lose no precision. A box with a zero, negative or
//! non-finite size has area 0, and every IoU with it is 0.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// A rotated rectangle on the ground plane (a 3D box seen from above).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box2 {
    /// Centre `[x, y]` in metres, in the caller's frame (ego or `map`).
    pub center_xy: [f64; 2],
    /// Extent along the heading (the box's own x axis), metres.
    pub length: f64,
    /// Extent across the heading (the box's own y axis), metres.
    pub width: f64,
    /// Heading in radians, counter-clockwise from the frame's x axis.
    pub yaw: f64,
}

/// An axis-aligned bounding box `[min, max]` in the frame of the boxes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest `[x, y]`.
    pub min: [f64; 2],
    /// Largest `[x, y]`.
    pub max: [f64; 2],
}

impl Aabb {
    /// Whether the two boxes share any point with positive area around it
    /// (touching edges do not count as overlap).
    pub fn overlaps(&self, other: &Aabb) -> bool {
        self.min[0] < other.max[0]
            && other.min[0] < self.max[0]
            && self.min[1] < other.max[1]
            && other.min[1] < self.max[1]
    }
}

impl Box2 {
    /// A box from its centre, length, width and heading.
    pub fn new(center_xy: [f64; 2], length: f64, width: f64, yaw: f64) -> Self {
        Self {
            center_xy,
            length,
            width,
            yaw,
        }
    }

    /// Whether the box has a positive, finite area and a finite pose.
    pub fn is_proper(&self) -> bool {
        self.length.is_finite()
            && self.width.is_finite()
            && self.length > 0.0
            && self.width > 0.0
            && self.yaw.is_finite()
            && self.center_xy.iter().all(|v| v.is_finite())
    }

    /// Area in square metres (0 for a box that is not [proper](Self::is_proper)).
    pub fn area(&self) -> f64 {
        if self.is_proper() {
            self.length * self.width
        } else {
            0.0
        }
    }

    /// The four corners, counter-clockwise, starting at the front-right corner
    /// (`+length/2, -width/2` in the box's own frame).
    pub fn corners(&self) -> [[f64; 2]; 4] {
        self.corners_relative_to([0.0, 0.0])
    }

    /// The corners as [`corners`](Self::corners) gives them, minus `origin`.
    fn corners_relative_to(&self, origin: [f64; 2]) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw.sin_cos();
        let hl = 0.5 * self.length;
        let hw = 0.5 * self.width;
        let cx = self.center_xy[0] - origin[0];
        let cy = self.center_xy[1] - origin[1];
        // Box-frame corners, counter-clockwise.
        let local = [[hl, -hw], [hl, hw], [-hl, hw], [-hl, -hw]];
        local.map(|[u, v]| [cx + c * u - s * v, cy + s * u + c * v])
    }

    /// The smallest axis-aligned box that contains this one.
    pub fn aabb(&self) -> Aabb {
        let (s, c) = self.yaw.sin_cos();
        let hx = 0.5 * (c.abs() * self.length + s.abs() * self.width);
        let hy = 0.5 * (s.abs() * self.length + c.abs() * self.width);
        Aabb {
            min: [self.center_xy[0] - hx, self.center_xy[1] - hy],
            max: [self.center_xy[0] + hx, self.center_xy[1] + hy],
        }
    }

    /// Whether the point lies inside the box or on its boundary.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let dx = p[0] - self.center_xy[0];
        let dy = p[1] - self.center_xy[1];
        let u = c * dx + s * dy;
        let v = -s * dx + c * dy;
        u.abs() <= 0.5 * self.length && v.abs() <= 0.5 * self.width
    }
}

/// Capacity of the clipping buffers. Clipping a convex polygon by one half-plane adds
/// at most one vertex (4 -> 8 over four edges); the margin covers rounding noise.
const MAX_VERTICES: usize = 64;

/// A small polygon on the stack (no allocation in the IoU hot path).
#[derive(Clone, Copy)]
struct Poly {
    pts: [[f64; 2]; MAX_VERTICES],
    n: usize,
}

impl Poly {
    fn empty() -> Self {
        Self {
            pts: [[0.0; 2]; MAX_VERTICES],
            n: 0,
        }
    }

    fn from_slice(points: &[[f64; 2]]) -> Self {
        let mut p = Self::empty();
        for &q in points.iter().take(MAX_VERTICES) {
            p.push(q);
        }
        p
    }

    fn push(&mut self, q: [f64; 2]) {
        if self.n < MAX_VERTICES {
            self.pts[self.n] = q;
            self.n += 1;
        }
    }

    fn as_slice(&self) -> &[[f64; 2]] {
        &self.pts[..self.n]
    }
}

/// `(b - a) x (p - a)`: positive when `p` lies left of the directed line `a -> b`.
fn side(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Sutherland-Hodgman: clip `subject` by the convex, counter-clockwise `clip`.
fn clip_into(subject: &Poly, clip: &[[f64; 2]]) -> Poly {
    let mut current = *subject;
    for k in 0..clip.len() {
        if current.n == 0 {
            break;
        }
        let a = clip[k];
        let b = clip[(k + 1) % clip.len()];
        let mut next = Poly::empty();
        let pts = current.as_slice();
        for i in 0..pts.len() {
            let p = pts[i];
            let q = pts[(i + 1) % pts.len()];
            let dp = side(a, b, p);
            let dq = side(a, b, q);
            let p_in = dp >= 0.0;
            let q_in = dq >= 0.0;
            if p_in != q_in {
                // The signs differ, so dp - dq is not zero.
                let t = dp / (dp - dq);
                next.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
            if q_in {
                next.push(q);
            }
        }
        current = next;
    }
    current
}

/// Clip the polygon `subject` by the convex polygon `clip` (both given
/// counter-clockwise) with Sutherland-Hodgman, returning the intersection polygon
/// (counter-clockwise, possibly with repeated vertices; empty when disjoint).
pub fn clip_convex(subject: &[[f64; 2]], clip: &[[f64; 2]]) -> Vec<[f64; 2]> {
    clip_into(&Poly::from_slice(subject), clip)
        .as_slice()
        .to_vec()
}

/// Area of a simple polygon by the shoelace formula (absolute value, so either
/// orientation works).
pub fn polygon_area(poly: &[[f64; 2]]) -> f64 {
    if poly.len() < 3 {
        return 0.0;
    }
    let mut twice = 0.0;
    for i in 0..poly.len() {
        let p = poly[i];
        let q = poly[(i + 1) % poly.len()];
        twice += p[0] * q[1] - q[0] * p[1];
    }
    0.5 * twice.abs()
}

/// Area of the intersection of two rotated boxes, square metres.
pub fn intersection_area(a: &Box2, b: &Box2) -> f64 {
    if !a.is_proper() || !b.is_proper() || !a.aabb().overlaps(&b.aabb()) {
        return 0.0;
    }
    let origin = a.center_xy;
    let pa = a.corners_relative_to(origin);
    let pb = b.corners_relative_to(origin);
    let inter = clip_into(&Poly::from_slice(&pa), &pb);
    // Clipping can only shrink a box; the clamp guards against rounding noise.
    polygon_area(inter.as_slice()).min(a.area()).min(b.area())
}

/// Intersection over union of two rotated boxes in the BEV plane, in `[0, 1]`.
///
/// ```
/// use v2xpnp_eval::iou::{iou, Box2};
/// let a = Box2::new([0.0, 0.0], 2.0, 2.0, 0.0);
/// let b = Box2::new([1.0, 0.0], 2.0, 2.0, 0.0);
/// // Overlap 1 x 2 = 2, union 4 + 4 - 2 = 6.
/// assert!((iou(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
/// ```
pub fn iou(a: &Box2, b: &Box2) -> f64 {
    let inter = intersection_area(a, b);
    if inter <= 0.0 {
        return 0.0;
    }
    let union = a.area() + b.area() - inter;
    if union <= 0.0 {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

/// IoU of every box in `a` (rows) with every box in `b` (columns): `N x M`.
pub fn iou_matrix(a: &[Box2], b: &[Box2]) -> DMatrix<f64> {
    let bb: Vec<Aabb> = b.iter().map(Box2::aabb).collect();
    DMatrix::from_fn(a.len(), b.len(), |i, j| {
        // The AABB reject inside `iou` would recompute both boxes; reuse them here.
        if a[i].aabb().overlaps(&bb[j]) {
            iou(&a[i], &b[j])
        } else {
            0.0
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    use v2xpnp_sim::rng::{unit_f64, SplitMix64};

    const EPS: f64 = 1e-12;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    /// The sim's SplitMix64 from a seed, for the random tests.
    struct Rng(SplitMix64);
    impl Rng {
        fn new(seed: u64) -> Self {
            Self(SplitMix64::new(seed))
        }
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * unit_f64(self.0.next_u64())
        }
        /// Two boxes near each other, so that most pairs overlap.
        fn box_pair(&mut self) -> (Box2, Box2) {
            let a = Box2::new(
                [self.uniform(-3.0, 3.0), self.uniform(-3.0, 3.0)],
                self.uniform(0.3, 8.0),
                self.uniform(0.3, 4.0),
                self.uniform(-PI, PI),
            );
            let b = Box2::new(
                [
                    a.center_xy[0] + self.uniform(-4.0, 4.0),
                    a.center_xy[1] + self.uniform(-4.0, 4.0),
                ],
                self.uniform(0.3, 8.0),
                self.uniform(0.3, 4.0),
                self.uniform(-PI, PI),
            );
            (a, b)
        }
    }

    /// Independent check 1: midpoint-rule rasterisation on a fine grid over the
    /// union of both AABBs, with the point-in-box test of `Box2::contains` (which
    /// shares no code with the clipping path).
    fn grid_iou(a: &Box2, b: &Box2, cells: usize) -> f64 {
        let (ba, bb) = (a.aabb(), b.aabb());
        let x0 = ba.min[0].min(bb.min[0]);
        let y0 = ba.min[1].min(bb.min[1]);
        let x1 = ba.max[0].max(bb.max[0]);
        let y1 = ba.max[1].max(bb.max[1]);
        let (hx, hy) = ((x1 - x0) / cells as f64, (y1 - y0) / cells as f64);
        let (mut both, mut either) = (0usize, 0usize);
        for i in 0..cells {
            let x = x0 + (i as f64 + 0.5) * hx;
            for j in 0..cells {
                let y = y0 + (j as f64 + 0.5) * hy;
                let (ia, ib) = (a.contains([x, y]), b.contains([x, y]));
                both += usize::from(ia && ib);
                either += usize::from(ia || ib);
            }
        }
        if either == 0 {
            0.0
        } else {
            both as f64 / either as f64
        }
    }

    /// Independent check 2: exact intersection by vertex enumeration (the approach
    /// of OpenPCDet/mmcv rotated IoU kernels): the corners of each box inside the
    /// other plus every edge-edge crossing, sorted by angle around their mean,
    /// then the shoelace area. No Sutherland-Hodgman involved.
    fn enumerated_intersection(a: &Box2, b: &Box2) -> f64 {
        let ca = a.corners();
        let cb = b.corners();
        let mut pts: Vec<[f64; 2]> = Vec::new();
        let inside = |bx: &Box2, p: [f64; 2]| {
            // A slightly grown box, so corners on the other's boundary count.
            let g = Box2::new(bx.center_xy, bx.length + 1e-9, bx.width + 1e-9, bx.yaw);
            g.contains(p)
        };
        pts.extend(ca.iter().copied().filter(|&p| inside(b, p)));
        pts.extend(cb.iter().copied().filter(|&p| inside(a, p)));
        for i in 0..4 {
            let (p, p2) = (ca[i], ca[(i + 1) % 4]);
            for j in 0..4 {
                let (q, q2) = (cb[j], cb[(j + 1) % 4]);
                let r = [p2[0] - p[0], p2[1] - p[1]];
                let s = [q2[0] - q[0], q2[1] - q[1]];
                let den = r[0] * s[1] - r[1] * s[0];
                if den.abs() < 1e-15 {
                    continue;
                }
                let qp = [q[0] - p[0], q[1] - p[1]];
                let t = (qp[0] * s[1] - qp[1] * s[0]) / den;
                let u = (qp[0] * r[1] - qp[1] * r[0]) / den;
                if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
                    pts.push([p[0] + t * r[0], p[1] + t * r[1]]);
                }
            }
        }
        if pts.len() < 3 {
            return 0.0;
        }
        let n = pts.len() as f64;
        let mx = pts.iter().map(|p| p[0]).sum::<f64>() / n;
        let my = pts.iter().map(|p| p[1]).sum::<f64>() / n;
        pts.sort_by(|p, q| {
            let ap = (p[1] - my).atan2(p[0] - mx);
            let aq = (q[1] - my).atan2(q[0] - mx);
            ap.total_cmp(&aq)
        });
        polygon_area(&pts)
    }

    fn enumerated_iou(a: &Box2, b: &Box2) -> f64 {
        let inter = enumerated_intersection(a, b);
        inter / (a.area() + b.area() - inter)
    }

    #[test]
    fn identical_boxes_have_iou_one() {
        let a = Box2::new([3.0, -2.0], 4.5, 1.8, 0.7);
        assert!(close(iou(&a, &a), 1.0, EPS));
    }

    #[test]
    fn disjoint_and_touching_boxes_have_iou_zero() {
        let a = Box2::new([0.0, 0.0], 2.0, 2.0, 0.0);
        let far = Box2::new([10.0, 0.0], 2.0, 2.0, 0.3);
        assert_eq!(iou(&a, &far), 0.0);
        // Sharing the edge x = 1 only: zero area.
        let touching = Box2::new([2.0, 0.0], 2.0, 2.0, 0.0);
        assert_eq!(iou(&a, &touching), 0.0);
        // AABBs overlap but the rotated boxes do not: a diamond off a square's corner.
        let diamond = Box2::new([2.2, 2.2], 2.0, 2.0, FRAC_PI_4);
        assert!(a.aabb().overlaps(&diamond.aabb()));
        assert!(close(iou(&a, &diamond), 0.0, EPS));
    }

    #[test]
    fn square_rotated_90_degrees_is_the_same_square() {
        let a = Box2::new([1.0, 1.0], 2.0, 2.0, 0.0);
        let b = Box2::new([1.0, 1.0], 2.0, 2.0, FRAC_PI_2);
        assert!(close(iou(&a, &b), 1.0, 1e-12));
    }

    #[test]
    fn rectangle_rotated_90_degrees_gives_one_third() {
        // 2 x 1 and 1 x 2 about the same centre: overlap is the 1 x 1 square,
        // union 2 + 2 - 1 = 3, IoU = 1/3.
        let a = Box2::new([0.0, 0.0], 2.0, 1.0, 0.0);
        let b = Box2::new([0.0, 0.0], 2.0, 1.0, FRAC_PI_2);
        assert!(close(intersection_area(&a, &b), 1.0, 1e-12));
        assert!(close(iou(&a, &b), 1.0 / 3.0, 1e-12));
    }

    #[test]
    fn square_rotated_45_degrees_gives_one_over_sqrt_two() {
        // Side 2 and its 45-degree turn meet in a regular octagon of inradius 1:
        // area 8 tan(pi/8) = 8 (sqrt2 - 1). Union 8 - 8 (sqrt2 - 1), so
        // IoU = (sqrt2 - 1) / (2 - sqrt2) = 1 / sqrt2.
        let a = Box2::new([0.0, 0.0], 2.0, 2.0, 0.0);
        let b = Box2::new([0.0, 0.0], 2.0, 2.0, FRAC_PI_4);
        let octagon = 8.0 * (2f64.sqrt() - 1.0);
        assert!(close(intersection_area(&a, &b), octagon, 1e-12));
        assert!(close(iou(&a, &b), 1.0 / 2f64.sqrt(), 1e-12));
    }

    #[test]
    fn half_overlapping_aligned_boxes_give_one_third() {
        // 2 x 2 boxes shifted by 1 along x: overlap 1 x 2 = 2, union 6.
        let a = Box2::new([0.0, 0.0], 2.0, 2.0, 0.0);
        let b = Box2::new([1.0, 0.0], 2.0, 2.0, 0.0);
        assert!(close(iou(&a, &b), 1.0 / 3.0, EPS));
        // The same pair turned together by any angle keeps its IoU.
        let (s, c) = 0.9f64.sin_cos();
        let a2 = Box2::new([0.0, 0.0], 2.0, 2.0, 0.9);
        let b2 = Box2::new([c, s], 2.0, 2.0, 0.9);
        assert!(close(iou(&a2, &b2), 1.0 / 3.0, 1e-12));
    }

    #[test]
    fn box_inside_another_gives_area_ratio() {
        // 1 x 1 inside 4 x 4 (turned, still inside): IoU = 1 / 16.
        let big = Box2::new([0.0, 0.0], 4.0, 4.0, 0.0);
        let small = Box2::new([0.5, -0.5], 1.0, 1.0, 0.6);
        assert!(close(intersection_area(&big, &small), 1.0, 1e-12));
        assert!(close(iou(&big, &small), 1.0 / 16.0, 1e-12));
    }

    #[test]
    fn degenerate_boxes_have_iou_zero() {
        let a = Box2::new([0.0, 0.0], 2.0, 2.0, 0.0);
        for bad in [
            Box2::new([0.0, 0.0], 0.0, 2.0, 0.0),
            Box2::new([0.0, 0.0], 2.0, -1.0, 0.0),
            Box2::new([f64::NAN, 0.0], 2.0, 2.0, 0.0),
            Box2::new([0.0, 0.0], f64::INFINITY, 2.0, 0.0),
        ] {
            assert_eq!(iou(&a, &bad), 0.0);
            assert_eq!(iou(&bad, &a), 0.0);
        }
    }

    #[test]
    fn far_from_origin_loses_no_precision() {
        // Map-frame coordinates of order 1e5 m: still exactly 1/3.
        let a = Box2::new([123_456.0, -98_765.0], 2.0, 2.0, 0.0);
        let b = Box2::new([123_457.0, -98_765.0], 2.0, 2.0, 0.0);
        assert!(close(iou(&a, &b), 1.0 / 3.0, 1e-9));
    }

    #[test]
    fn aabb_contains_every_corner() {
        let b = Box2::new([1.0, 2.0], 4.0, 1.5, 0.4);
        let bb = b.aabb();
        for c in b.corners() {
            assert!(c[0] >= bb.min[0] - EPS && c[0] <= bb.max[0] + EPS);
            assert!(c[1] >= bb.min[1] - EPS && c[1] <= bb.max[1] + EPS);
        }
        // And is tight: some corner touches each side.
        let xs: Vec<f64> = b.corners().iter().map(|c| c[0]).collect();
        assert!(xs.iter().any(|&x| close(x, bb.min[0], 1e-12)));
        assert!(xs.iter().any(|&x| close(x, bb.max[0], 1e-12)));
    }

    #[test]
    fn corners_are_counter_clockwise() {
        let b = Box2::new([0.0, 0.0], 4.0, 2.0, 1.1);
        let c = b.corners();
        let mut twice = 0.0;
        for i in 0..4 {
            let (p, q) = (c[i], c[(i + 1) % 4]);
            twice += p[0] * q[1] - q[0] * p[1];
        }
        assert!(
            close(0.5 * twice, 8.0, 1e-12),
            "signed area {}",
            0.5 * twice
        );
    }

    #[test]
    fn clip_convex_of_squares_is_their_overlap() {
        let a = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
        let b = [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 3.0]];
        let inter = clip_convex(&a, &b);
        assert!(close(polygon_area(&inter), 1.0, EPS));
        let far = [[5.0, 5.0], [6.0, 5.0], [6.0, 6.0], [5.0, 6.0]];
        assert!(clip_convex(&a, &far).is_empty());
    }

    #[test]
    fn random_boxes_match_grid_rasterisation() {
        // 300 seeded pairs, 500 x 500 midpoint grid. The grid's IoU error is of
        // order (perimeter x cell) / area; the largest seen is 3e-4, the
        // tolerance 2e-3.
        let mut rng = Rng::new(0x5EED_0001);
        let mut overlapping = 0;
        for k in 0..300 {
            let (a, b) = rng.box_pair();
            let exact = iou(&a, &b);
            let grid = grid_iou(&a, &b, 500);
            overlapping += usize::from(exact > 0.0);
            assert!(
                close(exact, grid, 2e-3),
                "pair {k}: exact {exact} grid {grid} a={a:?} b={b:?}"
            );
        }
        assert!(
            overlapping > 150,
            "too few overlapping pairs: {overlapping}"
        );
    }

    #[test]
    fn random_boxes_match_vertex_enumeration() {
        // 5000 seeded pairs against an exact, differently built polygon.
        let mut rng = Rng::new(0x5EED_0002);
        for k in 0..5000 {
            let (a, b) = rng.box_pair();
            let exact = iou(&a, &b);
            let other = enumerated_iou(&a, &b);
            assert!(
                close(exact, other, 1e-9),
                "pair {k}: clip {exact} enumerated {other} a={a:?} b={b:?}"
            );
        }
    }

    #[test]
    fn iou_matrix_has_the_right_shape_and_entries() {
        let a = [
            Box2::new([0.0, 0.0], 2.0, 2.0, 0.0),
            Box2::new([1.0, 0.0], 2.0, 2.0, 0.0),
        ];
        let b = [
            Box2::new([0.0, 0.0], 2.0, 2.0, 0.0),
            Box2::new([50.0, 0.0], 2.0, 2.0, 0.0),
            Box2::new([0.0, 0.0], 2.0, 1.0, FRAC_PI_2),
        ];
        let m = iou_matrix(&a, &b);
        assert_eq!(m.shape(), (2, 3));
        for i in 0..2 {
            for j in 0..3 {
                assert!(close(m[(i, j)], iou(&a[i], &b[j]), EPS));
            }
        }
        assert!(close(m[(0, 0)], 1.0, EPS));
        assert!(close(m[(1, 0)], 1.0 / 3.0, EPS));
        assert_eq!(m[(0, 1)], 0.0);
        assert_eq!(iou_matrix(&[], &b).shape(), (0, 3));
    }

    fn arb_box() -> impl Strategy<Value = Box2> {
        (
            -10.0..10.0f64,
            -10.0..10.0f64,
            0.1..10.0f64,
            0.1..5.0f64,
            -PI..PI,
        )
            .prop_map(|(x, y, l, w, yaw)| Box2::new([x, y], l, w, yaw))
    }

    proptest! {
        #[test]
        fn iou_is_symmetric_and_bounded(a in arb_box(), b in arb_box()) {
            let ab = iou(&a, &b);
            let ba = iou(&b, &a);
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((ab - ba).abs() < 1e-9, "{} vs {}", ab, ba);
            let inter = intersection_area(&a, &b);
            prop_assert!(inter <= a.area().min(b.area()) + 1e-9);
        }

        #[test]
        fn iou_with_itself_is_one(a in arb_box()) {
            prop_assert!((iou(&a, &a) - 1.0).abs() < 1e-9);
        }

        #[test]
        fn iou_is_invariant_under_rigid_motion(
            a in arb_box(), b in arb_box(), tx in -100.0..100.0f64,
            ty in -100.0..100.0f64, th in -PI..PI,
        ) {
            let (s, c) = th.sin_cos();
            let mv = |bx: &Box2| Box2::new(
                [c * bx.center_xy[0] - s * bx.center_xy[1] + tx,
                 s * bx.center_xy[0] + c * bx.center_xy[1] + ty],
                bx.length, bx.width, bx.yaw + th,
            );
            prop_assert!((iou(&a, &b) - iou(&mv(&a), &mv(&b))).abs() < 1e-9);
        }
    }
}
