//! `eyegate calibrate check`: does a calibration still fit the rig? Two tests on the eye's
//! own features in stereo frames, each blind to a different fault:
//! - epipolar error of the pupil centre and of each LED's glint: a camera that moved or
//!   turned shifts them off each other's epipolar curves;
//! - the LED planes' agreement: each camera's two planes (camera, LED, glint) meet in a line
//!   through the cornea's centre, and the two cameras' lines must meet (Guestrin–Eizenman); a
//!   moved LED or a wrong baseline makes them pass each other.

use calibration::Calibration;
use nalgebra::{Point3, Vector3};

use crate::geometry::epipolar_error_px;

/// One camera's features in one frame (distorted pixels).
#[derive(Clone, Debug, Default)]
pub struct EyeFeatures {
    pub pupil_px: Option<[f64; 2]>,
    /// (LED index in the calibration, glint centre).
    pub glints: Vec<(usize, [f64; 2])>,
}

impl EyeFeatures {
    /// What a detection (or a detector's features message) found: the pupil's and the
    /// glints' centres as imaged.
    pub fn of(pupil: &messages::Missing<messages::Pupil>, glints: &[messages::Glint]) -> Self {
        EyeFeatures {
            pupil_px: pupil.found().map(|p| p.ellipse.centre_px),
            glints: glints
                .iter()
                .map(|g| (usize::from(g.led), g.centre_px))
                .collect(),
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Median epipolar error of pupil centres and glints, px.
    pub epipolar_px: f64,
    /// Median gap between the two cameras' cornea-centre lines, mm.
    pub gap_mm: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            epipolar_px: 0.5,
            gap_mm: 0.05,
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
pub struct Stat {
    pub count: usize,
    pub median: f64,
    pub p95: f64,
}

fn stat(mut v: Vec<f64>) -> Stat {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        if v.is_empty() {
            f64::NAN
        } else {
            v[((v.len() - 1) as f64 * q).round() as usize]
        }
    };
    Stat {
        count: v.len(),
        median: at(0.5),
        p95: at(0.95),
    }
}

#[derive(Clone, Debug)]
pub struct CheckReport {
    pub frames: usize,
    pub pupil_epipolar_px: Stat,
    pub glint_epipolar_px: Stat,
    pub line_gap_mm: Stat,
    pub limits: Limits,
    /// Why the calibration does not fit; empty when it does.
    pub failures: Vec<String>,
}

impl CheckReport {
    pub fn fits(&self) -> bool {
        self.failures.is_empty()
    }
}

/// The line through camera `o` on which the cornea's centre lies: where the planes of the two
/// LEDs and their glints meet. `None` for fewer than two glints or coinciding planes.
fn centre_line(
    o: Point3<f64>,
    leds: &[Point3<f64>],
    rays: &[(usize, Vector3<f64>)],
) -> Option<Vector3<f64>> {
    if rays.len() < 2 {
        return None;
    }
    let normal = |(led, ray): &(usize, Vector3<f64>)| -> Option<Vector3<f64>> {
        (leds.get(*led)? - o).cross(ray).try_normalize(1e-12)
    };
    let (a, b) = (normal(&rays[0])?, normal(&rays[1])?);
    a.cross(&b).try_normalize(1e-9)
}

pub fn check(
    calibration: &Calibration,
    frames: &[[EyeFeatures; 2]],
    limits: Limits,
) -> CheckReport {
    let cams = &calibration.cameras;
    let leds: Vec<Point3<f64>> = calibration
        .leds
        .iter()
        .map(|l| Point3::from(l.position_mm))
        .collect();
    let (mut pupil, mut glint, mut gap) = (Vec::new(), Vec::new(), Vec::new());
    for [left, right] in frames {
        if let (Some(l), Some(r)) = (left.pupil_px, right.pupil_px) {
            pupil.extend(epipolar_error_px(cams, l, r));
        }
        for (led, l) in &left.glints {
            if let Some((_, r)) = right.glints.iter().find(|(k, _)| k == led) {
                glint.extend(epipolar_error_px(cams, *l, *r));
            }
        }
        let rays =
            |cam: &calibration::CameraCalibration, f: &EyeFeatures| -> Vec<(usize, Vector3<f64>)> {
                f.glints
                    .iter()
                    .map(|(led, px)| (*led, Vector3::from(cam.ray_world(*px))))
                    .collect()
            };
        let (o1, o2) = (
            Point3::from(cams.left.centre_mm()),
            Point3::from(cams.right.centre_mm()),
        );
        if let (Some(d1), Some(d2)) = (
            centre_line(o1, &leds, &rays(&cams.left, left)),
            centre_line(o2, &leds, &rays(&cams.right, right)),
        ) && let Some(n) = d1.cross(&d2).try_normalize(1e-9)
        {
            gap.push((o2 - o1).dot(&n).abs());
        }
    }
    let report_pupil = stat(pupil);
    let report_glint = stat(glint);
    let report_gap = stat(gap);
    let mut failures = Vec::new();
    if report_pupil.count + report_glint.count == 0 {
        failures.push(
            "no frame with the pupil or a glint seen by both cameras: nothing to check".into(),
        );
    }
    for (what, s) in [("pupil centres", &report_pupil), ("glints", &report_glint)] {
        if s.count > 0 && !(s.median <= limits.epipolar_px) {
            failures.push(format!(
                "the {what} lie {:.2} px (median) off their epipolar lines, limit {:.2} px: a \
                 camera has moved or turned since the calibration",
                s.median, limits.epipolar_px
            ));
        }
    }
    if report_gap.count > 0 && !(report_gap.median <= limits.gap_mm) {
        failures.push(format!(
            "the two cameras' LED planes place the cornea's centre {:.3} mm apart (median), limit \
             {:.3} mm: an LED or a camera is not where the calibration says",
            report_gap.median, limits.gap_mm
        ));
    }
    CheckReport {
        frames: frames.len(),
        pupil_epipolar_px: report_pupil,
        glint_epipolar_px: report_glint,
        line_gap_mm: report_gap,
        limits,
        failures,
    }
}
