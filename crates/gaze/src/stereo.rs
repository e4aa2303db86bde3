//! The linear stereo solution (Guestrin & Eizenman 2006; thesis §3.3 and ch. 5), no subject
//! parameters needed for the corneal centre and the optic axis:
//!
//! - each LED i and camera j give a plane through the camera's nodal point o_j, the LED l_i
//!   and the glint's ray u_ij; the law of reflection puts the corneal centre c in it. The
//!   planes stacked as M2·c = h are solved by least squares;
//! - each camera's plane through o_j, c and the pupil centre's ray v_j contains the optic
//!   axis (refraction keeps p, the refraction point, c and o_j coplanar), so the axis is the
//!   intersection of the two cameras' planes.
//!
//! Rays come from undistorted pixels (the ideal pinhole camera of the calibration).

use nalgebra::{Matrix3, SVD, Unit, Vector3};

use calibration::{Calibration, CameraCalibration};

pub type Vec3 = Vector3<f64>;

/// One camera as the solver needs it: nodal point and pinhole rays.
#[derive(Clone, Copy, Debug)]
pub struct PinholeCamera {
    pub centre: Vec3,
    /// Camera frame -> world.
    pub rotation: Matrix3<f64>,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl PinholeCamera {
    pub fn new(c: &CameraCalibration) -> PinholeCamera {
        let k = c.camera_matrix;
        let r = c.world_from_camera.rotation;
        PinholeCamera {
            centre: Vec3::from(c.world_from_camera.translation_mm),
            rotation: Matrix3::from_fn(|i, j| r[i][j]),
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
        }
    }

    /// The world direction (unit) of the ray through an undistorted pixel.
    pub fn ray(&self, pixel: [f64; 2]) -> Vec3 {
        let local = Vec3::new(
            (pixel[0] - self.cx) / self.fx,
            (pixel[1] - self.cy) / self.fy,
            1.0,
        );
        (self.rotation * local).normalize()
    }
}

/// The rig's fixed geometry: both cameras and the LEDs, in the world (left camera) frame.
#[derive(Clone, Debug)]
pub struct RigGeometry {
    pub cameras: [PinholeCamera; 2],
    pub leds: Vec<Vec3>,
}

impl RigGeometry {
    pub fn new(calibration: &Calibration) -> RigGeometry {
        RigGeometry {
            cameras: [
                PinholeCamera::new(&calibration.cameras.left),
                PinholeCamera::new(&calibration.cameras.right),
            ],
            leds: calibration
                .leds
                .iter()
                .map(|l| Vec3::from(l.position_mm))
                .collect(),
        }
    }
}

/// What the solver takes from one stereo frame: undistorted pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct StereoObservation {
    /// Pupil centre v_j per camera.
    pub pupil_px: [[f64; 2]; 2],
    /// Glints per camera: (LED index, u_ij).
    pub glints_px: [Vec<(usize, [f64; 2])>; 2],
}

/// Why the linear method gives no answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinearFailure {
    /// Fewer than three independent glint planes (e.g. one glint per camera).
    TooFewGlints,
}

/// The linear solution with its conditioning (thesis ch. 5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearSolution {
    pub cornea_centre: Vec3,
    /// Out of the eye, through the pupil.
    pub optic_axis: Unit<Vec3>,
    /// Condition number of the stacked (unit-normal) plane matrix M2.
    pub m2_condition: f64,
    /// Angle between the two planes (o_j, v_j, c), degrees; near 0 the axis is the noise's
    /// (the caller decides: see `Settings::min_plane_angle_deg`).
    pub plane_angle_deg: f64,
}

pub fn solve_linear(
    rig: &RigGeometry,
    observation: &StereoObservation,
) -> Result<LinearSolution, LinearFailure> {
    // Rows n^T c = n^T o_j, one per glint, unit normals so every plane weighs the same.
    let mut rows: Vec<(Vec3, f64)> = Vec::with_capacity(4);
    for (camera, glints) in rig.cameras.iter().zip(&observation.glints_px) {
        for &(led, pixel) in glints {
            let Some(l) = rig.leds.get(led) else {
                continue;
            };
            let n = (l - camera.centre).cross(&camera.ray(pixel));
            let norm = n.norm();
            if norm < 1e-12 {
                continue;
            }
            let n = n / norm;
            rows.push((n, n.dot(&camera.centre)));
        }
    }
    if rows.len() < 3 {
        return Err(LinearFailure::TooFewGlints);
    }
    // Normal equations in 3x3 would square the condition number; SVD of the k x 3 system.
    let m = nalgebra::DMatrix::from_fn(rows.len(), 3, |r, c| rows[r].0[c]);
    let h = nalgebra::DVector::from_fn(rows.len(), |r, _| rows[r].1);
    let svd = SVD::new(m, true, true);
    let (smax, smin) = (svd.singular_values.max(), svd.singular_values.min());
    if smin < 1e-9 * smax {
        return Err(LinearFailure::TooFewGlints);
    }
    let c = svd
        .solve(&h, 0.0)
        .map_err(|_| LinearFailure::TooFewGlints)?;
    let c = Vec3::new(c[0], c[1], c[2]);

    let normals = [0, 1].map(|j| {
        let camera = &rig.cameras[j];
        (c - camera.centre)
            .cross(&camera.ray(observation.pupil_px[j]))
            .normalize()
    });
    let s = normals[0].cross(&normals[1]);
    let sin = s.norm();
    let plane_angle_deg = sin.min(1.0).asin().to_degrees();
    let towards_cameras = (rig.cameras[0].centre + rig.cameras[1].centre) / 2.0 - c;
    // Coinciding planes leave no axis: the caller refuses by the plane angle (0 here).
    let s = if sin < 1e-15 {
        towards_cameras
    } else if s.dot(&towards_cameras) < 0.0 {
        -s
    } else {
        s
    };
    Ok(LinearSolution {
        cornea_centre: c,
        optic_axis: Unit::new_normalize(s),
        m2_condition: smax / smin,
        plane_angle_deg,
    })
}
