//! Rig layouts: where the cameras, the LEDs, the eye and the fixation light are.
//!
//! - `thesis`: cameras side by side on a horizontal rail, the eye looking at the rig. The gaze
//!   then lies in the plane through the baseline and the eye, where the Guestrin–Eizenman
//!   stereo solution degenerates (docs/design.md §1).
//! - `default`: the right camera sits lower and the fixation light above the rig's axis, so
//!   the treatment gaze stays more than 10° out of that plane.

use nalgebra::Point3;

use calibration::{Calibration, Cameras, FORMAT, Led};

use crate::camera::{Camera, Vec3};

#[derive(Clone, Debug)]
pub struct Layout {
    pub name: String,
    pub cameras: [Camera; 2],
    pub leds: Vec<Point3<f64>>,
    /// Nominal rotation centre of the eye.
    pub eye_centre: Point3<f64>,
    pub fixation: Point3<f64>,
}

const FOCAL_MM: f64 = 50.0;
const PIXEL_MM: f64 = 0.0048;
/// The rig's LEDs are the thesis's (§4-1-1): OSRAM SFH4554 at 1 A DC, 550 mW/sr at 860 nm,
/// a 0.3 x 0.3 mm die, lit all the time (the strobe's worst case).
pub const LED_EMISSION: calibration::eye_safety::Emission = calibration::eye_safety::Emission {
    radiant_intensity_mw_sr: 550.0,
    peak_wavelength_nm: 860.0,
    source_mm: [0.3, 0.3],
    duty_cycle: 1.0,
};
/// A mild, realistic distortion (k1 k2 p1 p2 k3) for each camera.
const DISTORTION: [[f64; 5]; 2] = [
    [-0.05, 0.10, 0.0002, -0.0001, 0.0],
    [-0.04, 0.08, -0.0001, 0.0002, 0.0],
];

impl Layout {
    pub fn named(name: &str) -> Option<Layout> {
        match name {
            "default" => Some(Layout::build(
                name,
                Point3::new(100.0, -60.0, 0.0),
                Point3::new(50.0, 80.0, 0.0),
            )),
            "thesis" => Some(Layout::build(
                name,
                Point3::new(100.0, 0.0, 0.0),
                Point3::new(50.0, 0.0, 0.0),
            )),
            _ => None,
        }
    }

    pub const NAMES: [&'static str; 2] = ["default", "thesis"];

    fn build(name: &str, right: Point3<f64>, fixation: Point3<f64>) -> Layout {
        // The world is the left camera's frame: it looks along +z at the eye.
        let eye_centre = Point3::new(0.0, 0.0, 400.0 + 13.5);
        let cornea_apex = Point3::new(0.0, 0.0, 400.0);
        let mut left = Camera::looking_at(
            Point3::origin(),
            cornea_apex,
            FOCAL_MM,
            PIXEL_MM,
            DISTORTION[0],
        );
        left.rotation = nalgebra::Rotation3::identity();
        let right = Camera::looking_at(right, cornea_apex, FOCAL_MM, PIXEL_MM, DISTORTION[1]);
        let mid = Point3::from((left.centre.coords + right.centre.coords) / 2.0);
        // Two LEDs, one beside each camera, a little below the rail.
        let across = (right.centre - left.centre).normalize();
        let leds = vec![
            mid - across * 65.0 + Vec3::new(0.0, 25.0, 0.0),
            mid + across * 65.0 + Vec3::new(0.0, 25.0, 0.0),
        ];
        Layout {
            name: name.to_owned(),
            cameras: [left, right],
            leds,
            eye_centre,
            fixation,
        }
    }

    /// The rig's true calibration, in the project's calibration file format.
    pub fn calibration(&self) -> Calibration {
        Calibration {
            format: FORMAT,
            cameras: Cameras {
                left: self.cameras[0].to_calibration(),
                right: self.cameras[1].to_calibration(),
            },
            leds: self
                .leds
                .iter()
                .enumerate()
                .map(|(i, p)| Led {
                    name: format!("led{}", i + 1),
                    position_mm: [p.x, p.y, p.z],
                    emission: Some(LED_EMISSION),
                })
                .collect(),
            eye: None,
            subject: None,
        }
    }

    /// Angle of a gaze direction out of the plane through the camera baseline and `eye`.
    pub fn elevation_out_of_baseline_plane_deg(&self, eye: &Point3<f64>, gaze: &Vec3) -> f64 {
        let [a, b] = [&self.cameras[0].centre, &self.cameras[1].centre];
        let normal = (b - a).cross(&(eye - a)).normalize();
        gaze.normalize().dot(&normal).asin().to_degrees().abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_layout_keeps_primary_gaze_out_of_the_baseline_plane() {
        let l = Layout::named("default").unwrap();
        let gaze = l.fixation - l.eye_centre;
        assert!(l.elevation_out_of_baseline_plane_deg(&l.eye_centre, &gaze) > 12.0);
        let t = Layout::named("thesis").unwrap();
        let gaze = t.fixation - t.eye_centre;
        assert!(t.elevation_out_of_baseline_plane_deg(&t.eye_centre, &gaze) < 1e-9);
    }

    #[test]
    fn both_cameras_see_the_eye_near_the_image_centre() {
        for name in Layout::NAMES {
            let l = Layout::named(name).unwrap();
            for cam in &l.cameras {
                let p = cam.project(&l.eye_centre).unwrap();
                assert!(
                    (p.x - 639.5).abs() < 100.0 && (p.y - 511.5).abs() < 100.0,
                    "{name}: {p}"
                );
            }
        }
    }

    /// The rig's LEDs (the thesis's, lit all the time) keep both IEC 62471 limits at the
    /// rig's cornea, with the margins docs/eye-safety.md shows.
    #[test]
    fn the_rigs_leds_are_eye_safe_at_its_eye() {
        for name in Layout::NAMES {
            let l = Layout::named(name).unwrap();
            // The cornea's apex, 13.5 mm in front of the eye's rotation centre.
            let cornea = [l.eye_centre.x, l.eye_centre.y, l.eye_centre.z - 13.5];
            let a = l.calibration().eye_safety(cornea).unwrap();
            println!("{name} layout, cornea at {cornea:?} mm:\n{}", a.table());
            assert!(a.safe(), "{name}:\n{}", a.table());
        }
    }

    #[test]
    fn the_calibration_is_valid() {
        let l = Layout::named("default").unwrap();
        let c = l.calibration();
        calibration::Calibration::parse(&c.to_toml(), "rig").unwrap();
    }
}
