//! The calibration file (docs/design.md §5): both cameras (intrinsics, distortion, resolution, pixel
//! size, pose in the world), the LED positions and optional subject eye parameters, in TOML.
//! It is identified by a content hash, [`CalibrationId`], that every message carries.
//!
//! World frame = the left camera's frame, OpenCV convention (x right, y down, z forward), mm.
//! Every reader and writer of the file uses these types, so the names exist once.

pub mod eye_safety;
pub mod lens;
pub mod plan;
pub mod subject;

use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use messages::CalibrationId;

/// The format version written in the file as `format = 1`.
pub const FORMAT: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub format: u32,
    pub cameras: Cameras,
    pub leds: Vec<Led>,
    /// Subject parameters, when a subject calibration provided them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eye: Option<EyeParameters>,
    /// The subject's visual axis, for the point of gaze (never used for gating).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subject: Option<subject::VisualAxis>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cameras {
    pub left: CameraCalibration,
    pub right: CameraCalibration,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    pub resolution_px: [u32; 2],
    pub pixel_size_mm: f64,
    /// [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels.
    pub camera_matrix: [[f64; 3]; 3],
    /// k1 k2 p1 p2 k3 (OpenCV order).
    pub distortion: [f64; 5],
    pub world_from_camera: RigidTransform,
}

/// x_world = rotation · x_camera + translation_mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidTransform {
    pub rotation: [[f64; 3]; 3],
    pub translation_mm: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Led {
    pub name: String,
    pub position_mm: [f64; 3],
    /// What it emits, for the eye-safety check (`eyegate calibrate eye-safety`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub emission: Option<eye_safety::Emission>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EyeParameters {
    pub cornea_radius_mm: f64,
    pub pupil_to_cornea_centre_mm: f64,
    pub refractive_index: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}")]
    Parse {
        file: String,
        line: usize,
        message: String,
    },
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
}

impl Calibration {
    /// Reads and checks a calibration file; errors name the file, the line and the field.
    pub fn load(path: &Path) -> Result<Calibration, CalibrationError> {
        let (text, file) = read_text(path)?;
        Calibration::parse(&text, &file)
    }

    /// Parses the text of a calibration file; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Calibration, CalibrationError> {
        let calibration = Calibration::parse_cameras(text, file)?;
        calibration
            .check_leds()
            .map_err(|message| CalibrationError::Invalid {
                file: file.to_owned(),
                message,
            })?;
        Ok(calibration)
    }

    /// Reads a calibration whose LEDs may still be missing: the cameras' step of a
    /// calibration writes one, the LEDs' step completes it.
    pub fn load_cameras(path: &Path) -> Result<Calibration, CalibrationError> {
        let (text, file) = read_text(path)?;
        Calibration::parse_cameras(&text, &file)
    }

    pub fn parse_cameras(text: &str, file: &str) -> Result<Calibration, CalibrationError> {
        let calibration: Calibration = parse_toml(text, file)?;
        calibration
            .check_cameras()
            .map_err(|message| CalibrationError::Invalid {
                file: file.to_owned(),
                message,
            })?;
        Ok(calibration)
    }

    fn check_leds(&self) -> Result<(), String> {
        if self.leds.len() < 2 {
            return Err(format!(
                "leds: the gaze model needs at least 2 LEDs, the file has {} (run `eyegate \
                 calibrate leds`)",
                self.leds.len()
            ));
        }
        for led in &self.leds {
            if let Some(emission) = &led.emission {
                emission
                    .check()
                    .map_err(|message| format!("leds.{}.emission: {message}", led.name))?;
            }
        }
        Ok(())
    }

    /// The LEDs against the eye-safety limits for a cornea at `eye_mm` (world, mm).
    pub fn eye_safety(
        &self,
        eye_mm: [f64; 3],
    ) -> Result<eye_safety::Assessment, eye_safety::SafetyError> {
        let leds: Vec<_> = self
            .leds
            .iter()
            .map(|l| (l.name.clone(), l.position_mm, l.emission))
            .collect();
        eye_safety::assess(&leds, eye_mm)
    }

    fn check_cameras(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!(
                "format = {} but this build reads format {FORMAT}",
                self.format
            ));
        }
        for (name, camera) in [("left", &self.cameras.left), ("right", &self.cameras.right)] {
            let k = camera.camera_matrix;
            if !(k[0][0] > 0.0 && k[1][1] > 0.0 && k[2] == [0.0, 0.0, 1.0]) {
                return Err(format!(
                    "cameras.{name}.camera_matrix is not a camera matrix: {k:?}"
                ));
            }
            if camera.resolution_px.contains(&0) || !(camera.pixel_size_mm > 0.0) {
                return Err(format!(
                    "cameras.{name}: resolution and pixel size must be positive"
                ));
            }
            let r = camera.world_from_camera.rotation;
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..3).map(|n| r[n][i] * r[n][j]).sum();
                    let expected = if i == j { 1.0 } else { 0.0 };
                    if (dot - expected).abs() > 1e-6 {
                        return Err(format!(
                            "cameras.{name}.world_from_camera.rotation is not a rotation"
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The file's text as this build writes it.
    pub fn to_toml(&self) -> String {
        // Plain structs of numbers and strings always serialise.
        toml::to_string(self).unwrap_or_default()
    }

    /// The content hash: of the canonical text, so formatting does not change the id.
    pub fn id(&self) -> CalibrationId {
        CalibrationId(content_hash(&self.to_toml()))
    }
}

/// A file's text and its name for errors.
pub(crate) fn read_text(path: &Path) -> Result<(String, String), CalibrationError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Read {
        file: file.clone(),
        source,
    })?;
    Ok((text, file))
}

/// Deserialises a project TOML file; errors name `file`, the line and the field.
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    file: &str,
) -> Result<T, CalibrationError> {
    toml::from_str(text).map_err(|e| {
        let (line, message) = toml_error_at(text, &e);
        CalibrationError::Parse {
            file: file.to_owned(),
            line,
            message,
        }
    })
}

/// The first 8 bytes of the SHA-256 of a file's canonical text: the ids of calibration and plan.
pub(crate) fn content_hash(canonical: &str) -> u64 {
    let digest = Sha256::digest(canonical.as_bytes());
    let mut first = [0u8; 8];
    first.copy_from_slice(&digest[..8]);
    u64::from_be_bytes(first)
}

/// The line (1-based) a TOML error points at and its message on one line: how every TOML
/// file of the project (calibration, scenarios) reports where it is wrong.
pub fn toml_error_at(text: &str, error: &toml::de::Error) -> (usize, String) {
    let offset = error.span().map_or(0, |s| s.start).min(text.len());
    let line = text[..offset].matches('\n').count() + 1;
    (line, error.message().trim().replace('\n', " "))
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"format = 1
[cameras.left]
resolution_px = [1280, 1024]
pixel_size_mm = 0.0048
camera_matrix = [[10417.0, 0.0, 639.5], [0.0, 10417.0, 511.5], [0.0, 0.0, 1.0]]
distortion = [-0.05, 0.10, 0.0002, -0.0001, 0.0]
world_from_camera = { rotation = [[1,0,0],[0,1,0],[0,0,1]], translation_mm = [0, 0, 0] }
[cameras.right]
resolution_px = [1280, 1024]
pixel_size_mm = 0.0048
camera_matrix = [[10417.0, 0.0, 639.5], [0.0, 10417.0, 511.5], [0.0, 0.0, 1.0]]
distortion = [-0.05, 0.10, 0.0002, -0.0001, 0.0]
world_from_camera = { rotation = [[1,0,0],[0,1,0],[0,0,1]], translation_mm = [100, 0, 0] }
[[leds]]
name = "led1"
position_mm = [-30.0, 20.0, 0.0]
[[leds]]
name = "led2"
position_mm = [130.0, 20.0, 0.0]
[eye]
cornea_radius_mm = 7.8
pupil_to_cornea_centre_mm = 4.2
refractive_index = 1.3375
"#;

    #[test]
    fn the_design_example_loads_and_round_trips_with_the_same_id() {
        let c = Calibration::parse(EXAMPLE, "example.toml").unwrap();
        assert_eq!(c.leds.len(), 2);
        let again = Calibration::parse(&c.to_toml(), "again.toml").unwrap();
        assert_eq!(again, c);
        assert_eq!(again.id(), c.id());
    }

    #[test]
    fn a_changed_value_changes_the_id() {
        let a = Calibration::parse(EXAMPLE, "a").unwrap();
        let b = Calibration::parse(&EXAMPLE.replace("130.0", "130.1"), "b").unwrap();
        assert_ne!(a.id(), b.id());
    }

    #[test]
    fn errors_name_the_file_line_and_field() {
        let e = Calibration::parse(&EXAMPLE.replace("pixel_size_mm = 0.0048\ncamera_matrix = [[10417.0, 0.0, 639.5], [0.0, 10417.0, 511.5], [0.0, 0.0, 1.0]]\ndistortion = [-0.05, 0.10, 0.0002, -0.0001, 0.0]\nworld_from_camera = { rotation = [[1,0,0],[0,1,0],[0,0,1]], translation_mm = [100", "pixel_size_mm = 0.0048\ndistortion = [-0.05, 0.10, 0.0002, -0.0001, 0.0]\nworld_from_camera = { rotation = [[1,0,0],[0,1,0],[0,0,1]], translation_mm = [100"), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:"), "{e}");
        assert!(e.contains("missing field `camera_matrix`"), "{e}");
        let e = Calibration::parse(
            &EXAMPLE.replace("name = \"led2\"", "nam = \"led2\""),
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("c.toml:18:") && e.contains("unknown field `nam`"),
            "{e}"
        );
        let e = Calibration::parse(
            &EXAMPLE.replace(
                "[[1,0,0],[0,1,0],[0,0,1]], translation_mm = [100",
                "[[1,0,0],[0,2,0],[0,0,1]], translation_mm = [100",
            ),
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("cameras.right.world_from_camera.rotation is not a rotation"),
            "{e}"
        );
    }
}
