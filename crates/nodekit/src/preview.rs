//! Small pictures of a camera for the control room (`preview/<cam>`): box-averaged down by an
//! integer scale and JPEG-encoded, so a monitor never touches shared memory and works across
//! hosts.

use std::sync::mpsc::{self, Receiver, SyncSender};

use imaging::{downsample, jpeg};
use messages::{CameraId, FrameStamp, Preview, PreviewEncoding};

/// Zenoh's low-latency transport does not fragment: a preview must fit one batch.
pub const MAX_PREVIEW_BYTES: usize = 60_000;

/// The preview of one frame: downsampled by `scale`, JPEG at the highest quality of 80, 60,
/// 40 that fits [`MAX_PREVIEW_BYTES`].
pub fn make(
    camera: CameraId,
    stamp: FrameStamp,
    offset_px: [u32; 2],
    pixels: &[u8],
    (width, height, stride): (usize, usize, usize),
    scale: usize,
) -> anyhow::Result<Preview> {
    let (small, w, h) = downsample(pixels, width, height, stride, scale);
    for quality in [80, 60, 40] {
        let data = jpeg(&small, w, h, quality)?;
        if data.len() <= MAX_PREVIEW_BYTES {
            return Ok(Preview {
                camera,
                stamp,
                width_px: w as u32,
                height_px: h as u32,
                scale: scale.max(1) as u32,
                offset_px,
                encoding: PreviewEncoding::Jpeg,
                data,
            });
        }
    }
    anyhow::bail!("a {w}x{h} preview does not fit {MAX_PREVIEW_BYTES} bytes even at quality 40")
}

/// Makes and publishes previews off the calling (real-time) thread: [`Previewer::offer`]
/// copies a frame into a free buffer when one is due, a normal-priority thread does the rest
/// while anyone subscribes to the previews.
pub struct Previewer {
    every_ns: i64,
    next_ns: i64,
    frames: SyncSender<(FrameStamp, [u32; 2], Vec<u8>)>,
    free: Receiver<Vec<u8>>,
}

impl Previewer {
    /// `None` when `hz` is 0 (no previews).
    pub fn start(
        publisher: transport::Publisher<Preview>,
        camera: CameraId,
        shape: (usize, usize, usize),
        hz: f64,
        scale: usize,
    ) -> Option<Previewer> {
        if !(hz > 0.0) {
            return None;
        }
        // As many places as buffers: holding a free buffer, a send never finds it full.
        let (frames, jobs) = mpsc::sync_channel::<(FrameStamp, [u32; 2], Vec<u8>)>(2);
        let (give_back, free) = mpsc::channel();
        for _ in 0..2 {
            let _ = give_back.send(Vec::new());
        }
        std::thread::Builder::new()
            .name(format!("preview-{camera}"))
            .spawn(move || {
                // Encoding must never compete with the gating path.
                let _ = crate::sched::this_thread(None);
                let mut failed = false;
                for (stamp, offset, pixels) in jobs {
                    // Without a reader (no monitor) no encoding: it is CPU time a busy
                    // host's gating path needs more than nobody needs the picture.
                    let made = if publisher.has_subscribers() {
                        make(camera, stamp, offset, &pixels, shape, scale)
                            .and_then(|p| Ok(publisher.put(&p)?))
                    } else {
                        Ok(())
                    };
                    if let Err(e) = made
                        && !failed
                    {
                        eprintln!("preview {camera}: {e:#} (further failures are not shown)");
                        failed = true;
                    }
                    if give_back.send(pixels).is_err() {
                        break;
                    }
                }
            })
            .ok()?;
        Some(Previewer {
            every_ns: (1e9 / hz) as i64,
            next_ns: 0,
            frames,
            free,
        })
    }

    /// Hands a copy of the frame to the preview thread if a preview is due and the thread
    /// is free; otherwise does nothing (a preview is never worth a late result).
    pub fn offer(&mut self, stamp: FrameStamp, offset_px: [u32; 2], pixels: &[u8], now_ns: i64) {
        if now_ns < self.next_ns {
            return;
        }
        let Ok(mut buffer) = self.free.try_recv() else {
            return;
        };
        buffer.clear();
        buffer.extend_from_slice(pixels);
        if self.frames.try_send((stamp, offset_px, buffer)).is_ok() {
            self.next_ns = now_ns + self.every_ns;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_preview_is_a_small_jpeg() -> anyhow::Result<()> {
        let (width, height) = (1280, 1024);
        let pixels: Vec<u8> = (0..width * height)
            .map(|i| ((i % width) ^ (i / width)) as u8)
            .collect();
        let stamp = FrameStamp {
            frame_id: 7,
            capture_ns: 1,
            frame_published_ns: 2,
        };
        let preview = make(
            CameraId::Left,
            stamp,
            [0, 0],
            &pixels,
            (width, height, width),
            4,
        )?;
        assert_eq!((preview.width_px, preview.height_px), (320, 256));
        assert_eq!(&preview.data[..2], &[0xFF, 0xD8], "JPEG start of image");
        assert!(preview.data.len() <= MAX_PREVIEW_BYTES);
        Ok(())
    }
}
