//! The treatment plan file (docs/design.md §5): where the tumour is in the eye and how far it may
//! move, in TOML, identified by a content hash ([`PlanId`]) like the calibration.
//!
//! ```toml
//! format = 1
//! # Eye coordinates: origin at the eye's rotation centre, +z the optic axis out of the eye,
//! # +y down and +x to the camera side's right at the reference pose, mm.
//! tumour_eye_mm = [3.0, -2.0, -10.0]
//! tolerance_mm = 1.0        # tumour displacement from its reference position
//! tolerance_deg = 3.0       # eye rotation from the reference orientation
//! settle_ms = 200           # all conditions hold this long before the beam may return
//! # Nodes whose loss inhibits and latches (default: the cameras, detectors, solver and
//! # watchdog of `launch/sim.toml`).
//! required_nodes = ["camera-left", "camera-right", "detector-left", "detector-right", "solver", "watchdog"]
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

pub use messages::PlanId;

use crate::{CalibrationError, FORMAT, content_hash, parse_toml, read_text};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub format: u32,
    pub tumour_eye_mm: [f64; 3],
    pub tolerance_mm: f64,
    pub tolerance_deg: f64,
    pub settle_ms: u32,
    #[serde(default = "default_required_nodes")]
    pub required_nodes: Vec<String>,
    /// Whether the gate may enable on samples solved with the population's eye optics
    /// (no subject calibration, R and K not yet learnt). Off unless the physicist says so.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_uncalibrated_optics: bool,
}

fn is_false(value: &bool) -> bool {
    !*value
}

/// The shortest settle time a plan may give: a breach that flickers must not re-enable
/// the beam between two frames of it.
pub const MIN_SETTLE_MS: u32 = 50;
/// The largest tolerances a plan may give: beyond these no ocular treatment is gated.
pub const MAX_TOLERANCE_MM: f64 = 5.0;
pub const MAX_TOLERANCE_DEG: f64 = 10.0;

fn default_required_nodes() -> Vec<String> {
    [
        "camera-left",
        "camera-right",
        "detector-left",
        "detector-right",
        "solver",
        "watchdog",
    ]
    .map(String::from)
    .to_vec()
}

impl Plan {
    /// Reads and checks a plan file; errors name the file, the line and the field.
    pub fn load(path: &Path) -> Result<Plan, CalibrationError> {
        let (text, file) = read_text(path)?;
        Plan::parse(&text, &file)
    }

    pub fn parse(text: &str, file: &str) -> Result<Plan, CalibrationError> {
        let plan: Plan = parse_toml(text, file)?;
        let invalid = |message: String| CalibrationError::Invalid {
            file: file.to_owned(),
            message,
        };
        if plan.format != FORMAT {
            return Err(invalid(format!(
                "format = {} but this build reads format {FORMAT}",
                plan.format
            )));
        }
        if !plan.tumour_eye_mm.iter().all(|v| v.is_finite())
            || plan.tumour_eye_mm.iter().map(|v| v * v).sum::<f64>().sqrt() > 15.0
        {
            return Err(invalid(format!(
                "tumour_eye_mm = {:?} is not a point inside an eye (within 15 mm of its rotation centre)",
                plan.tumour_eye_mm
            )));
        }
        // Written so that NaN fails too.
        if !(plan.tolerance_mm > 0.0 && plan.tolerance_mm <= MAX_TOLERANCE_MM) {
            return Err(invalid(format!(
                "tolerance_mm = {} must be positive and at most {MAX_TOLERANCE_MM}",
                plan.tolerance_mm
            )));
        }
        if !(plan.tolerance_deg > 0.0 && plan.tolerance_deg <= MAX_TOLERANCE_DEG) {
            return Err(invalid(format!(
                "tolerance_deg = {} must be positive and at most {MAX_TOLERANCE_DEG}",
                plan.tolerance_deg
            )));
        }
        if plan.settle_ms < MIN_SETTLE_MS {
            return Err(invalid(format!(
                "settle_ms = {} is below the minimum of {MIN_SETTLE_MS}",
                plan.settle_ms
            )));
        }
        if let Some(bad) = plan
            .required_nodes
            .iter()
            .find(|n| messages::NodeName::new(n).is_err())
        {
            return Err(invalid(format!(
                "required_nodes: {bad:?} is not a node name"
            )));
        }
        Ok(plan)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    pub fn id(&self) -> PlanId {
        PlanId(content_hash(&self.to_toml()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = "format = 1\ntumour_eye_mm = [3.0, -2.0, -10.0]\ntolerance_mm = 1.0\ntolerance_deg = 3.0\nsettle_ms = 200\n";

    #[test]
    fn a_plan_reads_and_its_id_ignores_formatting() {
        let plan = Plan::parse(EXAMPLE, "plan.toml").unwrap();
        assert_eq!(plan.tumour_eye_mm, [3.0, -2.0, -10.0]);
        let spaced = EXAMPLE.replace(" = ", "   =   ");
        assert_eq!(Plan::parse(&spaced, "p").unwrap().id(), plan.id());
    }

    #[test]
    fn a_bad_field_is_named_with_its_line() {
        let text = EXAMPLE.replace("tolerance_mm = 1.0", "tolerance_mm = \"one\"");
        let e = Plan::parse(&text, "plan.toml").unwrap_err().to_string();
        assert!(e.starts_with("plan.toml:3:"), "{e}");
        for (from, to) in [
            ("settle_ms = 200", "settle_ms = 0"),
            ("settle_ms = 200", "settle_ms = 49"),
            ("tolerance_mm = 1.0", "tolerance_mm = nan"),
            ("tolerance_mm = 1.0", "tolerance_mm = 5.5"),
            ("tolerance_deg = 3.0", "tolerance_deg = inf"),
            ("tolerance_deg = 3.0", "tolerance_deg = 11.0"),
            ("tolerance_deg = 3.0", "tolerance_deg = -1.0"),
        ] {
            let error = Plan::parse(&EXAMPLE.replace(from, to), "p.toml").unwrap_err();
            assert!(
                error.to_string().contains(to.split(' ').next().unwrap()),
                "{to}: {error}"
            );
        }
        let text = EXAMPLE.replace("settle_ms", "settle");
        let e = Plan::parse(&text, "plan.toml").unwrap_err().to_string();
        assert!(e.contains("settle"), "{e}");
        let text = EXAMPLE.replace("-10.0]", "-40.0]");
        let e = Plan::parse(&text, "plan.toml").unwrap_err().to_string();
        assert!(e.contains("inside an eye"), "{e}");
    }
}
