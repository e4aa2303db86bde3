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
    /// Buffers that arrived incomplete or failed: counted, never published as frames.
    pub incomplete_frames: u64,
    /// Frames the camera counted that never arrived (gaps in its frame counter).
    pub lost_frames: u64,
    /// Times the camera vanished and the node found it again.
    pub reconnects: u32,
    /// `DeviceTemperature`, when the camera offers it.
    pub temperature_c: Option<f32>,
    /// The LED strobe in force, as the camera holds it.
    pub strobe: Option<StrobeState>,
    /// The camera clock's mapping to the host clock: offset and drift.
    pub clock_offset_ns: i64,
    pub clock_drift_ppm: f64,
}

impl CameraState {
    /// The state of a camera node about to stream: nothing counted yet.
    pub fn starting(
        camera: CameraId,
        backend: String,
        calibration_id: CalibrationId,
        (width_px, height_px): (u32, u32),
        configured_fps: f32,
        exposure_us: u32,
        produced_ns: i64,
    ) -> CameraState {
        CameraState {
            camera,
            status: CameraStatus::Starting,
            backend,
            produced_ns,
            calibration_id,
            last_frame_id: 0,
            frames_published: 0,
            frames_dropped: 0,
            configured_fps,
            measured_fps: 0.0,
            width_px,
            height_px,
            exposure_us,
            incomplete_frames: 0,
            lost_frames: 0,
            reconnects: 0,
            temperature_c: None,
            strobe: None,
            clock_offset_ns: 0,
            clock_drift_ppm: 0.0,
        }
    }
}

/// An LED driven from a camera's output line during exposure (the thesis's PWM duty cycle).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StrobeState {
    /// LineSelector, e.g. `Line1`.
    pub line: String,
    /// LineSource: `ExposureActive` (on for the whole exposure) or `Timer1Active`.
    pub source: String,
    /// TimerDuration with a timer source: the pulse within the exposure.
    pub duration_us: Option<f64>,
}

wire_message!(CameraState);
impl crate::wire::Bounded for CameraState {
    fn check_bounds(&self) -> Result<(), crate::signed::InputError> {
        crate::wire::check_text("backend", &self.backend)?;
        if let Some(strobe) = &self.strobe {
            crate::wire::check_text("strobe line", &strobe.line)?;
            crate::wire::check_text("strobe source", &strobe.source)?;
        }
        Ok(())
    }
}
