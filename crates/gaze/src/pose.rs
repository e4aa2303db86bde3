//! From corneal centre, optic axis and torsion to the eye's 6-DOF pose and the tumour.
//!
//! The eye turns about its rotation centre d, `cornea_to_rotation_mm` behind c on the optic
//! axis. Its orientation is written in Fick angles (yaw about the head frame's y, then pitch,
//! then torsion about the optic axis) from a head frame fixed at the reference: z along the
//! reference optic axis, y as close to the world's +y (down) as possible. The plan gives the
//! tumour in eye coordinates (origin d, +z the optic axis out of the eye, +y down at the
//! reference); it is mapped to the world with the current orientation.

use nalgebra::{Matrix3, Rotation3, Unit};

use crate::stereo::{PinholeCamera, Vec3};

/// The subject's eye as the pose needs it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeConstants {
    /// K = |p - c|.
    pub pupil_to_cornea_mm: f64,
    /// |c - d|.
    pub cornea_to_rotation_mm: f64,
}

impl Default for EyeConstants {
    /// Gullstrand–Le Grand-like adult values (the rig's).
    fn default() -> Self {
        EyeConstants {
            pupil_to_cornea_mm: 4.2,
            cornea_to_rotation_mm: 5.7,
        }
    }
}

/// The head frame at the reference: z along `axis`, y as close to world +y as possible.
pub fn head_frame(axis: &Vec3) -> Rotation3<f64> {
    let z = axis.normalize();
    let y = (Vec3::y() - z * z.dot(&Vec3::y())).normalize();
    let x = y.cross(&z);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]))
}

/// Yaw (toward the head frame's +x) and pitch (toward +y, down) of `axis`, degrees.
pub fn fick_angles(head: &Rotation3<f64>, axis: &Vec3) -> (f64, f64) {
    let a = head.inverse() * axis.normalize();
    let pitch = a.y.clamp(-1.0, 1.0).asin();
    let yaw = a.x.atan2(a.z);
    (yaw.to_degrees(), pitch.to_degrees())
}

/// Eye frame -> world for Fick angles and torsion (degrees) from the head frame.
pub fn orientation(head: &Rotation3<f64>, yaw: f64, pitch: f64, torsion: f64) -> Rotation3<f64> {
    let yaw = Rotation3::from_axis_angle(&Vec3::y_axis(), yaw.to_radians());
    let pitch = Rotation3::from_axis_angle(&Vec3::x_axis(), -pitch.to_radians());
    let twist = Rotation3::from_axis_angle(&Vec3::z_axis(), torsion.to_radians());
    head * yaw * pitch * twist
}

/// How far the iris pattern looks turned in `camera`'s image for an eye of `orientation`
/// with its pupil centre at `p`, degrees, measured as a detector does: the angle of the iris
/// points in the pupil ellipse's normalised frame plus their angle in the eye, averaged
/// round the circle and negated (the camera sees the iris mirrored). The iris plane is
/// mapped by the projection's Jacobian at p (the cornea's refraction is close to a
/// similarity there), so only the turn that the oblique view adds is modelled.
pub fn image_iris_rotation_deg(
    camera: &PinholeCamera,
    orientation: &Rotation3<f64>,
    p: &Vec3,
) -> f64 {
    let local = camera.rotation.transpose() * (p - camera.centre);
    let (x, y, z) = (local.x, local.y, local.z);
    let projection = nalgebra::Matrix2x3::new(
        camera.fx / z,
        0.0,
        -camera.fx * x / (z * z),
        0.0,
        camera.fy / z,
        -camera.fy * y / (z * z),
    );
    let plane = nalgebra::Matrix3x2::from_columns(&[
        camera.rotation.transpose() * (orientation * Vec3::x()),
        camera.rotation.transpose() * (orientation * Vec3::y()),
    ]);
    let a = projection * plane;
    // The imaged iris circle is the ellipse a·(cos φ, sin φ): its axes from the SVD.
    let svd = a.svd(true, false);
    let Some(u) = svd.u else {
        return 0.0;
    };
    let theta = u[(1, 0)].atan2(u[(0, 0)]);
    let (sa, sb) = (svd.singular_values[0], svd.singular_values[1].max(1e-12));
    let (st, ct) = theta.sin_cos();
    let (mut sum_sin, mut sum_cos) = (0.0, 0.0);
    for k in 0..36 {
        let phi = k as f64 / 36.0 * std::f64::consts::TAU;
        let w = a * nalgebra::Vector2::new(phi.cos(), phi.sin());
        let (uu, vv) = (w.x * ct + w.y * st, -w.x * st + w.y * ct);
        let psi = (vv / sb).atan2(uu / sa) + theta;
        sum_sin += (psi + phi).sin();
        sum_cos += (psi + phi).cos();
    }
    -sum_sin.atan2(sum_cos).to_degrees()
}

/// `a - b` in degrees, wrapped to [-180, 180).
pub fn angle_difference_deg(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

/// The eye's pose in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub cornea_centre: Vec3,
    pub pupil_centre: Vec3,
    pub rotation_centre: Vec3,
    pub optic_axis: Unit<Vec3>,
    pub torsion_deg: f64,
    /// Eye frame -> world.
    pub orientation: Rotation3<f64>,
    pub tumour: Vec3,
}

/// The pose for corneal centre `c`, optic axis and torsion, from the reference head frame.
pub fn pose(
    eye: &EyeConstants,
    head: &Rotation3<f64>,
    tumour_eye_mm: &Vec3,
    c: &Vec3,
    axis: &Unit<Vec3>,
    torsion_deg: f64,
) -> Pose {
    let (yaw, pitch) = fick_angles(head, axis);
    let orientation = orientation(head, yaw, pitch, torsion_deg);
    let d = c - axis.into_inner() * eye.cornea_to_rotation_mm;
    Pose {
        cornea_centre: *c,
        pupil_centre: c + axis.into_inner() * eye.pupil_to_cornea_mm,
        rotation_centre: d,
        optic_axis: *axis,
        torsion_deg,
        orientation,
        tumour: d + orientation * tumour_eye_mm,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fick_angles_invert_the_orientation() {
        let head = head_frame(&Vec3::new(0.1, -0.3, -1.0));
        for (yaw, pitch, torsion) in [(0.0, 0.0, 0.0), (7.0, -2.0, 1.5), (-12.0, 9.0, -3.0)] {
            let o = orientation(&head, yaw, pitch, torsion);
            let (y, p) = fick_angles(&head, &(o * Vec3::z()));
            assert!(
                (y - yaw).abs() < 1e-9 && (p - pitch).abs() < 1e-9,
                "{y} {p}"
            );
        }
    }

    #[test]
    fn the_imaged_iris_turns_with_torsion() {
        let camera = PinholeCamera {
            centre: Vec3::new(60.0, 0.0, 0.0),
            rotation: Rotation3::from_axis_angle(&Vec3::y_axis(), -0.15).into_inner(),
            fx: 10416.0,
            fy: 10416.0,
            cx: 640.0,
            cy: 512.0,
        };
        let head = head_frame(&Vec3::new(0.05, -0.1, -1.0));
        let p = Vec3::new(2.0, 1.0, 395.0);
        for (yaw, pitch) in [(0.0, 0.0), (7.0, 2.0), (-6.0, -3.0)] {
            let base = image_iris_rotation_deg(&camera, &orientation(&head, yaw, pitch, 0.0), &p);
            let turned = image_iris_rotation_deg(&camera, &orientation(&head, yaw, pitch, 1.5), &p);
            let seen = angle_difference_deg(turned, base);
            assert!((seen - 1.5).abs() < 0.05, "yaw {yaw} pitch {pitch}: {seen}");
        }
    }

    #[test]
    fn at_the_reference_the_eye_frame_is_the_head_frame() {
        let axis = Unit::new_normalize(Vec3::new(0.05, -0.2, -1.0));
        let head = head_frame(&axis);
        let c = Vec3::new(1.0, 2.0, 400.0);
        let p = pose(
            &EyeConstants::default(),
            &head,
            &Vec3::new(0.0, 0.0, -10.0),
            &c,
            &axis,
            0.0,
        );
        // 10 mm behind d on the axis.
        let expected = c - axis.into_inner() * (5.7 + 10.0);
        assert!((p.tumour - expected).norm() < 1e-12);
        assert!((p.orientation.matrix() - head.matrix()).norm() < 1e-12);
    }
}
