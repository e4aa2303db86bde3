//! `eyegate calibrate subject`: the visual axis's offset (alpha, beta) from fixations on
//! known targets (the thesis's 9-point grid), by Guestrin and Eizenman's angles: at each
//! fixation the line from the cornea's centre to the target is the visual axis, and its
//! angles minus the optic axis's are the offset.

use calibration::subject::{VisualAxis, angles};

use crate::CalibrateError;

/// The solved samples of the eye on one target: cornea centre and optic axis (world, mm).
#[derive(Clone, Debug)]
pub struct Fixation {
    pub target: String,
    pub target_mm: [f64; 3],
    pub samples: Vec<([f64; 3], [f64; 3])>,
}

#[derive(Clone, Debug)]
pub struct TargetFit {
    pub target: String,
    pub samples: usize,
    /// This target's own (alpha, beta), degrees.
    pub offset_deg: [f64; 2],
    /// With the fitted offset: the point of gaze's distance from the target (mm) and the
    /// angle it makes at the eye (degrees).
    pub error_mm: f64,
    pub error_deg: f64,
    /// The thesis's Table 5-2 for this target: with the fitted offset, the visual axis
    /// against the line from the cornea's centre to the target, over the target's samples:
    /// the mean error (horizontal, vertical; degrees) and the standard deviation of the
    /// visual axis's angle to the y-z, z-x and x-y planes (degrees).
    pub mean_error_deg: [f64; 2],
    pub std_plane_deg: [f64; 3],
}

/// The angles (degrees) a direction makes with the y-z, z-x and x-y planes, as the thesis's
/// Table 5-2 measures them.
pub fn plane_angles_deg(v: [f64; 3]) -> [f64; 3] {
    let n = norm(v);
    v.map(|c| (c / n).clamp(-1.0, 1.0).asin().to_degrees())
}

/// The mean and the sample standard deviation (0 for a single value).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let ss: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
    (mean, (ss / (n - 1.0)).sqrt())
}

#[derive(Clone, Debug)]
pub struct SubjectResult {
    pub axis: VisualAxis,
    /// Standard error of alpha and beta over the targets, degrees.
    pub sigma_deg: [f64; 2],
    pub targets: Vec<TargetFit>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// The visual axis from fixations on two or more targets.
pub fn estimate(fixations: &[Fixation]) -> Result<SubjectResult, CalibrateError> {
    let used: Vec<&Fixation> = fixations.iter().filter(|f| !f.samples.is_empty()).collect();
    if used.len() < 2 {
        return Err(CalibrateError::Input(format!(
            "the eye was solved on {} target(s); a visual axis needs 2 or more (9 recommended): \
             are the images of the eye, and the calibration the rig's?",
            used.len()
        )));
    }
    let per_target: Vec<[f64; 2]> = used
        .iter()
        .map(|f| {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for (c, optic) in &f.samples {
                let (tv, pv) = angles(sub(f.target_mm, *c));
                let (to, po) = angles(*optic);
                a.push((tv - to).to_degrees());
                b.push((pv - po).to_degrees());
            }
            [median(a), median(b)]
        })
        .collect();
    let offset = [0, 1].map(|i| median(per_target.iter().map(|o| o[i]).collect()));
    let n = per_target.len() as f64;
    let sigma_deg = [0, 1].map(|i| {
        let ss: f64 = per_target.iter().map(|o| (o[i] - offset[i]).powi(2)).sum();
        (ss / (n - 1.0)).sqrt() / n.sqrt()
    });
    let axis = VisualAxis { offset_deg: offset };
    let targets = used
        .iter()
        .zip(&per_target)
        .map(|(f, own)| {
            let errors: Vec<(f64, f64)> = f
                .samples
                .iter()
                .filter_map(|(c, optic)| {
                    let g = axis.point_of_gaze(*c, *optic, f.target_mm[2])?;
                    let miss = norm(sub(g, f.target_mm));
                    Some((
                        miss,
                        (miss / norm(sub(f.target_mm, *c))).atan().to_degrees(),
                    ))
                })
                .collect();
            let (mut error, mut planes): ([Vec<f64>; 2], [Vec<f64>; 3]) = Default::default();
            for (c, optic) in &f.samples {
                let visual = axis.direction(*optic);
                let (tv, pv) = angles(sub(f.target_mm, *c));
                let (ts, ps) = angles(visual);
                error[0].push((ts - tv).to_degrees());
                error[1].push((ps - pv).to_degrees());
                for (plane, angle) in planes.iter_mut().zip(plane_angles_deg(visual)) {
                    plane.push(angle);
                }
            }
            TargetFit {
                target: f.target.clone(),
                samples: f.samples.len(),
                offset_deg: *own,
                error_mm: median(errors.iter().map(|e| e.0).collect()),
                error_deg: median(errors.iter().map(|e| e.1).collect()),
                mean_error_deg: error.map(|e| mean_std(&e).0),
                std_plane_deg: planes.map(|p| mean_std(&p).1),
            }
        })
        .collect();
    Ok(SubjectResult {
        axis,
        sigma_deg,
        targets,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_angles_and_spread_are_the_tables() {
        // Straight ahead: 0 to the y-z and z-x planes, -90 to the x-y plane (out of the eye).
        let a = plane_angles_deg([0.0, 0.0, -2.0]);
        assert!(a[0].abs() < 1e-12 && a[1].abs() < 1e-12 && (a[2] + 90.0).abs() < 1e-12);
        let a = plane_angles_deg([1.0, 0.0, -1.0]);
        assert!((a[0] - 45.0).abs() < 1e-9);
        let (mean, std) = mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert!((mean - 2.5).abs() < 1e-12 && (std - 1.2909944487358056).abs() < 1e-12);
        assert_eq!(mean_std(&[3.0]), (3.0, 0.0));
    }

    #[test]
    fn exact_fixations_give_the_offset_back() {
        let truth = VisualAxis {
            offset_deg: [5.0, -1.5],
        };
        let mut fixations = Vec::new();
        for (k, (yaw, pitch)) in [(-4.0f64, -4.0f64), (0.0, 0.0), (4.0, 2.0), (2.0, -3.0)]
            .iter()
            .enumerate()
        {
            let c = [1.0 + k as f64, -2.0, 408.0];
            let optic = calibration::subject::direction(yaw.to_radians(), pitch.to_radians());
            let target = truth.point_of_gaze(c, optic, 0.0).unwrap_or([f64::NAN; 3]);
            fixations.push(Fixation {
                target: format!("t{k}"),
                target_mm: target,
                samples: vec![(c, optic); 3],
            });
        }
        let r = estimate(&fixations).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (r.axis.offset_deg[0] - 5.0).abs() < 1e-9 && (r.axis.offset_deg[1] + 1.5).abs() < 1e-9
        );
        for t in &r.targets {
            assert!(t.error_mm < 1e-6, "{t:?}");
            // Identical samples on the true offset: no error, no spread.
            assert!(t.mean_error_deg.iter().all(|e| e.abs() < 1e-9), "{t:?}");
            assert!(t.std_plane_deg.iter().all(|s| s.abs() < 1e-9), "{t:?}");
        }
        // One target is not enough.
        assert!(estimate(&fixations[..1]).is_err());
    }
}
