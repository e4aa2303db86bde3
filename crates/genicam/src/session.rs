//! One camera: opened, configured through standard GenICam (SFNC) feature names with what it
//! accepted read back, streaming into a pool of buffers.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use aravis::prelude::*;
use aravis::{Buffer, BufferPayloadType, BufferStatus, Camera, PixelFormat, Stream};

use crate::CameraError;

/// What starts an exposure.
#[derive(Clone, Debug, PartialEq)]
pub enum Trigger {
    /// The camera's own frame rate (AcquisitionFrameRate): no stereo synchronisation.
    Free,
    /// A hardware line (TriggerSource, e.g. `Line0`), rising edge: the shared stereo trigger.
    Line(String),
    /// TriggerSoftware commands.
    Software,
}

/// The LED strobe on an output line of the camera: LineSelector / LineMode Output /
/// LineSource (`ExposureActive`, or `Timer1Active` with a TimerDuration for a shorter
/// pulse: the thesis's PWM duty cycle).
#[derive(Clone, Debug, PartialEq)]
pub struct Strobe {
    pub line: String,
    pub source: String,
    pub duration_us: Option<f64>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Configuration {
    pub width_px: u32,
    pub height_px: u32,
    pub offset_x_px: u32,
    pub offset_y_px: u32,
    pub fps: f64,
    pub exposure_us: f64,
    pub gain_db: Option<f64>,
    pub trigger: Trigger,
    pub strobe: Option<Strobe>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum SettingOutcome {
    /// The camera holds what was asked.
    Accepted,
    /// The camera holds something else (rounded to its increment, clamped to its range).
    Adjusted(String),
    /// The camera has no such feature.
    Lacking,
    Failed(String),
}

/// One feature asked of the camera and what came of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    pub feature: String,
    pub asked: String,
    pub outcome: SettingOutcome,
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.outcome {
            SettingOutcome::Accepted => write!(f, "{} = {}", self.feature, self.asked),
            SettingOutcome::Adjusted(held) => write!(
                f,
                "{}: asked {}, the camera holds {held}",
                self.feature, self.asked
            ),
            SettingOutcome::Lacking => write!(
                f,
                "{}: the camera has no such feature ({} not set)",
                self.feature, self.asked
            ),
            SettingOutcome::Failed(why) => {
                write!(f, "{}: {} refused: {why}", self.feature, self.asked)
            }
        }
    }
}

/// One buffer out of the stream.
pub enum FrameWait<'s> {
    Frame(Frame<'s>),
    /// A buffer that did not arrive whole (missing packets, timeout, size mismatch): never a
    /// frame.
    Incomplete(String),
    Timeout,
}

/// A complete image; the buffer goes back to the stream when it is dropped.
pub struct Frame<'s> {
    buffer: Option<Buffer>,
    stream: &'s Stream,
    pub width_px: u32,
    pub height_px: u32,
    /// The camera's timestamp of the frame, ns of its clock.
    pub camera_ns: i64,
    /// When aravis had the whole buffer, host CLOCK_REALTIME ns.
    pub arrival_ns: i64,
    /// The camera's frame counter (GigE Vision block id), unwrapped.
    pub counter: u64,
}

impl Frame<'_> {
    pub fn pixels(&self) -> &[u8] {
        let Some(buffer) = &self.buffer else {
            return &[];
        };
        let (data, len) = buffer.data();
        let wanted = self.width_px as usize * self.height_px as usize;
        if data.is_null() || len < wanted {
            return &[];
        }
        // SAFETY: the buffer owns `len` bytes at `data` and stays out of the stream (nobody
        // writes it) until this frame is dropped; the slice borrows the frame.
        unsafe { std::slice::from_raw_parts(data, wanted) }
    }
}

impl Drop for Frame<'_> {
    fn drop(&mut self) {
        if let Some(buffer) = self.buffer.take() {
            self.stream.push_buffer(buffer);
        }
    }
}

pub struct Session {
    camera: Camera,
    stream: Stream,
    width_px: u32,
    height_px: u32,
    control_lost: Arc<AtomicBool>,
    last_block: Option<u64>,
    unwrapped: u64,
    incomplete_since_complete: u64,
    /// What the camera was asked at start and what it holds.
    pub settings: Vec<Setting>,
    /// Frames the camera counted that never came as a buffer.
    pub lost_frames: u64,
    /// Buffers that came incomplete.
    pub incomplete_frames: u64,
}

fn device_error(
    device: &str,
    what: &str,
    e: impl Into<Box<dyn std::error::Error + Send + Sync>>,
) -> CameraError {
    CameraError::Device {
        device: device.to_owned(),
        what: what.to_owned(),
        source: e.into(),
    }
}

impl Session {
    /// Opens `device` (an aravis id or a GigE Vision camera's IP address), configures it and
    /// starts streaming into `buffers` buffers.
    pub fn start(
        device: &str,
        config: &Configuration,
        buffers: usize,
    ) -> Result<Session, CameraError> {
        let camera = Camera::new(Some(device)).map_err(|e| device_error(device, "open", e))?;
        let mut settings = Vec::new();
        configure(&camera, config, &mut settings);
        if let Some(failed) = settings
            .iter()
            .find(|s| s.feature == "PixelFormat" && s.outcome != SettingOutcome::Accepted)
        {
            return Err(device_error(device, "configure", failed.to_string()));
        }
        let (_, _, width, height) = camera
            .region()
            .map_err(|e| device_error(device, "region", e))?;
        let payload = camera
            .payload()
            .map_err(|e| device_error(device, "payload", e))?;
        let stream = camera
            .create_stream()
            .map_err(|e| device_error(device, "stream", e))?;
        for _ in 0..buffers.max(2) {
            stream.push_buffer(Buffer::new_allocate(payload as usize));
        }
        let control_lost = Arc::new(AtomicBool::new(false));
        if let Some(handle) = camera.device() {
            let flag = control_lost.clone();
            handle.connect_control_lost(move |_| flag.store(true, Ordering::Relaxed));
        }
        camera
            .start_acquisition()
            .map_err(|e| device_error(device, "start acquisition", e))?;
        Ok(Session {
            camera,
            stream,
            width_px: width.max(0) as u32,
            height_px: height.max(0) as u32,
            control_lost,
            last_block: None,
            unwrapped: 0,
            incomplete_since_complete: 0,
            settings,
            lost_frames: 0,
            incomplete_frames: 0,
        })
    }

    /// Whether the camera stopped answering its control channel (GigE Vision heartbeat).
    pub fn control_lost(&self) -> bool {
        self.control_lost.load(Ordering::Relaxed)
    }

    /// The next buffer within `timeout`.
    pub fn next(&mut self, timeout: Duration) -> FrameWait<'_> {
        let Some(buffer) = self
            .stream
            .timeout_pop_buffer(timeout.as_micros().min(u128::from(u64::MAX)) as u64)
        else {
            return FrameWait::Timeout;
        };
        let status = buffer.status();
        let complete = status == BufferStatus::Success
            && buffer.payload_type() == BufferPayloadType::Image
            && buffer.image_width() as u32 == self.width_px
            && buffer.image_height() as u32 == self.height_px
            && buffer.image_pixel_format() == PixelFormat::MONO_8;
        if !complete {
            self.incomplete_frames += 1;
            self.incomplete_since_complete += 1;
            let why = if status == BufferStatus::Success {
                format!(
                    "{}x{} {:?} image where {}x{} Mono8 was configured",
                    buffer.image_width(),
                    buffer.image_height(),
                    buffer.payload_type(),
                    self.width_px,
                    self.height_px
                )
            } else {
                format!("{status:?}")
            };
            self.stream.push_buffer(buffer);
            return FrameWait::Incomplete(why);
        }
        let counter = self.count(buffer.frame_id());
        FrameWait::Frame(Frame {
            camera_ns: buffer.timestamp() as i64,
            arrival_ns: buffer.system_timestamp() as i64,
            width_px: self.width_px,
            height_px: self.height_px,
            counter,
            buffer: Some(buffer),
            stream: &self.stream,
        })
    }

    /// Unwraps the counter of the complete buffers (16 bits on GigE Vision 1.x: block ids
    /// 1..=65535) and counts the frames between two that came as no buffer at all. An
    /// incomplete buffer's id is not trusted.
    fn count(&mut self, block: u64) -> u64 {
        if let Some(last) = self.last_block {
            let step = if block > last {
                block - last
            } else if last - block > 0x8000 && last <= 0xFFFF {
                block + 0xFFFF - last
            } else {
                // Restarted or repeated: not a gap.
                1
            };
            let between = step.saturating_sub(1);
            self.lost_frames += between.saturating_sub(self.incomplete_since_complete);
            self.unwrapped += step.max(1);
        }
        self.incomplete_since_complete = 0;
        self.last_block = Some(block);
        self.unwrapped
    }

    /// Sets the LED strobe now (an operator's command); what the camera accepted.
    pub fn set_strobe(&self, strobe: &Strobe) -> Vec<Setting> {
        let mut settings = Vec::new();
        apply_strobe(&self.camera, strobe, &mut settings);
        settings
    }

    /// The gain the camera holds, dB (`None` when it has no gain feature).
    pub fn gain_db(&self) -> Option<f64> {
        if !self.camera.is_gain_available().unwrap_or(false) {
            return None;
        }
        self.camera.gain().ok()
    }

    /// `DeviceTemperature`, if the camera offers it.
    pub fn temperature_c(&self) -> Option<f32> {
        if !self
            .camera
            .is_feature_available("DeviceTemperature")
            .unwrap_or(false)
        {
            return None;
        }
        self.camera
            .float("DeviceTemperature")
            .ok()
            .map(|t| t as f32)
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        // A camera gone away refuses; nothing more to do then.
        let _ = self.camera.stop_acquisition();
    }
}

fn available(camera: &Camera, feature: &str) -> bool {
    camera.is_feature_available(feature).unwrap_or(false)
}

fn record(settings: &mut Vec<Setting>, feature: &str, asked: String, outcome: SettingOutcome) {
    settings.push(Setting {
        feature: feature.to_owned(),
        asked,
        outcome,
    });
}

/// Compares a float read back with what was asked, within `tolerance`.
fn held(asked: f64, readback: Result<f64, aravis::glib::Error>, tolerance: f64) -> SettingOutcome {
    match readback {
        Ok(v) if (v - asked).abs() <= tolerance => SettingOutcome::Accepted,
        Ok(v) => SettingOutcome::Adjusted(format!("{v}")),
        Err(e) => SettingOutcome::Failed(format!("read back: {e}")),
    }
}

fn configure(camera: &Camera, config: &Configuration, settings: &mut Vec<Setting>) {
    let outcome = match camera.set_pixel_format(PixelFormat::MONO_8) {
        Ok(()) => match camera.pixel_format() {
            Ok(f) if f == PixelFormat::MONO_8 => SettingOutcome::Accepted,
            Ok(f) => SettingOutcome::Adjusted(format!("{:#x}", f.raw())),
            Err(e) => SettingOutcome::Failed(e.to_string()),
        },
        Err(e) => SettingOutcome::Failed(e.to_string()),
    };
    record(settings, "PixelFormat", "Mono8".into(), outcome);

    let region = (
        config.offset_x_px as i32,
        config.offset_y_px as i32,
        config.width_px as i32,
        config.height_px as i32,
    );
    let outcome = match camera.set_region(region.0, region.1, region.2, region.3) {
        Ok(()) => match camera.region() {
            Ok(r) if r == region => SettingOutcome::Accepted,
            Ok((x, y, w, h)) => SettingOutcome::Adjusted(format!("{w}x{h}+{x}+{y}")),
            Err(e) => SettingOutcome::Failed(e.to_string()),
        },
        Err(e) => SettingOutcome::Failed(e.to_string()),
    };
    record(
        settings,
        "Width/Height/OffsetX/OffsetY",
        format!(
            "{}x{}+{}+{}",
            config.width_px, config.height_px, config.offset_x_px, config.offset_y_px
        ),
        outcome,
    );

    let asked = format!("{} us", config.exposure_us);
    let outcome = if camera.is_exposure_time_available().unwrap_or(false) {
        match camera.set_exposure_time(config.exposure_us) {
            Ok(()) => held(config.exposure_us, camera.exposure_time(), 1.0),
            Err(e) => SettingOutcome::Failed(e.to_string()),
        }
    } else {
        SettingOutcome::Lacking
    };
    record(settings, "ExposureTime", asked, outcome);

    if let Some(gain) = config.gain_db {
        let outcome = if camera.is_gain_available().unwrap_or(false) {
            match camera.set_gain(gain) {
                Ok(()) => held(gain, camera.gain(), 0.05),
                Err(e) => SettingOutcome::Failed(e.to_string()),
            }
        } else {
            SettingOutcome::Lacking
        };
        record(settings, "Gain", format!("{gain} dB"), outcome);
    }

    match &config.trigger {
        Trigger::Free => {
            let outcome = if camera.is_frame_rate_available().unwrap_or(false) {
                // Also turns trigger mode off.
                match camera.set_frame_rate(config.fps) {
                    Ok(()) => held(config.fps, camera.frame_rate(), 0.01 * config.fps),
                    Err(e) => SettingOutcome::Failed(e.to_string()),
                }
            } else {
                SettingOutcome::Lacking
            };
            record(
                settings,
                "AcquisitionFrameRate",
                format!("{} fps", config.fps),
                outcome,
            );
        }
        Trigger::Line(_) | Trigger::Software if available(camera, "TriggerMode") => {
            let source = match &config.trigger {
                Trigger::Line(line) => line.clone(),
                _ => "Software".to_owned(),
            };
            // TriggerSelector FrameStart, TriggerMode On, TriggerSource, rising edge; turns
            // the camera's own frame rate off.
            let outcome = match camera.set_trigger(&source) {
                Ok(()) => match camera.trigger_source() {
                    Ok(s) if s.as_str() == source => SettingOutcome::Accepted,
                    Ok(s) => SettingOutcome::Adjusted(s.to_string()),
                    Err(e) => SettingOutcome::Failed(e.to_string()),
                },
                Err(e) => SettingOutcome::Failed(e.to_string()),
            };
            record(settings, "TriggerSource", source, outcome);
            if available(camera, "TriggerActivation") {
                let outcome = match camera.set_string("TriggerActivation", "RisingEdge") {
                    Ok(()) => SettingOutcome::Accepted,
                    Err(e) => SettingOutcome::Failed(e.to_string()),
                };
                record(settings, "TriggerActivation", "RisingEdge".into(), outcome);
            } else {
                record(
                    settings,
                    "TriggerActivation",
                    "RisingEdge".into(),
                    SettingOutcome::Lacking,
                );
            }
        }
        Trigger::Line(line) => record(
            settings,
            "TriggerMode",
            format!("On, source {line}"),
            SettingOutcome::Lacking,
        ),
        Trigger::Software => record(
            settings,
            "TriggerMode",
            "On, source Software".into(),
            SettingOutcome::Lacking,
        ),
    }
    if let Some(strobe) = &config.strobe {
        apply_strobe(camera, strobe, settings);
    }
}

fn apply_strobe(camera: &Camera, strobe: &Strobe, settings: &mut Vec<Setting>) {
    for feature in ["LineSelector", "LineMode", "LineSource"] {
        if !available(camera, feature) {
            record(
                settings,
                feature,
                format!("strobe on {} from {}", strobe.line, strobe.source),
                SettingOutcome::Lacking,
            );
            return;
        }
    }
    // The selector first: LineMode and LineSource are those of the selected line.
    let steps = [
        ("LineSelector", strobe.line.as_str()),
        ("LineMode", "Output"),
        ("LineSource", strobe.source.as_str()),
    ];
    for (feature, value) in steps {
        let outcome = match camera.set_string(feature, value) {
            Ok(()) => match camera.string(feature) {
                Ok(v) if v.as_str() == value => SettingOutcome::Accepted,
                Ok(v) => SettingOutcome::Adjusted(v.to_string()),
                Err(e) => SettingOutcome::Failed(e.to_string()),
            },
            Err(e) => SettingOutcome::Failed(e.to_string()),
        };
        let failed = outcome != SettingOutcome::Accepted;
        record(settings, feature, value.to_owned(), outcome);
        if failed {
            return;
        }
    }
    let Some(duration) = strobe.duration_us else {
        return;
    };
    if !(available(camera, "TimerSelector") && available(camera, "TimerDuration")) {
        record(
            settings,
            "TimerDuration",
            format!("{duration} us"),
            SettingOutcome::Lacking,
        );
        return;
    }
    // The timer's number from its source's name: Timer1Active -> Timer1.
    let timer = strobe.source.trim_end_matches("Active");
    let outcome = camera
        .set_string("TimerSelector", timer)
        .and_then(|()| {
            if available(camera, "TimerTriggerSource") {
                camera.set_string("TimerTriggerSource", "ExposureStart")
            } else {
                Ok(())
            }
        })
        .and_then(|()| camera.set_float("TimerDuration", duration));
    let outcome = match outcome {
        Ok(()) => held(duration, camera.float("TimerDuration"), 1.0),
        Err(e) => SettingOutcome::Failed(e.to_string()),
    };
    record(settings, "TimerDuration", format!("{duration} us"), outcome);
}
