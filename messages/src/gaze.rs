use serde::{Deserialize, Serialize};

use crate::features::MissingReason;
use crate::frame::CameraId;
use crate::ids::{CalibrationId, FrameStamp, PlanId};
use crate::wire::wire_message;

/// How a gaze sample was obtained; a monocular fallback is never passed off as stereo.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum GazeSource {
    Stereo,
    Monocular(CameraId),
}

/// First-order uncertainty of a pose. A scalar sigma of a 2-D or 3-D error is a distance's:
/// the error's length is within 2σ with 95.45 % probability, as a single coordinate is
/// within ±2σ, whatever the shape of its covariance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PoseUncertainty {
    /// Covariance of the corneal centre: xx, xy, xz, yy, yz, zz (mm²).
    pub cornea_centre_cov_mm2: [f64; 6],
    /// Of the angle between the measured and the true optic axis.
    pub optic_axis_sigma_deg: f64,
    pub torsion_sigma_deg: f64,
    /// Of the distance between the measured and the true displacement from the reference.
    pub tumour_displacement_sigma_mm: f64,
}

/// How well the geometry constrains the solution (thesis chapter 5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Conditioning {
    /// Condition number of the stacked plane system M2.
    pub m2_condition: f64,
    /// Angle between the two planes (o_j, v_j, c); near zero the optic axis is ill-defined.
    pub plane_angle_deg: f64,
    pub degenerate: bool,
}

/// The eye's pose in the world (left camera) frame, mm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EyePose {
    pub cornea_centre_mm: [f64; 3],
    pub pupil_centre_mm: [f64; 3],
    pub rotation_centre_mm: [f64; 3],
    /// Unit vector from the corneal centre through the pupil centre.
    pub optic_axis: [f64; 3],
    pub torsion_deg: f64,
    pub tumour_mm: [f64; 3],
    /// Tumour distance from its reference position; `None` before a reference is set.
    pub tumour_displacement_mm: Option<f64>,
    /// Eye rotation from the reference orientation.
    pub rotation_deg: Option<f64>,
    pub uncertainty: PoseUncertainty,
    pub conditioning: Conditioning,
}

/// The solver's output for one stereo frame, published on `gaze`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Gaze {
    pub stamp: FrameStamp,
    pub produced_ns: i64,
    pub calibration_id: CalibrationId,
    /// The plan whose tumour position the pose maps; the arbiter refuses another.
    pub plan_id: PlanId,
    pub source: GazeSource,
    pub pose: Result<EyePose, MissingReason>,
    pub confidence: f32,
    /// The reference epoch both cameras' features carried (0: none).
    pub reference_epoch: u64,
    /// Whether the eye's optics (cornea radius, pupil depth) are the subject's own (from
    /// `calibrate subject`, or learnt) rather than the population's: until then the
    /// uncertainty includes the population's spread.
    pub optics_calibrated: bool,
}

wire_message!(Gaze);
impl crate::wire::Bounded for Gaze {}
