use serde::{Deserialize, Serialize};

use crate::frame::CameraId;
use crate::ids::{CalibrationId, FrameStamp};
use crate::wire::wire_message;

/// Why a feature is absent. A missing feature is reported, never replaced by a guess.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum MissingReason {
    NoPupil,
    EyeClosed,
    /// Too much of the boundary is hidden by a lid.
    Occluded,
    OutOfFrame,
    LowContrast,
    NoGlints,
    OneGlint,
    /// Torsion needs a reference signature, and none was captured yet.
    NoReference,
    /// The frame could not be processed (wrong format, incomplete buffer).
    BadFrame,
    /// The other camera's features of the same frame never arrived.
    NoStereo,
    /// The geometry does not determine the value (e.g. optic axis in the baseline plane).
    DegenerateGeometry,
    /// An input did not decode: what it would have said is unknown.
    BadInput,
}

/// A measured value, or the reason it is missing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum Missing<T> {
    Found(T),
    Missing(MissingReason),
}

impl<T> Missing<T> {
    pub fn found(&self) -> Option<&T> {
        match self {
            Missing::Found(value) => Some(value),
            Missing::Missing(_) => None,
        }
    }
}

/// An ellipse in image coordinates (pixels, origin at the centre of the top-left pixel).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Ellipse {
    pub centre_px: [f64; 2],
    /// Semi-major, semi-minor.
    pub semi_axes_px: [f64; 2],
    /// Angle of the major axis from the image x axis.
    pub angle_deg: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Pupil {
    pub ellipse: Ellipse,
    /// Covariance of the ellipse centre: xx, xy, yy (px²).
    pub centre_cov_px2: [f64; 3],
    /// Centre with lens distortion removed (pixels of the ideal pinhole camera).
    pub undistorted_centre_px: [f64; 2],
    /// Sub-pixel boundary points kept by the fit, for the solver's refined model.
    pub boundary_px: Vec<[f32; 2]>,
    pub confidence: f32,
}

/// A corneal reflection of one LED.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Glint {
    /// Index into the calibration's LED list.
    pub led: u8,
    pub centre_px: [f64; 2],
    pub undistorted_centre_px: [f64; 2],
    /// xx, xy, yy (px²).
    pub centre_cov_px2: [f64; 3],
    pub confidence: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TorsionSample {
    /// Iris rotation about the optic axis against the reference signature.
    pub torsion_deg: f64,
    pub sigma_deg: f64,
    pub confidence: f32,
}

/// One camera's features of one frame, published on `features/<cam>`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Features {
    pub camera: CameraId,
    pub stamp: FrameStamp,
    pub produced_ns: i64,
    /// Time spent on this frame inside the detector.
    pub processing_ns: u32,
    pub calibration_id: CalibrationId,
    pub pupil: Missing<Pupil>,
    /// Zero, one or two glints; `glints_missing` says why fewer than all LEDs were seen.
    pub glints: Vec<Glint>,
    pub glints_missing: Option<MissingReason>,
    pub torsion: Missing<TorsionSample>,
    /// The arbiter's reference epoch the torsion is measured against (0: none yet).
    pub reference_epoch: u64,
}

wire_message!(Features);

/// More boundary points than this is refused before any work (the fit keeps fewer).
pub const MAX_BOUNDARY_POINTS: usize = 256;
/// More glints than this is refused by the decoder; the solver refuses more than the
/// calibration's LEDs.
pub const MAX_GLINTS: usize = 8;

impl crate::wire::Bounded for Features {
    const MAX_BYTES: usize = 8192;
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        let out = |what, detail| Err(crate::signed::InputError::OutOfBounds { what, detail });
        if let Missing::Found(pupil) = &self.pupil
            && pupil.boundary_px.len() > MAX_BOUNDARY_POINTS
        {
            return out(
                "boundary points",
                format!(
                    "{} (at most {MAX_BOUNDARY_POINTS})",
                    pupil.boundary_px.len()
                ),
            );
        }
        if self.glints.len() > MAX_GLINTS {
            return out(
                "glints",
                format!("{} (at most {MAX_GLINTS})", self.glints.len()),
            );
        }
        Ok(())
    }
}
