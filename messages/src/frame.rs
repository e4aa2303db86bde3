//! The shared-memory frame: a `#[repr(C)]` header in front of the pixels.

use serde::{Deserialize, Serialize};
use std::fmt;

use crate::ids::CalibrationId;

/// Which camera of the stereo pair. World frame = left camera frame (docs/design.md §5).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
pub enum CameraId {
    Left,
    Right,
}

impl CameraId {
    pub const BOTH: [CameraId; 2] = [CameraId::Left, CameraId::Right];

    pub fn as_str(self) -> &'static str {
        match self {
            CameraId::Left => "left",
            CameraId::Right => "right",
        }
    }

    pub fn index(self) -> usize {
        match self {
            CameraId::Left => 0,
            CameraId::Right => 1,
        }
    }

    pub fn from_index(index: u8) -> Option<CameraId> {
        match index {
            0 => Some(CameraId::Left),
            1 => Some(CameraId::Right),
            _ => None,
        }
    }
}

impl fmt::Display for CameraId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for CameraId {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "left" => Ok(CameraId::Left),
            "right" => Ok(CameraId::Right),
            other => Err(format!(
                "unknown camera {other:?}; expected \"left\" or \"right\""
            )),
        }
    }
}

/// Pixel layout of the bytes after the header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum PixelFormat {
    Mono8 = 1,
}

impl PixelFormat {
    pub fn from_raw(raw: u32) -> Option<PixelFormat> {
        (raw == PixelFormat::Mono8 as u32).then_some(PixelFormat::Mono8)
    }
}

/// Bit flags of a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameFlags(pub u32);

impl FrameFlags {
    /// The frame was rendered by the synthetic rig, not captured by a sensor.
    pub const SYNTHETIC: u32 = 1 << 0;
    /// Some pixels are missing (a real camera's incomplete buffer); never published as good.
    pub const INCOMPLETE: u32 = 1 << 1;
    /// Published by the player from a recording.
    pub const REPLAYED: u32 = 1 << 2;

    pub fn contains(self, flag: u32) -> bool {
        self.0 & flag == flag
    }
}

/// The frame header's type name in shared memory and recordings; a new layout is a new name.
pub const FRAME_HEADER_TYPE: &str = "eyegate.FrameHeader.v1";

/// Header in front of the pixels of every frame in shared memory. Plain old data: every field
/// has a fixed size and the layout is pinned by a test, because peers map it directly.
///
/// The shared-memory service names its type [`FRAME_HEADER_TYPE`], which carries the layout's
/// version, so a peer built with another layout fails to open the service instead of
/// misreading it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C)]
pub struct FrameHeader {
    /// Shared hardware trigger counter: the stereo pairing key.
    pub frame_id: u64,
    /// Middle of the exposure, CLOCK_REALTIME ns.
    pub capture_ns: i64,
    /// When the camera node handed the frame to shared memory, CLOCK_REALTIME ns.
    pub published_ns: i64,
    pub calibration_id: u64,
    pub exposure_us: u32,
    /// Analogue gain in centi-dB, so the header stays integer.
    pub gain_cdb: u32,
    pub width_px: u32,
    pub height_px: u32,
    pub stride_bytes: u32,
    /// A [`PixelFormat`] as `u32`.
    pub pixel_format: u32,
    pub flags: u32,
    /// 0 = left, 1 = right.
    pub camera: u8,
    pub reserved: [u8; 3],
    /// Where the area of interest starts on the sensor: add to pixel coordinates to get
    /// full-sensor coordinates (what the calibration describes).
    pub offset_x_px: u32,
    pub offset_y_px: u32,
}

impl FrameHeader {
    pub fn camera(&self) -> Option<CameraId> {
        CameraId::from_index(self.camera)
    }

    pub fn calibration(&self) -> CalibrationId {
        CalibrationId(self.calibration_id)
    }

    /// Bytes the pixels take after the header.
    pub fn payload_len(&self) -> usize {
        self.stride_bytes as usize * self.height_px as usize
    }
}

impl Default for FrameHeader {
    fn default() -> Self {
        FrameHeader {
            frame_id: 0,
            capture_ns: 0,
            published_ns: 0,
            calibration_id: 0,
            exposure_us: 0,
            gain_cdb: 0,
            width_px: 0,
            height_px: 0,
            stride_bytes: 0,
            pixel_format: PixelFormat::Mono8 as u32,
            flags: 0,
            camera: 0,
            reserved: [0; 3],
            offset_x_px: 0,
            offset_y_px: 0,
        }
    }
}
