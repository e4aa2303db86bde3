//! Robust ellipse fitting: RANSAC over five-point conics (spread around the contour) to
//! reject glints, lid and lash edges, then a Levenberg–Marquardt fit of the geometric
//! ellipse to the inliers with Tukey weights, which also gives the covariance.

use nalgebra::{Matrix5, SMatrix, Vector5};

/// An ellipse: centre, semi-axes (a >= b) and the angle of `a` from +x (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipseParams {
    pub centre: [f64; 2],
    pub semi_axes: [f64; 2],
    pub angle: f64,
}

impl EllipseParams {
    /// The point at parameter `t` (radians, from the major axis).
    pub fn point(&self, t: f64) -> [f64; 2] {
        let (s, c) = self.angle.sin_cos();
        let (u, v) = (self.semi_axes[0] * t.cos(), self.semi_axes[1] * t.sin());
        [
            self.centre[0] + u * c - v * s,
            self.centre[1] + u * s + v * c,
        ]
    }

    /// Signed distance of `p` from the ellipse (first order, exact on a circle); positive
    /// outside.
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        self.distance_with(self.angle.sin_cos(), p)
    }

    /// [`Self::distance`] with the angle's sine and cosine given (hoisted out of loops).
    fn distance_with(&self, (s, c): (f64, f64), p: [f64; 2]) -> f64 {
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
        let (a2, b2) = (self.semi_axes[0].powi(2), self.semi_axes[1].powi(2));
        let f = u * u / a2 + v * v / b2 - 1.0;
        let g = 2.0 * ((u / a2).powi(2) + (v / b2).powi(2)).sqrt();
        // Scale so that the distance is exact for a circle, where F is not linear in it.
        let r = (u * u + v * v).sqrt();
        let linear = f / g.max(1e-12);
        if r > 0.0 {
            // On a circle, f = (r² - R²)/R², g = 2r/R²: f/g = (r² - R²)/(2r), distance r - R.
            linear * 2.0 * r / (r + (r * r - 2.0 * r * linear).max(0.0).sqrt())
        } else {
            linear
        }
    }

    /// [`Self::distance_with`] and its gradient with respect to the parameters (centre x,
    /// centre y, semi-axis a, semi-axis b, angle), by the chain rule through each step: one
    /// pass instead of a difference quotient per parameter. The value is computed by the
    /// same operations as [`Self::distance_with`], so it is the same number.
    fn distance_and_gradient(&self, (s, c): (f64, f64), p: [f64; 2]) -> (f64, [f64; 5]) {
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
        let (a, b) = (self.semi_axes[0], self.semi_axes[1]);
        let (a2, b2) = (a.powi(2), b.powi(2));
        let f = u * u / a2 + v * v / b2 - 1.0;
        let (ua, vb) = (u / a2, v / b2);
        let norm = (ua.powi(2) + vb.powi(2)).sqrt();
        let g = 2.0 * norm;
        let r = (u * u + v * v).sqrt();
        let guarded = g.max(1e-12);
        let linear = f / guarded;
        // d(u, v) by parameter: the centre moves the point the other way in the ellipse's
        // frame, the angle turns it (u, v) -> (v, -u); the axes leave it.
        let du = [-c, -s, 0.0, 0.0, v];
        let dv = [s, -c, 0.0, 0.0, -u];
        let (ia2, ib2) = (1.0 / a2, 1.0 / b2);
        let flat = !(g > 1e-12 && norm > 0.0);
        let inorm = if flat { 0.0 } else { 1.0 / norm };
        let mut df = [0.0; 5];
        let mut dg = [0.0; 5];
        for k in [0, 1, 4] {
            df[k] = 2.0 * (ua * du[k] + vb * dv[k]);
            dg[k] = 2.0 * (ua * ia2 * du[k] + vb * ib2 * dv[k]) * inorm;
        }
        df[2] = -2.0 * u * ua / a;
        df[3] = -2.0 * v * vb / b;
        dg[2] = -4.0 * ua * ua / a * inorm;
        dg[3] = -4.0 * vb * vb / b * inorm;
        let iguarded = 1.0 / guarded;
        let dlinear: [f64; 5] = std::array::from_fn(|k| (df[k] - linear * dg[k]) * iguarded);
        if !(r > 0.0) {
            return (linear, dlinear);
        }
        let root2 = r * r - 2.0 * r * linear;
        let root = root2.max(0.0).sqrt();
        let den = r + root;
        let value = linear * 2.0 * r / den;
        // A turn keeps r; the axes do not move the point.
        let ir = 1.0 / r;
        let dr = [(-u * c + v * s) * ir, (-u * s - v * c) * ir, 0.0, 0.0, 0.0];
        let iroot = if root2 > 0.0 && root > 0.0 {
            1.0 / root
        } else {
            0.0
        };
        let iden = 1.0 / den;
        let gradient = std::array::from_fn(|k| {
            let droot = (r * dr[k] - dr[k] * linear - r * dlinear[k]) * iroot;
            (2.0 * (dlinear[k] * r + linear * dr[k]) - value * (dr[k] + droot)) * iden
        });
        (value, gradient)
    }

    /// The outward unit normal of the ellipse's level curve through `p`.
    pub fn normal_at(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.angle.sin_cos();
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
        let (gu, gv) = (u / self.semi_axes[0].powi(2), v / self.semi_axes[1].powi(2));
        let (gx, gy) = (gu * c - gv * s, gu * s + gv * c);
        let n = gx.hypot(gy).max(1e-12);
        [gx / n, gy / n]
    }

    /// Whether a point with intensity gradient `normal` lies on this ellipse's edge: within
    /// `distance` px, its gradient along the ellipse's normal.
    fn explains(&self, p: [f64; 2], normal: [f64; 2], distance: f64) -> bool {
        if !(self.distance(p).abs() < distance) {
            return false;
        }
        let n = self.normal_at(p);
        n[0] * normal[0] + n[1] * normal[1] > MIN_NORMAL_COSINE
    }

    fn normalised(mut self) -> EllipseParams {
        if self.semi_axes[1] > self.semi_axes[0] {
            self.semi_axes.swap(0, 1);
            self.angle += std::f64::consts::FRAC_PI_2;
        }
        self.semi_axes = self.semi_axes.map(f64::abs);
        // Angle in (-pi/2, pi/2].
        let pi = std::f64::consts::PI;
        self.angle = (self.angle + pi / 2.0).rem_euclid(pi) - pi / 2.0;
        if self.angle <= -pi / 2.0 + 1e-15 {
            self.angle += pi;
        }
        self
    }
}

/// The result of a robust fit.
#[derive(Clone, Debug)]
pub struct EllipseFit {
    pub ellipse: EllipseParams,
    /// Covariance of the centre, px²: xx, xy, yy.
    pub centre_cov: [f64; 3],
    /// Covariance of the semi-axes, px²: aa, bb.
    pub axes_var: [f64; 2],
    /// Which input points were kept.
    pub inliers: Vec<bool>,
    pub inlier_count: usize,
    /// Robust residual scale of the inliers, px.
    pub sigma: f64,
}

/// Least-squares conic through the points with the trace constraint A + C = 1 (no
/// degenerate zero solution, invariant to rotation), mapped to an ellipse when it is one.
/// Points are centred and scaled about `origin`/`scale` for conditioning.
fn conic_fit(points: &[[f64; 2]], which: &mut dyn Iterator<Item = usize>) -> Option<EllipseParams> {
    let idx: Vec<usize> = which.collect();
    if idx.len() < 5 {
        return None;
    }
    let n = idx.len() as f64;
    let (mut ox, mut oy) = (0.0, 0.0);
    for &i in &idx {
        ox += points[i][0];
        oy += points[i][1];
    }
    let (ox, oy) = (ox / n, oy / n);
    let mut scale = 0.0;
    for &i in &idx {
        scale += (points[i][0] - ox).hypot(points[i][1] - oy);
    }
    let scale = (scale / n).max(1e-9);
    let mut ata = Matrix5::<f64>::zeros();
    let mut atb = Vector5::<f64>::zeros();
    for &i in &idx {
        let (x, y) = ((points[i][0] - ox) / scale, (points[i][1] - oy) / scale);
        let row = Vector5::new(x * x - y * y, x * y, x, y, 1.0);
        ata += row * row.transpose();
        atb += row * (-y * y);
    }
    let sol = ata.lu().solve(&atb)?;
    let (a, b, c, d, e, f) = (sol[0], sol[1], 1.0 - sol[0], sol[2], sol[3], sol[4]);
    let det = 4.0 * a * c - b * b;
    if !(det > 1e-12) {
        return None;
    }
    let cx = (b * e - 2.0 * c * d) / det;
    let cy = (b * d - 2.0 * a * e) / det;
    let f0 = a * cx * cx + b * cx * cy + c * cy * cy + d * cx + e * cy + f;
    // Eigen-decomposition of [[a, b/2], [b/2, c]].
    let half = (a + c) / 2.0;
    let root = (((a - c) / 2.0).powi(2) + b * b / 4.0).sqrt();
    let (l1, l2) = (half - root, half + root); // l1 <= l2: l1 belongs to the major axis
    if !(l1 > 0.0) || !(-f0 > 0.0) {
        return None;
    }
    let major = (-f0 / l1).sqrt();
    let minor = (-f0 / l2).sqrt();
    // Major axis: eigenvector of l1.
    let angle = if b.abs() < 1e-15 {
        if a <= c {
            0.0
        } else {
            std::f64::consts::FRAC_PI_2
        }
    } else {
        (l1 - a).atan2(b / 2.0)
    };
    let e = EllipseParams {
        centre: [cx * scale + ox, cy * scale + oy],
        semi_axes: [major * scale, minor * scale],
        angle,
    };
    (e.semi_axes.iter().all(|v| v.is_finite() && *v > 0.0)).then(|| e.normalised())
}

/// A small deterministic generator for the RANSAC samples (reproducible frames).
struct XorShift(u64);

impl XorShift {
    fn below(&mut self, n: usize) -> usize {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 % n as u64) as usize
    }
}

/// Inlier distance of a RANSAC hypothesis, px: boundary points are sub-pixel, lid edges
/// are pixels off.
const RANSAC_INLIER_PX: f64 = 0.8;
const RANSAC_MAX_ROUNDS: usize = 400;
/// A boundary point's gradient within 25° of the ellipse's normal (a lid margin meets the
/// pupil edge at a steeper angle).
const MIN_NORMAL_COSINE: f64 = 0.906;

/// What recent frames say of the pupil's shape: a partly hidden pupil's arc fixes its
/// centre only together with its shape, so the shape seen when it was whole is used as a
/// prior whose width grows with its age.
#[derive(Clone, Copy, Debug)]
pub struct ShapePrior {
    pub semi_axes: [f64; 2],
    pub angle: f64,
    pub sigma_axes_px: f64,
    pub sigma_angle: f64,
}

/// A robust ellipse through `points` (at least 8), whose intensity gradients are
/// `normals`, or `None` when no ellipse explains enough of them.
pub fn robust_fit(
    points: &[[f64; 2]],
    normals: &[[f64; 2]],
    min_inliers: usize,
    seed: u64,
    prior: Option<ShapePrior>,
) -> Option<EllipseFit> {
    let n = points.len();
    if n < 8 || min_inliers > n {
        return None;
    }
    let mut rng = XorShift(seed | 1);
    let mut best: Option<(usize, EllipseParams)> = None;
    let mut rounds_needed = RANSAC_MAX_ROUNDS;
    let mut round = 0;
    while round < rounds_needed.min(RANSAC_MAX_ROUNDS) {
        // Alternate samples spread around the contour (well conditioned) with free ones
        // (which avoid a contiguous occluded sector more often).
        let mut sample = [0usize; 5];
        if round % 2 == 0 {
            let start = rng.below(n);
            for (k, s) in sample.iter_mut().enumerate() {
                *s = (start + k * n / 5 + rng.below((n / 10).max(1))) % n;
            }
        } else {
            for s in sample.iter_mut() {
                *s = rng.below(n);
            }
        }
        round += 1;
        let Some(model) = conic_fit(points, &mut sample.iter().copied()) else {
            continue;
        };
        let sc = model.angle.sin_cos();
        let count = points
            .iter()
            .zip(normals)
            .filter(|(p, n)| {
                model.distance_with(sc, **p).abs() < RANSAC_INLIER_PX
                    && model.explains(**p, **n, RANSAC_INLIER_PX)
            })
            .count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, model));
            let ratio = (count as f64 / n as f64).clamp(0.05, 0.999);
            // Rounds for a 99.9 % chance of one all-inlier sample.
            rounds_needed = ((0.001f64).ln() / (1.0 - ratio.powi(5)).ln()).ceil() as usize;
        }
    }
    let (count, model) = best?;
    if count < min_inliers {
        return None;
    }
    let inliers: Vec<bool> = points
        .iter()
        .zip(normals)
        .map(|(p, n)| model.explains(*p, *n, RANSAC_INLIER_PX))
        .collect();
    let mut start = conic_fit(
        points,
        &mut inliers
            .iter()
            .enumerate()
            .filter(|(_, k)| **k)
            .map(|(i, _)| i),
    )
    .unwrap_or(model);
    if let Some(p) = prior {
        start.semi_axes = p.semi_axes;
        start.angle = p.angle;
    }
    // Only the points whose gradient agrees with the ellipse take part in the refinement.
    let usable: Vec<bool> = points
        .iter()
        .zip(normals)
        .map(|(p, n)| start.explains(*p, *n, 2.0 * RANSAC_INLIER_PX))
        .collect();
    refine(points, &usable, start, min_inliers, prior)
}

type Jacobian = SMatrix<f64, 1, 5>;

fn with_params(q: &[f64; 5]) -> EllipseParams {
    EllipseParams {
        centre: [q[0], q[1]],
        semi_axes: [q[2], q[3]],
        angle: q[4],
    }
}

/// Levenberg–Marquardt on the geometric distances with Tukey weights.
fn refine(
    points: &[[f64; 2]],
    usable: &[bool],
    start: EllipseParams,
    min_inliers: usize,
    prior: Option<ShapePrior>,
) -> Option<EllipseFit> {
    let mut q = [
        start.centre[0],
        start.centre[1],
        start.semi_axes[0],
        start.semi_axes[1],
        start.angle,
    ];
    let mut scale = RANSAC_INLIER_PX;
    let mut lambda = 1e-3;
    let residuals = |q: &[f64; 5]| -> Vec<f64> {
        let e = with_params(q);
        let sc = e.angle.sin_cos();
        points
            .iter()
            .zip(usable)
            .map(|(p, u)| {
                if *u {
                    e.distance_with(sc, *p)
                } else {
                    f64::INFINITY
                }
            })
            .collect()
    };
    let mut r = residuals(&q);
    let mut normal = Matrix5::zeros();
    for _ in 0..8 {
        // Robust scale from the median absolute residual of the current inliers.
        let mut abs: Vec<f64> = r
            .iter()
            .map(|v| v.abs())
            .filter(|v| *v < 4.0 * scale)
            .collect();
        if abs.len() < 5 {
            return None;
        }
        let middle = abs.len() / 2;
        let (_, median, _) = abs.select_nth_unstable_by(middle, f64::total_cmp);
        scale = (1.4826 * *median).clamp(0.02, RANSAC_INLIER_PX);
        let c = 4.685 * scale;
        let weight = |v: f64| {
            let u = v / c;
            if u.abs() < 1.0 {
                (1.0 - u * u).powi(2)
            } else {
                0.0
            }
        };
        let mut jtj = Matrix5::zeros();
        let mut jtr = Vector5::zeros();
        let e = with_params(&q);
        let sc = e.angle.sin_cos();
        for (&ri, p) in r.iter().zip(points) {
            let w = weight(ri);
            if w == 0.0 {
                continue;
            }
            let j = Jacobian::from(e.distance_and_gradient(sc, *p).1);
            if !j.iter().all(|v| v.is_finite()) {
                continue;
            }
            jtj += j.transpose() * j * w;
            jtr += j.transpose() * (ri * w);
        }
        // The prior as extra residuals on the shape, in units of the residual scale.
        let prior_terms = |q: &[f64; 5]| -> [(usize, f64, f64); 3] {
            match prior {
                Some(p) => {
                    let pi = std::f64::consts::PI;
                    let turn = (q[4] - p.angle + pi / 2.0).rem_euclid(pi) - pi / 2.0;
                    [
                        (
                            2,
                            (q[2] - p.semi_axes[0]) / p.sigma_axes_px,
                            1.0 / p.sigma_axes_px,
                        ),
                        (
                            3,
                            (q[3] - p.semi_axes[1]) / p.sigma_axes_px,
                            1.0 / p.sigma_axes_px,
                        ),
                        (4, turn / p.sigma_angle, 1.0 / p.sigma_angle),
                    ]
                }
                None => [(0, 0.0, 0.0); 3],
            }
        };
        let noise = scale * scale;
        for (k, r, d) in prior_terms(&q) {
            jtj[(k, k)] += noise * d * d;
            jtr[k] += noise * d * r;
        }
        normal = jtj;
        let cost = |r: &[f64], q: &[f64; 5]| {
            r.iter()
                .map(|v| match weight(*v) {
                    0.0 => 0.0,
                    w => w * v * v,
                })
                .sum::<f64>()
                + prior_terms(q)
                    .iter()
                    .map(|(_, r, _)| noise * r * r)
                    .sum::<f64>()
        };
        let before = cost(&r, &q);
        let mut improved = false;
        for _ in 0..6 {
            let mut damped = jtj;
            for k in 0..5 {
                damped[(k, k)] += lambda * jtj[(k, k)].max(1e-9);
            }
            let Some(step) = damped.lu().solve(&jtr) else {
                lambda *= 10.0;
                continue;
            };
            let trial: [f64; 5] = std::array::from_fn(|k| q[k] - step[k]);
            if !(trial[2] > 0.0 && trial[3] > 0.0) {
                lambda *= 10.0;
                continue;
            }
            let rt = residuals(&trial);
            if cost(&rt, &trial) <= before {
                // A ten-thousandth of a pixel: a hundred times below the fit's own noise.
                let small = step.iter().take(4).all(|s| s.abs() < 1e-4);
                q = trial;
                r = rt;
                lambda = (lambda / 10.0).max(1e-9);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let limit = (3.0 * scale).max(0.25);
    let inliers: Vec<bool> = r.iter().map(|v| v.abs() < limit).collect();
    let inlier_count = inliers.iter().filter(|k| **k).count();
    if inlier_count < min_inliers.max(6) {
        return None;
    }
    let dof = (inlier_count - 5) as f64;
    let sigma2 = r
        .iter()
        .zip(&inliers)
        .filter(|(_, k)| **k)
        .map(|(v, _)| v * v)
        .sum::<f64>()
        / dof;
    let cov = normal.try_inverse().map(|m| m * sigma2)?;
    let ellipse = with_params(&q).normalised();
    let swapped = ellipse.semi_axes[0] != q[2];
    let (va, vb) = if swapped {
        (cov[(3, 3)], cov[(2, 2)])
    } else {
        (cov[(2, 2)], cov[(3, 3)])
    };
    Some(EllipseFit {
        ellipse,
        centre_cov: [cov[(0, 0)], cov[(0, 1)], cov[(1, 1)]],
        axes_var: [va, vb],
        inliers,
        inlier_count,
        sigma: sigma2.sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ellipse() -> EllipseParams {
        EllipseParams {
            centre: [640.37, 511.81],
            semi_axes: [58.3, 51.2],
            angle: 0.4,
        }
    }

    #[test]
    fn the_distance_is_geometric_near_the_curve() {
        let e = ellipse();
        for k in 0..16 {
            let t = k as f64 * 0.4;
            let p = e.point(t);
            assert!(e.distance(p).abs() < 1e-9);
            // Along the normal.
            let (d0, d1) = (e.point(t + 1e-6), e.point(t - 1e-6));
            let tangent = [d0[0] - d1[0], d0[1] - d1[1]];
            let n = tangent[0].hypot(tangent[1]);
            let normal = [tangent[1] / n, -tangent[0] / n];
            let out = [p[0] + 0.5 * normal[0], p[1] + 0.5 * normal[1]];
            let inward = [p[0] - 0.5 * normal[0], p[1] - 0.5 * normal[1]];
            let (a, b) = (e.distance(out), e.distance(inward));
            assert!(
                (a.abs() - 0.5).abs() < 0.01 && (b.abs() - 0.5).abs() < 0.01,
                "{a} {b}"
            );
            assert!(a * b < 0.0);
        }
    }

    #[test]
    fn the_distance_gradient_is_the_derivative_of_the_distance() {
        let e = ellipse();
        let q = [
            e.centre[0],
            e.centre[1],
            e.semi_axes[0],
            e.semi_axes[1],
            e.angle,
        ];
        // Points on, inside and outside the curve, and one at the centre (no gradient there).
        for (k, scale) in [(0, 1.0), (3, 0.97), (7, 1.04), (11, 0.5), (13, 1.6)] {
            let on = e.point(k as f64 * 0.55);
            let p = [
                e.centre[0] + scale * (on[0] - e.centre[0]),
                e.centre[1] + scale * (on[1] - e.centre[1]),
            ];
            let (value, gradient) = e.distance_and_gradient(e.angle.sin_cos(), p);
            assert_eq!(value, e.distance(p));
            for (i, g) in gradient.iter().enumerate() {
                let h = 1e-6;
                let at = |delta: f64| {
                    let mut qi = q;
                    qi[i] += delta;
                    with_params(&qi).distance(p)
                };
                let numeric = (at(h) - at(-h)) / (2.0 * h);
                assert!(
                    (g - numeric).abs() < 1e-6,
                    "point {k}, parameter {i}: {g} vs {numeric}"
                );
            }
        }
    }

    #[test]
    fn rejects_a_lid_edge_and_recovers_the_ellipse() {
        let e = ellipse();
        let mut points: Vec<[f64; 2]> = (0..96)
            .map(|k| e.point(k as f64 / 96.0 * std::f64::consts::TAU))
            .collect();
        // A lid hides a third of the contour: its points lie on a straight margin instead.
        for (k, p) in points.iter_mut().enumerate().take(32) {
            p[1] = 480.0 + 0.1 * k as f64;
        }
        // Pupil-edge gradients point outward; the lid margin's point straight down.
        let normals: Vec<[f64; 2]> = points
            .iter()
            .enumerate()
            .map(|(k, p)| if k < 32 { [0.0, 1.0] } else { e.normal_at(*p) })
            .collect();
        let fit = robust_fit(&points, &normals, 30, 7, None).unwrap();
        let f = fit.ellipse;
        assert!((f.centre[0] - e.centre[0]).abs() < 1e-6, "{f:?}");
        assert!((f.centre[1] - e.centre[1]).abs() < 1e-6, "{f:?}");
        assert!((f.semi_axes[0] - e.semi_axes[0]).abs() < 1e-6);
        assert!((f.angle - e.angle).abs() < 1e-6);
        assert!(
            fit.inlier_count >= 62 && fit.inlier_count <= 66,
            "{}",
            fit.inlier_count
        );
    }
}
