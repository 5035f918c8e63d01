//! A road's reference line: a polyline in map coordinates along the direction of travel, and
//! the road frame it defines (docs/design.md, "Frame and units"): arc length `s` along it and
//! the signed lateral offset `d`, growing to the right of the direction of travel. Past its ends
//! the line goes on straight, so that points a little before or after the mapped road still
//! have a position.

/// A polyline with its cumulative arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceLine {
    points: Vec<[f64; 2]>,
    /// Arc length at each point, from 0 at the first.
    s: Vec<f64>,
}

/// A point in the road frame of a [`ReferenceLine`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projected {
    /// Arc length along the line (m); negative before its start.
    pub s: f64,
    /// Lateral offset (m), positive to the right of the direction of travel.
    pub d: f64,
    /// Heading of the line there (rad, map frame).
    pub heading: f64,
}

impl ReferenceLine {
    /// The line through `points` (consecutive duplicates dropped); `None` with fewer than two
    /// distinct points or a non-finite coordinate.
    pub fn new(points: Vec<[f64; 2]>) -> Option<ReferenceLine> {
        if points.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let mut kept: Vec<[f64; 2]> = Vec::with_capacity(points.len());
        for p in points {
            if kept.last().is_none_or(|q| dist(*q, p) > 1e-9) {
                kept.push(p);
            }
        }
        if kept.len() < 2 {
            return None;
        }
        let mut s = Vec::with_capacity(kept.len());
        let mut acc = 0.0;
        s.push(0.0);
        for w in kept.windows(2) {
            acc += dist(w[0], w[1]);
            s.push(acc);
        }
        Some(ReferenceLine { points: kept, s })
    }

    /// The vertices.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Total arc length (m).
    pub fn length(&self) -> f64 {
        self.s[self.s.len() - 1]
    }

    /// The map point at arc length `s` (extended straight past the ends).
    pub fn point_at(&self, s: f64) -> [f64; 2] {
        let i = self.segment_of(s);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let u = (s - self.s[i]) / (self.s[i + 1] - self.s[i]);
        [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])]
    }

    /// The segment whose arc-length span holds `s` (the end segments beyond the ends).
    fn segment_of(&self, s: f64) -> usize {
        let n = self.points.len() - 1;
        self.s[1..n].partition_point(|&x| x <= s).min(n - 1)
    }

    /// `p` in the road frame: the nearest point of the line (the end segments extended).
    pub fn project(&self, p: [f64; 2]) -> Projected {
        let n = self.points.len() - 1;
        let mut best = (f64::INFINITY, 0usize, 0.0f64);
        for i in 0..n {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len2 = dx * dx + dy * dy;
            let mut u = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2;
            // Only the first segment reaches back before the start, only the last beyond the end.
            if i > 0 {
                u = u.max(0.0);
            }
            if i + 1 < n {
                u = u.min(1.0);
            }
            let q = [a[0] + u * dx, a[1] + u * dy];
            let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
            if d2 < best.0 {
                best = (d2, i, u);
            }
        }
        let (_, i, u) = best;
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = self.s[i + 1] - self.s[i];
        let (tx, ty) = ((b[0] - a[0]) / seg, (b[1] - a[1]) / seg);
        let (rx, ry) = (p[0] - a[0], p[1] - a[1]);
        Projected {
            s: self.s[i] + u * seg,
            // Right of the direction (tx, ty) is (ty, -tx) in a y-up map frame.
            d: rx * ty - ry * tx,
            heading: ty.atan2(tx),
        }
    }

    /// The same line resampled every `step` m of arc length (its ends kept).
    pub fn resampled(&self, step: f64) -> ReferenceLine {
        let n = (self.length() / step).ceil().max(1.0) as usize;
        let pts = (0..=n)
            .map(|k| self.point_at(self.length() * k as f64 / n as f64))
            .collect();
        ReferenceLine::new(pts).unwrap_or_else(|| self.clone())
    }

    /// The vertices smoothed by a Gaussian of `sigma` vertices, each end mirrored through itself
    /// (so a straight line and its end points stay where they are).
    pub fn smoothed(&self, sigma: f64) -> ReferenceLine {
        if sigma <= 0.0 {
            return self.clone();
        }
        let reach = (3.0 * sigma).ceil() as isize;
        let kernel: Vec<f64> = (-reach..=reach)
            .map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp())
            .collect();
        let total: f64 = kernel.iter().sum();
        let n = self.points.len() as isize;
        let pts = &self.points;
        // Point reflection about the end vertices, repeated until inside: a straight line with
        // even spacing extends as itself.
        fn at(pts: &[[f64; 2]], i: isize, c: usize) -> f64 {
            let last = pts.len() as isize - 1;
            if i < 0 {
                2.0 * pts[0][c] - at(pts, -i, c)
            } else if i > last {
                2.0 * pts[last as usize][c] - at(pts, 2 * last - i, c)
            } else {
                pts[i as usize][c]
            }
        }
        let at = |i: isize, c: usize| at(pts, i, c);
        let pts = (0..n)
            .map(|i| {
                std::array::from_fn(|c| {
                    kernel
                        .iter()
                        .enumerate()
                        .map(|(j, w)| w * at(i + j as isize - reach, c))
                        .sum::<f64>()
                        / total
                })
            })
            .collect();
        ReferenceLine::new(pts).unwrap_or_else(|| self.clone())
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_by_hand() {
        // Along +x: right of the travel is -y.
        let l = ReferenceLine::new(vec![[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]).unwrap();
        let p = l.project([12.0, -3.0]);
        assert!((p.s - 12.0).abs() < 1e-12 && (p.d - 3.0).abs() < 1e-12);
        assert!(p.heading.abs() < 1e-12);
        // Before the start and past the end the line goes on straight.
        let p = l.project([-5.0, 2.0]);
        assert!((p.s + 5.0).abs() < 1e-12 && (p.d + 2.0).abs() < 1e-12);
        let p = l.project([26.0, 1.0]);
        assert!((p.s - 26.0).abs() < 1e-12 && (p.d + 1.0).abs() < 1e-12);
        // Towards -x (highD's upper carriageway): right of the travel is +y.
        let back = ReferenceLine::new(vec![[20.0, 0.0], [0.0, 0.0]]).unwrap();
        let p = back.project([15.0, 4.0]);
        assert!((p.s - 5.0).abs() < 1e-12 && (p.d - 4.0).abs() < 1e-12);
    }

    #[test]
    fn a_circle_keeps_its_radius() {
        // A quarter circle of radius 200 m, counter-clockwise: its centre lies to the left, so a
        // point at radius 196 m is 4 m left (d = -4) and its arc length is r * angle.
        let r = 200.0;
        let pts = (0..=900)
            .map(|k| {
                let a = std::f64::consts::FRAC_PI_2 * k as f64 / 900.0;
                [r * a.sin(), r - r * a.cos()]
            })
            .collect();
        let l = ReferenceLine::new(pts).unwrap();
        let a: f64 = 0.6;
        let p = l.project([196.0 * a.sin(), r - 196.0 * a.cos()]);
        assert!((p.d + 4.0).abs() < 1e-3, "{p:?}");
        assert!((p.s - r * a).abs() < 1e-2, "{p:?}");
        assert!((p.heading - a).abs() < 1e-2, "{p:?}");
        let q = l.point_at(r * a);
        assert!((q[0] - r * a.sin()).abs() < 1e-3 && (q[1] - (r - r * a.cos())).abs() < 1e-3);
    }

    #[test]
    fn smoothing_keeps_a_straight_line_and_removes_noise() {
        let noisy: Vec<[f64; 2]> = (0..200)
            .map(|k| [k as f64, if k % 2 == 0 { 0.1 } else { -0.1 }])
            .collect();
        // Away from the ends (which stay where they are) the +-0.1 m zigzag is gone.
        let l = ReferenceLine::new(noisy).unwrap().smoothed(8.0);
        let inner = &l.points()[30..170];
        assert!(inner.iter().all(|p| p[1].abs() < 1e-3), "{:?}", &inner[..3]);
        assert!((l.points()[0][1] - 0.1).abs() < 1e-12);
        let straight = ReferenceLine::new(vec![[0.0, 0.0], [3.0, 4.0]]).unwrap();
        let r = straight.resampled(1.0);
        assert_eq!(r.points().len(), 6);
        let s = r.smoothed(2.0);
        for (p, q) in s.points().iter().zip(r.points()) {
            assert!((p[0] - q[0]).abs() < 1e-12 && (p[1] - q[1]).abs() < 1e-12);
        }
    }
}
