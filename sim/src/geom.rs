//! Small 2D geometry helpers (map frame, metres, radians).

pub(crate) type V2 = [f64; 2];

#[inline]
pub(crate) fn add(a: V2, b: V2) -> V2 {
    [a[0] + b[0], a[1] + b[1]]
}
#[inline]
pub(crate) fn sub(a: V2, b: V2) -> V2 {
    [a[0] - b[0], a[1] - b[1]]
}
#[inline]
pub(crate) fn scale(a: V2, k: f64) -> V2 {
    [a[0] * k, a[1] * k]
}
#[inline]
pub(crate) fn dot(a: V2, b: V2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
#[inline]
pub(crate) fn norm(a: V2) -> f64 {
    a[0].hypot(a[1])
}
#[inline]
pub(crate) fn dist(a: V2, b: V2) -> f64 {
    norm(sub(a, b))
}
/// Unit vector (or +x for a zero vector).
#[inline]
pub(crate) fn normalize(a: V2) -> V2 {
    let n = norm(a);
    if n > 1e-12 {
        scale(a, 1.0 / n)
    } else {
        [1.0, 0.0]
    }
}
/// The left normal (rotation by +90 degrees).
#[inline]
pub(crate) fn rot90(a: V2) -> V2 {
    [-a[1], a[0]]
}
#[inline]
pub(crate) fn from_angle(a: f64) -> V2 {
    [a.cos(), a.sin()]
}
#[inline]
pub(crate) fn angle_of(a: V2) -> f64 {
    a[1].atan2(a[0])
}
/// Wraps an angle to (-pi, pi] (the one definition, in the shared vocabulary).
pub(crate) use v2xpnp_vocab::wrap_angle;

/// A polyline parametrized by arc length.
#[derive(Clone, Debug)]
pub(crate) struct Path2 {
    pts: Vec<V2>,
    cum: Vec<f64>,
}

impl Path2 {
    /// Builds a path, dropping repeated points. Needs two distinct points to be useful.
    pub(crate) fn new(points: Vec<V2>) -> Self {
        let mut pts: Vec<V2> = Vec::with_capacity(points.len());
        for p in points {
            if pts.last().is_none_or(|q| dist(*q, p) > 1e-6) {
                pts.push(p);
            }
        }
        if pts.len() == 1 {
            let p = pts[0];
            pts.push([p[0] + 1e-3, p[1]]);
        }
        let mut cum = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        for (i, p) in pts.iter().enumerate() {
            if i > 0 {
                acc += dist(pts[i - 1], *p);
            }
            cum.push(acc);
        }
        Self { pts, cum }
    }

    pub(crate) fn length(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    pub(crate) fn start(&self) -> V2 {
        self.pts[0]
    }

    pub(crate) fn end(&self) -> V2 {
        self.pts[self.pts.len() - 1]
    }

    fn segment(&self, s: f64) -> usize {
        let n = self.pts.len();
        if n < 2 {
            return 0;
        }
        match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        }
    }

    /// The point at arc length `s`; beyond the ends it extrapolates along the end segments.
    pub(crate) fn point_at(&self, s: f64) -> V2 {
        let i = self.segment(s);
        let a = self.pts[i];
        let b = self.pts[i + 1];
        let l = self.cum[i + 1] - self.cum[i];
        let f = if l > 1e-12 {
            (s - self.cum[i]) / l
        } else {
            0.0
        };
        add(a, scale(sub(b, a), f))
    }

    /// Unit tangent of the segment at arc length `s`.
    pub(crate) fn tangent_at(&self, s: f64) -> V2 {
        let i = self.segment(s);
        normalize(sub(self.pts[i + 1], self.pts[i]))
    }

    /// Points every `step` metres, ends included.
    pub(crate) fn resample(&self, step: f64) -> Vec<V2> {
        let len = self.length();
        let n = ((len / step).ceil() as usize).max(1);
        (0..=n)
            .map(|k| self.point_at(len * k as f64 / n as f64))
            .collect()
    }

    /// The same path driven the other way.
    pub(crate) fn reversed(&self) -> Path2 {
        let mut p = self.pts.clone();
        p.reverse();
        Path2::new(p)
    }

    /// Smallest distance between the two paths, sampled every `step` metres.
    pub(crate) fn min_distance(&self, other: &Path2, step: f64) -> f64 {
        let a = self.resample(step);
        let b = other.resample(step);
        let mut best = f64::INFINITY;
        for p in &a {
            for q in &b {
                best = best.min(dist(*p, *q));
            }
        }
        best
    }

    /// Smallest radius of curvature, from points every `step` metres (inf for straight).
    pub(crate) fn min_radius(&self, step: f64) -> f64 {
        let p = self.resample(step);
        let mut best = f64::INFINITY;
        for w in p.windows(3) {
            let a = angle_of(sub(w[1], w[0]));
            let b = angle_of(sub(w[2], w[1]));
            let turn = wrap_angle(b - a).abs();
            let ds = 0.5 * (dist(w[0], w[1]) + dist(w[1], w[2]));
            if turn > 1e-9 {
                best = best.min(ds / turn);
            }
        }
        best
    }
}

/// Cubic Bezier from `p0` leaving along `t0` to `p1` arriving along `t1`; the control
/// points sit `k_frac * |p1 - p0|` along the tangents. 0.39 approximates a quarter circle.
pub(crate) fn hermite(p0: V2, t0: V2, p1: V2, t1: V2, k_frac: f64) -> Vec<V2> {
    let k = k_frac * dist(p0, p1);
    let c0 = add(p0, scale(t0, k));
    let c1 = sub(p1, scale(t1, k));
    let n = 64;
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let u = 1.0 - t;
            let b0 = u * u * u;
            let b1 = 3.0 * u * u * t;
            let b2 = 3.0 * u * t * t;
            let b3 = t * t * t;
            [
                b0 * p0[0] + b1 * c0[0] + b2 * c1[0] + b3 * p1[0],
                b0 * p0[1] + b1 * c0[1] + b2 * c1[1] + b3 * p1[1],
            ]
        })
        .collect()
}

/// Circular arc around `center` from angle `a0` to `a1` (counter-clockwise when a1 > a0).
pub(crate) fn arc(center: V2, radius: f64, a0: f64, a1: f64, step: f64) -> Vec<V2> {
    let n = (((a1 - a0).abs() * radius / step).ceil() as usize).max(2);
    (0..=n)
        .map(|i| {
            let a = a0 + (a1 - a0) * i as f64 / n as f64;
            add(center, scale(from_angle(a), radius))
        })
        .collect()
}

/// An oriented rectangle in the ground plane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Obb2 {
    pub center: V2,
    /// Half length (along yaw) and half width.
    pub half: V2,
    pub yaw: f64,
}

impl Obb2 {
    pub(crate) fn corners(&self) -> [V2; 4] {
        let u = from_angle(self.yaw);
        let v = rot90(u);
        let a = scale(u, self.half[0]);
        let b = scale(v, self.half[1]);
        [
            add(self.center, add(a, b)),
            add(self.center, sub(a, b)),
            sub(self.center, add(a, b)),
            sub(self.center, sub(a, b)),
        ]
    }

    /// Separating-axis test.
    pub(crate) fn overlaps(&self, other: &Obb2) -> bool {
        let ca = self.corners();
        let cb = other.corners();
        for axis in [
            from_angle(self.yaw),
            rot90(from_angle(self.yaw)),
            from_angle(other.yaw),
            rot90(from_angle(other.yaw)),
        ] {
            let (mut a0, mut a1) = (f64::INFINITY, f64::NEG_INFINITY);
            let (mut b0, mut b1) = (f64::INFINITY, f64::NEG_INFINITY);
            for p in &ca {
                let d = dot(*p, axis);
                a0 = a0.min(d);
                a1 = a1.max(d);
            }
            for p in &cb {
                let d = dot(*p, axis);
                b0 = b0.min(d);
                b1 = b1.max(d);
            }
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;

    #[test]
    fn path_arc_length_and_interpolation() {
        let p = Path2::new(vec![[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]);
        assert!((p.length() - 7.0).abs() < 1e-12);
        let q = p.point_at(5.0);
        assert!((q[0] - 3.0).abs() < 1e-12 && (q[1] - 2.0).abs() < 1e-12);
        let e = p.point_at(8.0);
        assert!((e[1] - 5.0).abs() < 1e-12, "extrapolates");
        assert!(p.min_radius(0.5) < 1.0);
    }

    #[test]
    fn quarter_circle_bezier_is_close_to_a_circle() {
        let pts = hermite([10.0, 0.0], [0.0, 1.0], [0.0, 10.0], [-1.0, 0.0], 0.39);
        for q in pts {
            assert!((norm(q) - 10.0).abs() < 0.1, "{q:?}");
        }
    }

    #[test]
    fn obb_overlap() {
        let a = Obb2 {
            center: [0.0, 0.0],
            half: [2.0, 1.0],
            yaw: 0.0,
        };
        let b = Obb2 {
            center: [3.5, 0.0],
            half: [2.0, 1.0],
            yaw: 0.3,
        };
        let c = Obb2 {
            center: [0.0, 2.5],
            half: [2.0, 1.0],
            yaw: 0.0,
        };
        assert!(a.overlaps(&b));
        assert!(!a.overlaps(&c));
    }
}
