//! Frame sizes: the one size a channel carries, and a camera's area of interest.

/// The one frame size a channel carries (Mono8, rows packed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameGeometry {
    pub width_px: u32,
    pub height_px: u32,
}

impl FrameGeometry {
    pub const FULL: FrameGeometry = FrameGeometry {
        width_px: 1280,
        height_px: 1024,
    };

    pub fn frame_bytes(self) -> usize {
        self.width_px as usize * self.height_px as usize
    }

    /// The service attribute that makes peers of another size refuse to connect.
    pub(crate) fn attribute(self) -> String {
        format!("{}x{}/mono8", self.width_px, self.height_px)
    }
}

/// A camera's area of interest: the frame size on the channel and where it sits on the
/// sensor. Written `1280x1024` (full frame) or `640x480+320+272` (width x height + x + y).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Aoi {
    pub width_px: u32,
    pub height_px: u32,
    pub offset_x_px: u32,
    pub offset_y_px: u32,
}

impl Aoi {
    pub const FULL: Aoi = Aoi {
        width_px: 1280,
        height_px: 1024,
        offset_x_px: 0,
        offset_y_px: 0,
    };

    pub fn geometry(self) -> FrameGeometry {
        FrameGeometry {
            width_px: self.width_px,
            height_px: self.height_px,
        }
    }
}

impl std::str::FromStr for Aoi {
    type Err = String;

    fn from_str(text: &str) -> Result<Aoi, String> {
        let bad =
            || format!("{text:?} is not an area of interest like 1280x1024 or 640x480+320+272");
        let mut parts = text.split('+');
        let size = parts.next().ok_or_else(bad)?;
        let (w, h) = size.split_once('x').ok_or_else(bad)?;
        let number = |s: &str| s.trim().parse::<u32>().map_err(|_| bad());
        let aoi = Aoi {
            width_px: number(w)?,
            height_px: number(h)?,
            offset_x_px: parts.next().map(number).transpose()?.unwrap_or(0),
            offset_y_px: parts.next().map(number).transpose()?.unwrap_or(0),
        };
        if parts.next().is_some() || aoi.width_px < 16 || aoi.height_px < 16 {
            return Err(bad());
        }
        if aoi.offset_x_px + aoi.width_px > Aoi::FULL.width_px
            || aoi.offset_y_px + aoi.height_px > Aoi::FULL.height_px
        {
            return Err(format!("{text:?} does not fit the 1280x1024 sensor"));
        }
        Ok(aoi)
    }
}
