//! The refined model: the corneal sphere (radius R) and the pupil (a disc of radius ρ at K
//! from c on the optic axis, seen through the cornea's refraction, index n) fitted by
//! Levenberg–Marquardt to the glints and the detected pupil contours of both cameras.
//!
//! Every residual is computed by back-projection, in closed form: a glint pixel's ray is
//! reflected on the sphere and must pass through its LED; a contour pixel's ray is refracted
//! into the eye and must meet the pupil plane on the pupil's rim. Unlike the linear method,
//! the pupil seen through a known cornea fixes the axis from each camera alone, so the fit
//! does not degenerate when the gaze lies in the cameras' baseline plane (docs/design.md §1).
//! Residuals are scaled to image pixels and weighted by each measurement's noise, so the
//! inverse of the normal matrix is the parameters' covariance.

use nalgebra::{DMatrix, DVector, SMatrix, SVector, Unit};

use crate::stereo::{PinholeCamera, RigGeometry, Vec3};

/// The eye's optics as the model needs them (the subject's, or the adult defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeOptics {
    pub cornea_radius_mm: f64,
    pub pupil_to_cornea_mm: f64,
    pub refractive_index: f64,
}

impl Default for EyeOptics {
    fn default() -> Self {
        EyeOptics {
            cornea_radius_mm: 7.8,
            pupil_to_cornea_mm: 4.2,
            refractive_index: 1.3375,
        }
    }
}

/// The spread of R and K among adults (mm, one sigma), which the refined model's sigmas
/// carry until the subject's own are known (calibrated, or learnt).
/// - R: 0.25 mm, the apical radius of the anterior cornea in 40 normal subjects by
///   photokeratoscopy, 7.86 ± 0.25 mm horizontally and 7.65 ± 0.24 mm vertically (Edmund and
///   Sjøntoft, Acta Ophthalmol 1985;63:670-677).
/// - K, the pupil's distance from the corneal centre (R less the pupil's depth behind the
///   apex): 0.34 mm, the spread of the anterior chamber depth in 4,615 adults, 3.22 ± 0.34 mm
///   (Central India Eye and Medical Study, Clin Exp Ophthalmol 2012). R and the depth vary
///   together in eyes, so K is taken no wider than the depth alone.
pub const POPULATION_SIGMA_MM: [f64; 2] = [0.25, 0.34];

/// One camera's measurements: undistorted pixels.
#[derive(Clone, Debug, Default)]
pub struct CameraEvidence {
    /// (LED index, pixel, sigma px).
    pub glints: Vec<(usize, [f64; 2], f64)>,
    /// Pupil boundary points.
    pub contour: Vec<[f64; 2]>,
    /// Centre of the pupil's ellipse, for the starting point.
    pub pupil_centre: [f64; 2],
    /// Semi-major axis of the pupil's ellipse, px, for the starting radius.
    pub pupil_semi_major_px: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refined {
    pub cornea_centre: Vec3,
    pub optic_axis: Unit<Vec3>,
    pub pupil_radius_mm: f64,
    /// Covariance of c (mm²).
    pub cornea_cov: SMatrix<f64, 3, 3>,
    /// Covariance of the axis as a unit vector.
    pub axis_cov: SMatrix<f64, 3, 3>,
    /// Covariance of (c, axis) jointly, 6x6, for propagation to the tumour.
    pub joint_cov: SMatrix<f64, 6, 6>,
    pub iterations: u32,
    /// RMS of the contour residuals, px.
    pub contour_rms_px: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefineFailure {
    /// Too few glints or contour points.
    TooLittleEvidence,
    /// No starting point (a ray missed the cornea).
    NoStart,
    /// Levenberg–Marquardt did not converge.
    NotConverged,
}

/// Points of each contour used: enough to fix a circle and its tilt, few enough for speed.
pub const CONTOUR_POINTS: usize = 32;
const MAX_ITERATIONS: u32 = 30;

/// The first intersection of the ray o + t·d (d unit) with the sphere (c, r).
fn hit_sphere(o: &Vec3, d: &Vec3, c: &Vec3, r: f64) -> Option<Vec3> {
    let oc = c - o;
    let b = d.dot(&oc);
    let disc = b * b - (oc.norm_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = b - disc.sqrt();
    (t > 0.0).then(|| o + d * t)
}

/// Snell's law at a surface with unit normal `n` facing the incoming ray `d` (unit), from
/// index 1 into index `index`.
fn refract(d: &Vec3, n: &Vec3, index: f64) -> Option<Vec3> {
    let eta = 1.0 / index;
    let cos_i = -d.dot(n);
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    (k >= 0.0).then(|| d * eta + n * (eta * cos_i - k.sqrt()))
}

/// Two unit vectors perpendicular to `s` and to each other.
fn basis(s: &Vec3) -> (Vec3, Vec3) {
    let helper = if s.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let e1 = s.cross(&helper).normalize();
    let e2 = s.cross(&e1);
    (e1, e2)
}

struct Problem<'a> {
    rig: &'a RigGeometry,
    optics: EyeOptics,
    /// (LED, the glint's ray, sigma px) per camera: rays do not change during the fit.
    evidence: [Vec<(usize, Vec3, f64)>; 2],
    /// The contour points' rays.
    contours: [Vec<Vec3>; 2],
    /// The axis parameters are angles about this axis.
    s0: Vec3,
    e1: Vec3,
    e2: Vec3,
}

/// Parameters: c (3), two axis angles (rad), pupil radius (mm); when the optics are
/// estimated, R and K (mm) too.
type Params = SVector<f64, 6>;

impl Problem<'_> {
    fn axis(&self, p: &[f64]) -> Vec3 {
        (self.s0 + self.e1 * p[3] + self.e2 * p[4]).normalize()
    }

    /// R, K and n: the parameters' when they carry them, else the known optics.
    fn optics_of(&self, p: &[f64]) -> (f64, f64, f64) {
        let o = &self.optics;
        match p {
            [_, _, _, _, _, _, r, k] => (*r, *k, o.refractive_index),
            _ => (o.cornea_radius_mm, o.pupil_to_cornea_mm, o.refractive_index),
        }
    }

    fn glint_count(&self) -> usize {
        self.evidence.iter().map(Vec::len).sum()
    }

    /// Residuals in pixels, glints (3 per glint) first; `contour_sigma` weights the contour.
    fn residuals(&self, p: &[f64], contour_sigma: f64, out: &mut DVector<f64>) {
        let c = Vec3::new(p[0], p[1], p[2]);
        let s = self.axis(p);
        let (r, k, index) = self.optics_of(p);
        let pupil = c + s * k;
        let mut i = 0;
        for (camera, glints) in self.rig.cameras.iter().zip(&self.evidence) {
            for &(led, ray, sigma) in glints {
                let value = self.glint_residual(camera, &c, r, led, &ray);
                for v in value {
                    out[i] = v / sigma;
                    i += 1;
                }
            }
        }
        for (camera, contour) in self.rig.cameras.iter().zip(&self.contours) {
            for ray in contour {
                out[i] =
                    contour_residual(camera, &c, r, index, &pupil, &s, p[5], ray) / contour_sigma;
                i += 1;
            }
        }
    }

    /// The LED's offset from the reflected ray, in pixels of the image (3 components).
    fn glint_residual(
        &self,
        camera: &PinholeCamera,
        c: &Vec3,
        r: f64,
        led: usize,
        d: &Vec3,
    ) -> [f64; 3] {
        let o = camera.centre;
        let d = *d;
        let Some(q) = hit_sphere(&o, &d, c, r) else {
            // A miss: how far the ray passes outside the sphere, as a large residual.
            let miss = ((c - o) - d * d.dot(&(c - o))).norm() - r;
            return [miss * camera.fx / (c - o).norm() * 10.0 + 100.0, 0.0, 0.0];
        };
        let n = (q - c) / r;
        let reflected = d - n * (2.0 * d.dot(&n));
        let to_led = self.rig.leds[led] - q;
        let offset = to_led - reflected * to_led.dot(&reflected);
        // A pixel turns the reflected ray by ~2·|q - o| / (R·f) (the convex mirror's
        // magnification), moving it |l - q| times that at the LED.
        let scale = 2.0 * (q - o).norm() / (r * camera.fx) * to_led.norm();
        [offset.x / scale, offset.y / scale, offset.z / scale]
    }
}

/// How far the refracted ray of a contour pixel meets the pupil plane from the rim, in pixels.
#[allow(clippy::too_many_arguments)]
fn contour_residual(
    camera: &PinholeCamera,
    c: &Vec3,
    r: f64,
    index: f64,
    pupil: &Vec3,
    s: &Vec3,
    radius: f64,
    d: &Vec3,
) -> f64 {
    let o = camera.centre;
    let d = *d;
    let Some(entry) = hit_sphere(&o, &d, c, r) else {
        return 100.0;
    };
    let n = (entry - c) / r;
    let Some(inside) = refract(&d, &n, index) else {
        return 100.0;
    };
    let along = inside.dot(s);
    if along.abs() < 1e-9 {
        return 100.0;
    }
    let lambda = (pupil - entry).dot(s) / along;
    let x = entry + inside * lambda;
    // A pixel covers |entry - o| / f mm at the cornea; the cornea magnifies the pupil ~1.1x.
    let scale = (entry - o).norm() / camera.fx / 1.13;
    ((x - pupil).norm() - radius) / scale
}

/// Up to `n` points spread evenly over `contour`.
pub fn spread<T: Copy>(contour: &[T], n: usize) -> Vec<T> {
    if contour.len() <= n {
        return contour.to_vec();
    }
    (0..n).map(|i| contour[i * contour.len() / n]).collect()
}

/// The pupil centre seen through the cornea by one camera: the refracted ray of its image
/// `pixel` meets the sphere of radius K around c.
pub fn pupil_through_cornea(
    camera: &PinholeCamera,
    optics: &EyeOptics,
    c: &Vec3,
    pixel: [f64; 2],
) -> Option<Vec3> {
    let d = camera.ray(pixel);
    let entry = hit_sphere(&camera.centre, &d, c, optics.cornea_radius_mm)?;
    let n = (entry - c) / optics.cornea_radius_mm;
    let inside = refract(&d, &n, optics.refractive_index)?;
    hit_sphere(&entry, &inside, c, optics.pupil_to_cornea_mm)
}

/// Fits the model from the corneal centre `c0` (the linear solution's).
pub fn refine(
    rig: &RigGeometry,
    optics: EyeOptics,
    c0: &Vec3,
    evidence: &[CameraEvidence; 2],
) -> Result<Refined, RefineFailure> {
    let (problem, start) = setup(rig, optics, c0, evidence)?;
    let fit = fit::<6>(&problem, start)?;
    let (joint_cov, axis) = joint(&problem, &fit);
    Ok(Refined {
        cornea_centre: Vec3::new(fit.params[0], fit.params[1], fit.params[2]),
        optic_axis: Unit::new_normalize(axis),
        pupil_radius_mm: fit.params[5],
        cornea_cov: joint_cov.fixed_view::<3, 3>(0, 0).into(),
        axis_cov: joint_cov.fixed_view::<3, 3>(3, 3).into(),
        joint_cov,
        iterations: fit.iterations,
        contour_rms_px: fit.rms,
    })
}

/// The subject's R and K measured on one frame, with their sigmas (mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpticsFit {
    pub cornea_radius_mm: f64,
    pub pupil_to_cornea_mm: f64,
    pub sigma_mm: [f64; 2],
}

/// Fits the model with R and K free as well (n stays known: R, K and n are not separable
/// from one view). Only where the geometry is favourable: the axis must be fixed by the
/// two cameras' planes, not by the optics being estimated.
pub fn estimate_optics(
    rig: &RigGeometry,
    optics: EyeOptics,
    c0: &Vec3,
    evidence: &[CameraEvidence; 2],
) -> Result<OpticsFit, RefineFailure> {
    let (problem, start) = setup(rig, optics, c0, evidence)?;
    let start = SVector::<f64, 8>::from_iterator(
        start
            .iter()
            .copied()
            .chain([optics.cornea_radius_mm, optics.pupil_to_cornea_mm]),
    );
    let fit = fit::<8>(&problem, start)?;
    let (r, k) = (fit.params[6], fit.params[7]);
    // An eye's cornea and pupil depth lie well inside these; outside, the fit slid away.
    if !(6.0..=10.0).contains(&r) || !(2.5..=6.0).contains(&k) {
        return Err(RefineFailure::NotConverged);
    }
    Ok(OpticsFit {
        cornea_radius_mm: r,
        pupil_to_cornea_mm: k,
        sigma_mm: [fit.cov[(6, 6)].sqrt(), fit.cov[(7, 7)].sqrt()],
    })
}

/// The problem's rays and the starting parameters from the linear solution's c.
fn setup<'a>(
    rig: &'a RigGeometry,
    optics: EyeOptics,
    c0: &Vec3,
    evidence: &[CameraEvidence; 2],
) -> Result<(Problem<'a>, Params), RefineFailure> {
    let glints = [0, 1].map(|j| {
        evidence[j]
            .glints
            .iter()
            .filter(|(led, _, _)| *led < rig.leds.len())
            .map(|&(led, px, sigma)| (led, rig.cameras[j].ray(px), sigma))
            .collect::<Vec<_>>()
    });
    let contours = [0, 1].map(|j| {
        spread(&evidence[j].contour, CONTOUR_POINTS)
            .iter()
            .map(|&px| rig.cameras[j].ray(px))
            .collect::<Vec<_>>()
    });
    if glints.iter().map(Vec::len).sum::<usize>() < 3 || contours.iter().any(|c| c.len() < 8) {
        return Err(RefineFailure::TooLittleEvidence);
    }
    // Start: each camera's pupil centre through the cornea, averaged.
    let starts: Vec<Vec3> = [0, 1]
        .iter()
        .filter_map(|&j| {
            pupil_through_cornea(&rig.cameras[j], &optics, c0, evidence[j].pupil_centre)
        })
        .collect();
    if starts.is_empty() {
        return Err(RefineFailure::NoStart);
    }
    let p0 = starts.iter().sum::<Vec3>() / starts.len() as f64;
    let s0 = (p0 - c0).normalize();
    let distance = (c0 - rig.cameras[0].centre).norm();
    let rho0 = evidence[0].pupil_semi_major_px * distance / rig.cameras[0].fx / 1.13;
    let (e1, e2) = basis(&s0);
    let problem = Problem {
        rig,
        optics,
        evidence: glints,
        contours,
        s0,
        e1,
        e2,
    };
    let start = Params::from([c0.x, c0.y, c0.z, 0.0, 0.0, rho0.clamp(0.5, 5.0)]);
    Ok((problem, start))
}

/// A converged fit: the parameters, their covariance, the contour's RMS (px).
struct Fit<const N: usize> {
    params: SVector<f64, N>,
    cov: SMatrix<f64, N, N>,
    rms: f64,
    iterations: u32,
}

fn fit<const N: usize>(problem: &Problem, start: SVector<f64, N>) -> Result<Fit<N>, RefineFailure> {
    let mut params = start;
    // Twice: the contour's noise is not known beforehand; the first fit measures it.
    let mut contour_sigma = 0.1;
    let mut iterations = 0;
    let mut rms = f64::NAN;
    for _ in 0..2 {
        let (fitted, n) = levenberg_marquardt(problem, params, contour_sigma)?;
        params = fitted;
        iterations += n;
        rms = contour_rms(problem, params.as_slice());
        contour_sigma = rms.max(0.005);
    }
    let mut r = DVector::zeros(residual_count(problem));
    problem.residuals(params.as_slice(), contour_sigma, &mut r);
    // Neighbouring contour points err together (the edge's blur and the lids bend the
    // contour over several points), so they carry less information than as many
    // independent points: their sigma is widened by the correlation's (1 + ρ)/(1 - ρ).
    let correlated = contour_correlation(problem, &r).clamp(0.0, 0.6);
    let information_sigma = contour_sigma * ((1.0 + correlated) / (1.0 - correlated)).sqrt();
    let jacobian = jacobian(problem, &params, information_sigma);
    let normal = jacobian.transpose() * &jacobian;
    let normal = SMatrix::<f64, N, N>::from_fn(|i, j| normal[(i, j)]);
    // Residuals larger than their sigmas (the model or a detector bias, not noise) widen
    // the covariance by the fit's reduced chi-square.
    let dof = r.len().saturating_sub(N).max(1) as f64;
    let chi2 = (r.norm_squared() / dof).max(1.0);
    let cov = normal.try_inverse().ok_or(RefineFailure::NotConverged)? * chi2;
    Ok(Fit {
        params,
        cov,
        rms,
        iterations,
    })
}

/// The covariance of (c, axis as a unit vector), 6x6, and the axis.
fn joint<const N: usize>(problem: &Problem, fit: &Fit<N>) -> (SMatrix<f64, 6, 6>, Vec3) {
    let p = &fit.params;
    let s = problem.axis(p.as_slice());
    // The axis as a function of the two angles: ds/dθ = (I - s sᵀ) e / |s0 + ...|.
    let projector = SMatrix::<f64, 3, 3>::identity() - s * s.transpose();
    let norm = (problem.s0 + problem.e1 * p[3] + problem.e2 * p[4]).norm();
    let ds = SMatrix::<f64, 3, 2>::from_columns(&[
        projector * problem.e1 / norm,
        projector * problem.e2 / norm,
    ]);
    let mut to_joint = SMatrix::<f64, 6, 6>::zeros();
    to_joint
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&SMatrix::<f64, 3, 3>::identity());
    to_joint.fixed_view_mut::<3, 2>(3, 3).copy_from(&ds);
    let cov: SMatrix<f64, 6, 6> = fit.cov.fixed_view::<6, 6>(0, 0).into();
    (to_joint * cov * to_joint.transpose(), s)
}

/// Lag-one autocorrelation of the contour residuals, each camera's taken around its closed
/// contour in order.
fn contour_correlation(problem: &Problem, residuals: &DVector<f64>) -> f64 {
    let mut start = 3 * problem.glint_count();
    let (mut lagged, mut squares) = (0.0, 0.0);
    for contour in &problem.contours {
        let r = residuals.rows(start, contour.len());
        for k in 0..r.len() {
            lagged += r[k] * r[(k + 1) % r.len()];
            squares += r[k] * r[k];
        }
        start += contour.len();
    }
    if squares > 0.0 { lagged / squares } else { 0.0 }
}

fn residual_count(problem: &Problem) -> usize {
    3 * problem.glint_count() + problem.contours.iter().map(Vec::len).sum::<usize>()
}

fn contour_rms(problem: &Problem, params: &[f64]) -> f64 {
    let mut r = DVector::zeros(residual_count(problem));
    problem.residuals(params, 1.0, &mut r);
    let skip = 3 * problem.glint_count();
    let contour = r.rows(skip, r.len() - skip);
    (contour.norm_squared() / contour.len().max(1) as f64).sqrt()
}

fn jacobian<const N: usize>(
    problem: &Problem,
    params: &SVector<f64, N>,
    contour_sigma: f64,
) -> DMatrix<f64> {
    let m = residual_count(problem);
    let mut base = DVector::zeros(m);
    problem.residuals(params.as_slice(), contour_sigma, &mut base);
    let mut j = DMatrix::zeros(m, N);
    let mut shifted = DVector::zeros(m);
    // Steps: 1 µm for c, ρ, R and K, 1 µrad for the angles.
    for k in 0..N {
        let h = if k == 3 || k == 4 { 1e-6 } else { 1e-3 };
        let mut p = *params;
        p[k] += h;
        problem.residuals(p.as_slice(), contour_sigma, &mut shifted);
        j.set_column(k, &((&shifted - &base) / h));
    }
    j
}

fn levenberg_marquardt<const N: usize>(
    problem: &Problem,
    start: SVector<f64, N>,
    contour_sigma: f64,
) -> Result<(SVector<f64, N>, u32), RefineFailure> {
    let m = residual_count(problem);
    let mut params = start;
    let mut r = DVector::zeros(m);
    problem.residuals(params.as_slice(), contour_sigma, &mut r);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut trial = DVector::zeros(m);
    for iteration in 1..=MAX_ITERATIONS {
        let j = jacobian(problem, &params, contour_sigma);
        let jt = j.transpose();
        let normal = &jt * &j;
        let gradient = &jt * &r;
        let mut improved = false;
        for _ in 0..10 {
            let mut damped = normal.clone();
            for k in 0..N {
                damped[(k, k)] *= 1.0 + lambda;
            }
            let Some(step) = damped.lu().solve(&(-&gradient)) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = params + SVector::<f64, N>::from_iterator(step.iter().copied());
            problem.residuals(candidate.as_slice(), contour_sigma, &mut trial);
            let trial_cost = trial.norm_squared();
            if trial_cost.is_finite() && trial_cost < cost {
                // Steps of 1e-8 (mm, rad) are far below any sigma.
                let small = step.norm() < 1e-8 || (cost - trial_cost) < 1e-10 * cost.max(1e-30);
                params = candidate;
                std::mem::swap(&mut r, &mut trial);
                cost = trial_cost;
                lambda = (lambda * 0.3).max(1e-9);
                improved = true;
                if small {
                    return Ok((params, iteration));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            // No step lowers the cost: at the minimum (or stuck); the gradient says which.
            return if gradient.norm() < 1e-6 * (1.0 + cost) {
                Ok((params, iteration))
            } else if cost / m as f64 <= 25.0 {
                // Converged to the noise: steps below the cost's resolution.
                Ok((params, iteration))
            } else {
                Err(RefineFailure::NotConverged)
            };
        }
    }
    Err(RefineFailure::NotConverged)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refraction_obeys_snell() {
        let d = Vec3::new(0.3, 0.0, 1.0).normalize();
        let n = Vec3::new(0.0, 0.0, -1.0);
        let t = refract(&d, &n, 1.3375).unwrap();
        let sin_i = d.cross(&n).norm();
        let sin_t = t.cross(&n).norm();
        assert!((sin_i - 1.3375 * sin_t).abs() < 1e-12);
        assert!((t.norm() - 1.0).abs() < 1e-12);
    }
}
