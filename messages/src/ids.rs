use serde::{Deserialize, Serialize};
use std::fmt;

/// Content hash of a calibration file; every message derived from a frame carries it so the
/// arbiter can refuse results computed against another calibration.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct CalibrationId(pub u64);

/// Content hash of a treatment plan file.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct PlanId(pub u64);

impl fmt::Display for CalibrationId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

impl fmt::Display for PlanId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

/// Where a result came from: the stereo frame it derives from, when the middle of its exposure
/// was, and when the camera published it (all on the shared CLOCK_REALTIME, ns). Carried
/// unchanged from features to gaze to gate so every stage's latency is measurable.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct FrameStamp {
    pub frame_id: u64,
    pub capture_ns: i64,
    pub frame_published_ns: i64,
}
