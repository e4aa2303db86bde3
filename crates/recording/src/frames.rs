//! The recorded frames rebuilt, in trigger order: per camera the newest whole frame with
//! each eye crop laid over it. The player publishes them into shared memory; re-processing
//! hands them to the detector and the watchdog in process.

use std::collections::BTreeMap;

use messages::{CameraId, Names};

use crate::image::{ImageError, Pixels};
use crate::layout::{self, Channels, FrameKind, FrameRecord, TranscodeError};

/// Frames held back to put both cameras in trigger order: more than the recorder's two
/// camera threads can be apart.
const REORDER_FRAMES: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("{topic}: {source}")]
    Header {
        topic: String,
        #[source]
        source: TranscodeError,
    },
    #[error("image of camera {camera}'s frame {frame_id}: {source}")]
    Image {
        camera: CameraId,
        frame_id: u64,
        #[source]
        source: ImageError,
    },
    #[error("camera {camera}: the frame size changed within the recording")]
    SizeChanged { camera: CameraId },
    #[error(
        "camera {camera}: frame {frame_id}'s window {window:?} is outside its {width}x{height} frame"
    )]
    Window {
        camera: CameraId,
        frame_id: u64,
        window: [u32; 4],
        width: u32,
        height: u32,
    },
}

/// One camera's frame as rebuilt: its record and its pixels (the whole frame, row-major,
/// `record.frame_width_px` wide).
pub struct Frame<'a> {
    pub record: FrameRecord,
    pub pixels: &'a [u8],
}

struct Canvas {
    pixels: Vec<u8>,
    width: u32,
    height: u32,
    last_frame_id: Option<u64>,
}

/// Reads a recording's frame channels and gives back whole frames in trigger order.
pub struct Frames {
    /// Per camera: its header, whole-frame and crop channels.
    topics: [[String; 3]; 2],
    canvases: [Option<Canvas>; 2],
    headers: [Option<FrameRecord>; 2],
    /// Frames read but not yet given out, by (frame_id, camera, crop after whole).
    reorder: BTreeMap<(u64, usize, bool), (FrameRecord, Vec<u8>)>,
}

impl Frames {
    /// For a recording whose names (room) are `recorded`.
    pub fn new(recorded: &Names) -> Frames {
        let channels = Channels::new(recorded);
        Frames {
            topics: CameraId::BOTH.map(|camera| {
                [
                    channels.frame_header(camera),
                    channels.frame_image(camera, FrameKind::Full),
                    channels.frame_image(camera, FrameKind::Crop),
                ]
            }),
            canvases: [None, None],
            headers: [None, None],
            reorder: BTreeMap::new(),
        }
    }

    /// Takes one recorded message; false if `topic` is none of the frame channels.
    pub fn push(&mut self, topic: &str, data: &[u8]) -> Result<bool, FrameError> {
        for camera in CameraId::BOTH {
            let i = camera.index();
            let [header, full, crop] = &self.topics[i];
            if topic == header {
                let record: FrameRecord =
                    layout::json_to(data).map_err(|source| FrameError::Header {
                        topic: topic.to_owned(),
                        source,
                    })?;
                self.headers[i] = Some(record);
                return Ok(true);
            }
            if topic != full && topic != crop {
                continue;
            }
            // An image is the one of the header before it.
            if let Some(record) = self.headers[i].take() {
                let key = (record.frame_id, i, record.kind == FrameKind::Crop);
                self.reorder.insert(key, (record, data.to_vec()));
            }
            return Ok(true);
        }
        Ok(false)
    }

    fn due(&self, all: bool) -> bool {
        self.reorder.len() > REORDER_FRAMES || (all && !self.reorder.is_empty())
    }

    /// The next whole frame in trigger order, once enough later ones are read (or `all`).
    pub fn next(&mut self, all: bool) -> Result<Option<Frame<'_>>, FrameError> {
        while self.due(all) {
            let Some(((_, i, _), (record, data))) = self.reorder.pop_first() else {
                break;
            };
            if self.lay(i, &record, &data)? {
                let pixels = self.canvases[i]
                    .as_ref()
                    .map(|c| c.pixels.as_slice())
                    .unwrap_or_default();
                return Ok(Some(Frame { record, pixels }));
            }
        }
        Ok(None)
    }

    /// Lays an image onto its camera's canvas; true when it makes a new frame (a whole
    /// frame and the crop of the same frame are one frame).
    fn lay(&mut self, i: usize, record: &FrameRecord, data: &[u8]) -> Result<bool, FrameError> {
        let camera = record.camera;
        let image = Pixels::decode(data).map_err(|source| FrameError::Image {
            camera,
            frame_id: record.frame_id,
            source,
        })?;
        let (width, height) = (record.frame_width_px, record.frame_height_px);
        let canvas = self.canvases[i].get_or_insert_with(|| Canvas {
            // Mid grey until the first whole frame: the recorder writes one first.
            pixels: vec![128; width as usize * height as usize],
            width,
            height,
            last_frame_id: None,
        });
        if canvas.width != width || canvas.height != height {
            return Err(FrameError::SizeChanged { camera });
        }
        let [x, y, w, h] = record.window_px.map(|v| v as usize);
        let fits = image.width as usize == w
            && image.height as usize == h
            && (h == 0 || image.data.len() >= (h - 1) * image.step as usize + w);
        if x + w > width as usize || y + h > height as usize || !fits {
            return Err(FrameError::Window {
                camera,
                frame_id: record.frame_id,
                window: record.window_px,
                width,
                height,
            });
        }
        for row in 0..h {
            let src = &image.data[row * image.step as usize..][..w];
            let start = (y + row) * width as usize + x;
            canvas.pixels[start..start + w].copy_from_slice(src);
        }
        if canvas.last_frame_id == Some(record.frame_id) {
            return Ok(false);
        }
        canvas.last_frame_id = Some(record.frame_id);
        Ok(true)
    }
}
