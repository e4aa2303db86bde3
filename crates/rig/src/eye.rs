//! The eye model (docs/design.md §1, §7): rotation centre d, corneal sphere (radius R, centre c in
//! front of d), pupil centre p at K from c on the optic axis, a pupil disc in the iris plane,
//! an iris annulus, the eyeball (sclera) sphere, and two eyelids.

use nalgebra::{Point3, Rotation3, Unit};
use serde::{Deserialize, Serialize};

use crate::camera::Vec3;

/// Anatomical constants of the synthetic eye.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EyeModel {
    pub cornea_radius_mm: f64,
    /// Conic constant of the corneal surface: 0 = sphere (the gaze model's assumption),
    /// about -0.26 for a real cornea (model-mismatch tests).
    #[serde(default)]
    pub cornea_asphericity: f64,
    /// |c - d|.
    pub rotation_to_cornea_centre_mm: f64,
    /// K = |p - c|.
    pub pupil_to_cornea_centre_mm: f64,
    pub refractive_index: f64,
    pub iris_radius_mm: f64,
    pub eyeball_radius_mm: f64,
    /// Upper lid margin elevation above the primary gaze direction when open, degrees.
    pub upper_lid_open_deg: f64,
    /// Lower lid margin depression below it when open, degrees.
    pub lower_lid_open_deg: f64,
}

impl Default for EyeModel {
    fn default() -> Self {
        EyeModel {
            cornea_radius_mm: 7.8,
            cornea_asphericity: 0.0,
            rotation_to_cornea_centre_mm: 5.7,
            pupil_to_cornea_centre_mm: 4.2,
            refractive_index: 1.3375,
            iris_radius_mm: 6.0,
            eyeball_radius_mm: 12.0,
            upper_lid_open_deg: 27.0,
            lower_lid_open_deg: 30.0,
        }
    }
}

impl EyeModel {
    /// Distance from c to the limbus plane (where cornea and sclera spheres meet).
    pub fn limbus_offset_mm(&self) -> f64 {
        let (r, s, e) = (
            self.cornea_radius_mm,
            self.rotation_to_cornea_centre_mm,
            self.eyeball_radius_mm,
        );
        // In eye coordinates from d: z² + ρ² = e², (z - s)² + ρ² = r².
        let z = (e * e - r * r + s * s) / (2.0 * s);
        z - s
    }
}

/// The eye's pose and state at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeState {
    /// Rotation centre d in the world, mm.
    pub rotation_centre: Point3<f64>,
    /// Eye frame -> world; the eye frame's +z is the optic axis (out of the eye).
    pub orientation: Rotation3<f64>,
    /// Head frame -> world: the lids live here; +z is the primary gaze direction.
    pub head: Rotation3<f64>,
    pub pupil_radius_mm: f64,
    /// 0 = open, 1 = fully closed.
    pub lid_closure: f64,
    /// Torsion about the optic axis included in `orientation`, degrees (for ground truth).
    pub torsion_deg: f64,
}

/// Points derived from a state.
#[derive(Clone, Copy, Debug)]
pub struct EyeGeometry {
    pub d: Point3<f64>,
    pub c: Point3<f64>,
    pub p: Point3<f64>,
    pub axis: Unit<Vec3>,
    /// Eye-frame x and y in the world (the iris pattern's frame).
    pub iris_x: Vec3,
    pub iris_y: Vec3,
    /// Normals of the lid planes (through d, in the head frame): a point X is covered by a
    /// lid when (X - d) · normal > 0.
    pub upper_lid: Vec3,
    pub lower_lid: Vec3,
}

impl EyeState {
    pub fn geometry(&self, model: &EyeModel) -> EyeGeometry {
        let axis = Unit::new_normalize(self.orientation * Vec3::z());
        let d = self.rotation_centre;
        let c = d + axis.into_inner() * model.rotation_to_cornea_centre_mm;
        let p = c + axis.into_inner() * model.pupil_to_cornea_centre_mm;
        let (upper, lower) = lid_angles(model, self.lid_closure);
        let (su, cu) = upper.to_radians().sin_cos();
        let (sl, cl) = lower.to_radians().sin_cos();
        EyeGeometry {
            d,
            c,
            p,
            axis,
            iris_x: self.orientation * Vec3::x(),
            iris_y: self.orientation * Vec3::y(),
            upper_lid: self.head * Vec3::new(0.0, -cu, -su),
            lower_lid: self.head * Vec3::new(0.0, cl, -sl),
        }
    }
}

/// Upper lid margin elevation and lower lid margin depression (degrees) for a closure.
/// Closing lowers the upper lid until it passes the lower one.
pub fn lid_angles(model: &EyeModel, closure: f64) -> (f64, f64) {
    let closure = closure.clamp(0.0, 1.0);
    let travel = model.upper_lid_open_deg + model.lower_lid_open_deg + 6.0;
    (
        model.upper_lid_open_deg - closure * travel,
        model.lower_lid_open_deg,
    )
}

impl EyeGeometry {
    /// Whether a lid covers the eye-surface point `x`.
    pub fn lid_covers(&self, x: &Point3<f64>) -> bool {
        let v = x - self.d;
        v.dot(&self.upper_lid) > 0.0 || v.dot(&self.lower_lid) > 0.0
    }
}

/// The head frame at `d` looking at `fixation`: +z toward the fixation point (primary
/// gaze), +y as close to the world's +y (down) as possible.
pub fn head_frame(d: &Point3<f64>, fixation: &Point3<f64>) -> Rotation3<f64> {
    let z = (fixation - d).normalize();
    let y = (Vec3::y() - z * z.dot(&Vec3::y())).normalize();
    let x = y.cross(&z);
    Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]))
}

/// Eye orientation from the head frame: `yaw_deg` to the eye's +x (head frame), `pitch_deg`
/// downward (+y), then `torsion_deg` about the optic axis.
pub fn orientation(
    head: &Rotation3<f64>,
    yaw_deg: f64,
    pitch_deg: f64,
    torsion_deg: f64,
) -> Rotation3<f64> {
    let yaw = Rotation3::from_axis_angle(&Vec3::y_axis(), yaw_deg.to_radians());
    let pitch = Rotation3::from_axis_angle(&Vec3::x_axis(), -pitch_deg.to_radians());
    let twist = Rotation3::from_axis_angle(&Vec3::z_axis(), torsion_deg.to_radians());
    head * yaw * pitch * twist
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limbus_lies_between_pupil_plane_and_apex() {
        let m = EyeModel::default();
        let limbus = m.limbus_offset_mm();
        assert!(
            limbus > m.pupil_to_cornea_centre_mm && limbus < m.cornea_radius_mm,
            "{limbus}"
        );
    }

    #[test]
    fn primary_gaze_points_at_the_fixation_light_and_yaw_turns_it() {
        let d = Point3::new(0.0, 0.0, 400.0);
        let f = Point3::new(50.0, 80.0, 0.0);
        let head = head_frame(&d, &f);
        let axis = orientation(&head, 0.0, 0.0, 0.0) * Vec3::z();
        assert!((axis - (f - d).normalize()).norm() < 1e-12);
        let turned = orientation(&head, 10.0, 0.0, 0.0) * Vec3::z();
        assert!((turned.angle(&axis).to_degrees() - 10.0).abs() < 1e-9);
        let down = orientation(&head, 0.0, 5.0, 0.0) * Vec3::z();
        assert!((down - axis).dot(&(head * Vec3::y())) > 0.0);
    }

    #[test]
    fn closed_lids_cover_the_pupil_and_open_lids_do_not() {
        let m = EyeModel::default();
        let d = Point3::new(0.0, 0.0, 400.0);
        let head = head_frame(&d, &Point3::new(50.0, 80.0, 0.0));
        let mut state = EyeState {
            rotation_centre: d,
            orientation: orientation(&head, 0.0, 0.0, 0.0),
            head,
            pupil_radius_mm: 2.0,
            lid_closure: 0.0,
            torsion_deg: 0.0,
        };
        let g = state.geometry(&m);
        assert!(!g.lid_covers(&g.p));
        state.lid_closure = 1.0;
        let g = state.geometry(&m);
        assert!(g.lid_covers(&g.p));
    }
}
