//! The walking skeleton's pose: pupil and glint pixels scaled by the nominal magnification
//! (4.8 µm pixels, 50 mm lens, eye at 400 mm). A placeholder for the Guestrin–Eizenman solver
//! of the solver issue; it keeps the contract (no pose without both cameras and both
//! features, reasons when missing) so the gate downstream is exercised for real.

use messages::{
    Conditioning, EyePose, Features, Gaze, GazeSource, Missing, MissingReason, PoseUncertainty,
};

use crate::pairing::Paired;

const MM_PER_PX: f64 = 0.0048 * 400.0 / 50.0;
const EYE_DISTANCE_MM: f64 = 400.0;
const PUPIL_TO_CORNEA_MM: f64 = 4.2;
const CORNEA_TO_ROTATION_MM: f64 = 5.7;
/// The demo's tumour: 10 mm behind the rotation centre on the optic axis.
const TUMOUR_BEHIND_ROTATION_MM: f64 = 10.0;

fn pupil_and_glints(features: &Features) -> Result<([f64; 2], [f64; 2]), MissingReason> {
    let pupil = match &features.pupil {
        Missing::Found(pupil) => pupil.undistorted_centre_px,
        Missing::Missing(reason) => return Err(*reason),
    };
    if features.glints.is_empty() {
        return Err(MissingReason::NoGlints);
    }
    let n = features.glints.len() as f64;
    let mid = features.glints.iter().fold([0.0, 0.0], |acc, g| {
        [
            acc[0] + g.undistorted_centre_px[0] / n,
            acc[1] + g.undistorted_centre_px[1] / n,
        ]
    });
    Ok((pupil, mid))
}

pub fn solve(paired: Paired, now_ns: i64) -> Gaze {
    let (left, right) = match paired {
        Paired::Stereo { left, right } => (left, right),
        Paired::Alone(features) => {
            return Gaze {
                stamp: features.stamp,
                produced_ns: now_ns,
                calibration_id: features.calibration_id,
                source: GazeSource::Stereo,
                pose: Err(MissingReason::NoStereo),
                confidence: 0.0,
            };
        }
    };
    let pose = pupil_and_glints(&left).and_then(|l| Ok((l, pupil_and_glints(&right)?)));
    let pose = pose.map(|((pl, gl), (pr, gr))| {
        let pupil = [(pl[0] + pr[0]) / 2.0 - 640.0, (pl[1] + pr[1]) / 2.0 - 512.0];
        let glint = [(gl[0] + gr[0]) / 2.0 - 640.0, (gl[1] + gr[1]) / 2.0 - 512.0];
        let cornea = [glint[0] * MM_PER_PX, glint[1] * MM_PER_PX, EYE_DISTANCE_MM];
        let tilt = [
            (pupil[0] - glint[0]) * MM_PER_PX / PUPIL_TO_CORNEA_MM,
            (pupil[1] - glint[1]) * MM_PER_PX / PUPIL_TO_CORNEA_MM,
        ];
        let norm = (tilt[0] * tilt[0] + tilt[1] * tilt[1] + 1.0).sqrt();
        let axis = [tilt[0] / norm, tilt[1] / norm, -1.0 / norm];
        let along = |from: [f64; 3], d: f64| {
            [
                from[0] + axis[0] * d,
                from[1] + axis[1] * d,
                from[2] + axis[2] * d,
            ]
        };
        let rotation_centre = along(cornea, -CORNEA_TO_ROTATION_MM);
        EyePose {
            cornea_centre_mm: cornea,
            pupil_centre_mm: along(cornea, PUPIL_TO_CORNEA_MM),
            rotation_centre_mm: rotation_centre,
            optic_axis: axis,
            torsion_deg: 0.0,
            tumour_mm: along(rotation_centre, -TUMOUR_BEHIND_ROTATION_MM),
            tumour_displacement_mm: None,
            rotation_deg: None,
            uncertainty: PoseUncertainty {
                cornea_centre_cov_mm2: [0.01, 0.0, 0.0, 0.01, 0.0, 0.04],
                optic_axis_sigma_deg: 0.5,
                // Torsion is not measured by the skeleton: no constraint at all.
                torsion_sigma_deg: 180.0,
                tumour_displacement_sigma_mm: 0.1,
            },
            conditioning: Conditioning::default(),
        }
    });
    let confidence = if pose.is_ok() { 0.5 } else { 0.0 };
    Gaze {
        stamp: left.stamp,
        produced_ns: now_ns,
        calibration_id: left.calibration_id,
        source: GazeSource::Stereo,
        pose,
        confidence,
    }
}
