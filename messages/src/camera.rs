use serde::{Deserialize, Serialize};

use crate::frame::CameraId;
use crate::ids::CalibrationId;
use crate::wire::wire_message;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum CameraStatus {
    Starting,
    Streaming,
    /// No frame within two periods.
    Stalled,
    Disconnected,
}

/// A camera node's report of itself, published about twice a second on `camera/<cam>`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CameraState {
    pub camera: CameraId,
    pub status: CameraStatus,
    /// `sim` or `aravis:<device>`.
    pub backend: String,
    pub produced_ns: i64,
    pub calibration_id: CalibrationId,
    pub last_frame_id: u64,
    pub frames_published: u64,
    /// Frames the camera could not hand to shared memory (no free buffer, incomplete buffer).
    pub frames_dropped: u64,
    pub configured_fps: f32,
    pub measured_fps: f32,
    pub width_px: u32,
    pub height_px: u32,
    pub exposure_us: u32,
}

wire_message!(CameraState);
