use serde::{Deserialize, Serialize};

use crate::frame::CameraId;
use crate::ids::FrameStamp;
use crate::wire::wire_message;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum PreviewEncoding {
    Mono8,
    Png,
    Jpeg,
}

/// A small, low-rate picture of a camera for the control room, published on `preview/<cam>`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Preview {
    pub camera: CameraId,
    pub stamp: FrameStamp,
    pub width_px: u32,
    pub height_px: u32,
    /// Full-frame pixels per preview pixel.
    pub scale: u32,
    /// Sensor position of the preview's top-left corner (an area of interest's offset), so
    /// features in sensor pixels can be drawn over it.
    pub offset_px: [u32; 2],
    pub encoding: PreviewEncoding,
    pub data: Vec<u8>,
}

wire_message!(Preview);
impl crate::wire::Bounded for Preview {
    const MAX_BYTES: usize = crate::signed::MAX_SEALED_BYTES;
}
