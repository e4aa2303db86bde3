//! The `sim` backend's trigger: one frame per period on a grid of the shared clock, so both
//! camera processes give the same `frame_id` to the same instant, like a shared hardware
//! trigger.

use std::time::Duration;

use messages::{CalibrationId, CameraState, CameraStatus, FrameFlags, FrameHeader, HealthState};
use nodekit::{Shutdown, realtime_ns};
use transport::Aoi;

use crate::node::{Captured, Frames, Source};
use crate::sim::SimEye;

/// The synthetic rig as a [`Source`], triggered on the shared clock's grid.
pub struct Paced {
    eye: SimEye,
    fps: f64,
    exposure_us: u32,
    period_ns: i64,
    half_exposure_ns: i64,
    /// The next trigger instant's place on the grid, once streaming.
    next_id: Option<u64>,
}

impl Paced {
    pub fn new(eye: SimEye, fps: f64, exposure_us: u32) -> Paced {
        Paced {
            eye,
            fps,
            exposure_us,
            period_ns: (1e9 / fps).round() as i64,
            half_exposure_ns: i64::from(exposure_us) * 500,
            next_id: None,
        }
    }
}

impl Source for Paced {
    fn backend(&self) -> String {
        "sim".into()
    }

    fn aoi(&self) -> Aoi {
        self.eye.aoi()
    }

    fn calibration_id(&self) -> CalibrationId {
        self.eye.calibration_id()
    }

    fn fps(&self) -> f64 {
        self.fps
    }

    fn exposure_us(&self) -> u32 {
        self.exposure_us
    }

    fn capture(
        &mut self,
        frames: &mut Frames<'_>,
        state: &mut CameraState,
        _shutdown: &Shutdown,
    ) -> anyhow::Result<Captured> {
        let period_ns = self.period_ns;
        let next_id = match self.next_id {
            Some(id) => id,
            None => {
                let geometry = self.eye.aoi().geometry();
                eprintln!(
                    "camera {}: sim backend, {}x{} Mono8 at {} fps on {}",
                    state.camera,
                    geometry.width_px,
                    geometry.height_px,
                    self.fps,
                    frames.service()
                );
                (realtime_ns() / period_ns) as u64 + 1
            }
        };
        let capture_ns = next_id as i64 * period_ns;
        let ready_ns = capture_ns + self.half_exposure_ns;
        let now = realtime_ns();
        if ready_ns > now {
            std::thread::sleep(Duration::from_nanos((ready_ns - now) as u64));
        }
        let aoi = self.eye.aoi();
        let header = FrameHeader {
            frame_id: next_id,
            capture_ns,
            exposure_us: self.exposure_us,
            flags: FrameFlags::SYNTHETIC,
            offset_x_px: aoi.offset_x_px,
            offset_y_px: aoi.offset_y_px,
            calibration_id: self.eye.calibration_id().0,
            ..FrameHeader::default()
        };
        let eye = &mut self.eye;
        frames.publish(header, |pixels| eye.fill(next_id, capture_ns, pixels))?;
        state.status = CameraStatus::Streaming;
        state.last_frame_id = next_id;

        // A late loop skips trigger instants rather than bunching frames; skipped ones count
        // as dropped, exactly as a real camera's missed triggers would.
        let due = (realtime_ns() - self.half_exposure_ns) / period_ns;
        let following = next_id + 1;
        let next = following.max(due as u64 + 1);
        state.frames_dropped += next - following;
        self.next_id = Some(next);
        Ok(Captured::Frame { capture_ns })
    }

    fn health(&self, _state: &CameraState) -> HealthState {
        HealthState::Ok
    }

    fn health_detail(&self, state: &CameraState) -> String {
        format!("{} triggers missed", state.frames_dropped)
    }

    fn set_strobe(&mut self, _duration_us: u32) -> Result<Option<messages::StrobeState>, String> {
        Err("the synthetic rig has no strobe line".into())
    }
}
