//! The subject's visual axis: the line of sight through the cornea's centre, offset from the
//! optic axis by the angles (alpha, beta) of Guestrin and Eizenman (2006). Point of gaze is
//! where it meets a target plane. Gating never uses it: the optic axis is what the gaze model
//! measures without a subject calibration.
//!
//! Convention (world = left camera frame, the eye looking back toward the cameras, -z): an
//! axis of unit direction w has horizontal angle θ = atan2(w.x, -w.z) and vertical angle
//! φ = asin(w.y); the visual axis has θ + alpha and φ + beta: alpha turns it toward world +x,
//! beta toward world +y (down).

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisualAxis {
    /// (alpha, beta), degrees.
    pub offset_deg: [f64; 2],
}

/// (θ, φ) of a direction, radians.
pub fn angles(w: [f64; 3]) -> (f64, f64) {
    let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let w = w.map(|x| x / n);
    (w[0].atan2(-w[2]), w[1].clamp(-1.0, 1.0).asin())
}

/// The unit direction of angles (θ, φ), radians.
pub fn direction(theta: f64, phi: f64) -> [f64; 3] {
    [phi.cos() * theta.sin(), phi.sin(), -phi.cos() * theta.cos()]
}

impl VisualAxis {
    /// The visual axis's direction for an optic axis direction `optic` (out of the eye).
    pub fn direction(&self, optic: [f64; 3]) -> [f64; 3] {
        let (theta, phi) = angles(optic);
        direction(
            theta + self.offset_deg[0].to_radians(),
            phi + self.offset_deg[1].to_radians(),
        )
    }

    /// Where the visual axis from the cornea's centre `c` meets the plane z = `plane_z_mm`
    /// (a fixation panel facing the eye), or `None` if it points away.
    pub fn point_of_gaze(&self, c: [f64; 3], optic: [f64; 3], plane_z_mm: f64) -> Option<[f64; 3]> {
        let v = self.direction(optic);
        let t = (plane_z_mm - c[2]) / v[2];
        (t > 0.0 && t.is_finite()).then(|| [c[0] + t * v[0], c[1] + t * v[1], plane_z_mm])
    }
}

/// One fixation target of a subject calibration and the stereo images of the eye on it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub name: String,
    /// World (left camera frame), mm.
    pub position_mm: [f64; 3],
    /// File names in the left/ and right/ folders.
    pub images: Vec<String>,
}

/// The targets file (`targets.toml`) of `eyegate calibrate subject`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Targets {
    #[serde(rename = "target")]
    pub targets: Vec<Target>,
}

impl Targets {
    pub fn load(path: &std::path::Path) -> Result<Targets, crate::CalibrationError> {
        let (text, file) = crate::read_text(path)?;
        let targets: Targets = crate::parse_toml(&text, &file)?;
        if targets.targets.len() < 2 {
            return Err(crate::CalibrationError::Invalid {
                file,
                message: format!(
                    "{} target(s): a visual axis needs fixations on 2 or more (9 recommended)",
                    targets.targets.len()
                ),
            });
        }
        Ok(targets)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_and_direction_invert_and_zero_offset_is_the_optic_axis() {
        for w in [[0.1, -0.2, -0.97], [0.0, 0.0, -1.0], [-0.3, 0.05, -0.9]] {
            let (t, p) = angles(w);
            let d = direction(t, p);
            let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
            for i in 0..3 {
                assert!((d[i] - w[i] / n).abs() < 1e-12);
            }
            let none = VisualAxis {
                offset_deg: [0.0, 0.0],
            };
            let v = none.direction(w);
            for i in 0..3 {
                assert!((v[i] - w[i] / n).abs() < 1e-12);
            }
        }
        // alpha turns toward +x.
        let a = VisualAxis {
            offset_deg: [5.0, 0.0],
        };
        let v = a.direction([0.0, 0.0, -1.0]);
        assert!((v[0] - 5f64.to_radians().sin()).abs() < 1e-12 && v[1].abs() < 1e-12);
        let g = a
            .point_of_gaze([0.0, 0.0, 400.0], [0.0, 0.0, -1.0], 0.0)
            .unwrap();
        assert!((g[0] - 400.0 * 5f64.to_radians().tan()).abs() < 1e-9);
    }
}
