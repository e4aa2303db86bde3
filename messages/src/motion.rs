use serde::{Deserialize, Serialize};

use crate::frame::CameraId;
use crate::ids::{CalibrationId, FrameStamp};
use crate::wire::wire_message;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum EyeState {
    Open,
    Closing,
    Closed,
    Opening,
    Unknown,
}

/// Bit flags of what the watchdog saw in a frame.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct MotionFlags(pub u32);

impl MotionFlags {
    pub const BLINK: u32 = 1 << 0;
    pub const SACCADE: u32 = 1 << 1;
    pub const LID_OCCLUSION: u32 = 1 << 2;
    pub const BLUR: u32 = 1 << 3;
    pub const UNDEREXPOSED: u32 = 1 << 4;
    pub const OVEREXPOSED: u32 = 1 << 5;
    pub const FRAMES_DROPPED: u32 = 1 << 6;
    pub const CAMERA_STALLED: u32 = 1 << 7;

    pub fn contains(self, flag: u32) -> bool {
        self.0 & flag == flag
    }

    pub fn insert(&mut self, flag: u32) {
        self.0 |= flag;
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Every flag with its name, in bit order.
    pub const NAMED: [(u32, &'static str); 8] = [
        (Self::BLINK, "blink"),
        (Self::SACCADE, "saccade"),
        (Self::LID_OCCLUSION, "lid_occlusion"),
        (Self::BLUR, "blur"),
        (Self::UNDEREXPOSED, "underexposed"),
        (Self::OVEREXPOSED, "overexposed"),
        (Self::FRAMES_DROPPED, "frames_dropped"),
        (Self::CAMERA_STALLED, "camera_stalled"),
    ];

    /// The names of the flags set, in bit order; unknown bits are ignored.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Self::NAMED
            .into_iter()
            .filter(move |(bit, _)| self.contains(*bit))
            .map(|(_, name)| name)
    }
}

/// The watchdog's verdict on one camera's frame, published on `motion`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Motion {
    pub camera: CameraId,
    pub stamp: FrameStamp,
    pub produced_ns: i64,
    pub calibration_id: CalibrationId,
    pub eye_state: EyeState,
    pub flags: MotionFlags,
    /// Eye-crop angular speed estimate.
    pub angular_speed_deg_s: f32,
    /// Fraction of the reference eye opening that is visible (1 = fully open).
    pub lid_aperture: f32,
    /// Frames missing since the previous one (frame_id gap).
    pub frames_dropped: u32,
    pub confidence: f32,
    /// The window of the frame this verdict read (x, y, width, height; frame pixels). Empty
    /// while the watchdog looks for the eye on whole frames, and in a stall report. The
    /// recorder keeps it in every frame's crop, so that re-processing reads what it read.
    pub watched_px: [u32; 4],
}

wire_message!(Motion);
impl crate::wire::Bounded for Motion {}
