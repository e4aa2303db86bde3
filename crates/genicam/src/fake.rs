//! An in-process fake GigE Vision camera (aravis' `GvFakeCamera`) that serves pixels of our
//! own: the synthetic rig's frames go through the real driver path (discovery, GenICam
//! registers, GVSP packets over UDP, the receiving stream) on loopback.

use std::ffi::c_void;
use std::panic::AssertUnwindSafe;

use aravis::glib::translate::ToGlibPtr;

use crate::CameraError;

/// Paints one frame: (frame counter, width, height, pixels of width x height Mono8).
pub type Fill = Box<dyn FnMut(u64, u32, u32, &mut [u8]) + Send>;

struct Painter {
    fill: Fill,
    frames: u64,
}

pub struct FakeCamera {
    /// Taken in `Drop`, so the camera (and its streaming thread) ends before the painter.
    camera: Option<aravis::GvFakeCamera>,
    /// Owned here, read by aravis' streaming thread through the pointer it was given.
    painter: *mut Painter,
}

/// aravis' fill-pattern callback. A panic must not cross into C: it is caught and the frame
/// left as it is.
unsafe extern "C" fn paint(
    buffer: *mut aravis_sys::ArvBuffer,
    data: *mut c_void,
    _exposure_us: u32,
    _gain: u32,
    _format: aravis_sys::ArvPixelFormat,
) {
    if buffer.is_null() || data.is_null() {
        return;
    }
    // SAFETY: `data` is the `Painter` this module registered and keeps alive until the fake
    // camera is gone; aravis calls this from its one streaming thread.
    let painter = unsafe { &mut *(data as *mut Painter) };
    // SAFETY: a live buffer handed to the callback by aravis.
    let (width, height) = unsafe {
        (
            aravis_sys::arv_buffer_get_image_width(buffer),
            aravis_sys::arv_buffer_get_image_height(buffer),
        )
    };
    if width <= 0 || height <= 0 {
        return;
    }
    let mut size = 0usize;
    // SAFETY: as above; the size aravis reports is not the allocation in 0.8.26 (it says 0),
    // the fake camera allocates its payload, width x height Mono8.
    let pixels = unsafe { aravis_sys::arv_buffer_get_data(buffer, &mut size) };
    if pixels.is_null() {
        return;
    }
    let len = width as usize * height as usize;
    // SAFETY: the fake camera's buffer holds its payload of `len` bytes.
    let out = unsafe { std::slice::from_raw_parts_mut(pixels, len) };
    let frame = painter.frames;
    painter.frames += 1;
    let _ = std::panic::catch_unwind(AssertUnwindSafe(|| {
        (painter.fill)(frame, width as u32, height as u32, out)
    }));
}

impl FakeCamera {
    /// Starts a fake camera answering on `address` (give each its own loopback address,
    /// 127.0.0.2, 127.0.0.3, ...: two on one address clash on the control port) with
    /// `serial`, painting each frame with `fill`.
    pub fn start(address: &str, serial: &str, fill: Fill) -> Result<FakeCamera, CameraError> {
        let camera = aravis::GvFakeCamera::new(Some(address), Some(serial));
        if !camera.is_running() {
            return Err(CameraError::Device {
                device: format!("fake {serial} on {address}"),
                what: "start".into(),
                source: "the fake camera did not start (address in use or not local?)".into(),
            });
        }
        let fake = camera.fake_camera().ok_or_else(|| CameraError::Device {
            device: format!("fake {serial} on {address}"),
            what: "start".into(),
            source: "no fake device inside".into(),
        })?;
        let painter = Box::into_raw(Box::new(Painter { fill, frames: 0 }));
        // SAFETY: `painter` stays valid until `Drop` has dropped the fake camera.
        unsafe {
            aravis_sys::arv_fake_camera_set_fill_pattern(
                fake.to_glib_none().0,
                Some(paint),
                painter as *mut c_void,
            );
        }
        Ok(FakeCamera {
            camera: Some(camera),
            painter,
        })
    }

    /// The share of stream packets the camera drops on purpose (0 to 1).
    pub fn set_lost_ratio(&self, ratio: f64) {
        if let Some(camera) = &self.camera {
            camera.set_gvsp_lost_ratio(ratio);
        }
    }
}

impl Drop for FakeCamera {
    fn drop(&mut self) {
        // Finalising the camera joins its streaming thread: nobody calls the painter after.
        drop(self.camera.take());
        // SAFETY: made by `Box::into_raw` in `start`, and no longer referenced.
        drop(unsafe { Box::from_raw(self.painter) });
    }
}
