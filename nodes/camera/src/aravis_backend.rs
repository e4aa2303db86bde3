//! The `aravis` backend: a GigE Vision or USB3 Vision camera (crates/genicam). Its buffers go
//! into shared memory as the sim backend's frames do; incomplete buffers are counted and never
//! published; the camera's clock is mapped to the host's; a camera that vanishes is looked
//! for again every second, and the outage is reported (the gate inhibits meanwhile through its
//! stale-frame path).

use std::time::{Duration, Instant};

use genicam::{ClockMap, Configuration, FrameWait, Session, SettingOutcome, Strobe};
use messages::{
    CalibrationId, CameraId, CameraState, CameraStatus, FrameHeader, HealthState, StrobeState,
};
use nodekit::Shutdown;
use transport::Aoi;

use crate::node::{Captured, Frames, Source, sleep_unless};

pub struct Settings {
    pub camera: CameraId,
    /// Serial number, aravis device id, or a GigE Vision camera's IP address.
    pub device: String,
    pub aoi: Aoi,
    pub config: Configuration,
    pub buffers: usize,
    /// No frame for this long: the camera is taken as gone and looked for again.
    pub lost_after: Duration,
    /// The calibration the frames are stamped with (the launch file's).
    pub calibration: CalibrationId,
}

/// How the node finds `device`: by discovery (serial, id), or failing that as an address.
fn resolve(device: &str) -> String {
    genicam::find(device).map_or_else(|_| device.to_owned(), |found| found.id)
}

fn strobe_state(strobe: &Option<Strobe>, settings: &[genicam::Setting]) -> Option<StrobeState> {
    let strobe = strobe.as_ref()?;
    // In force only if the camera took every step of it.
    let refused = settings.iter().any(|s| {
        matches!(
            s.feature.as_str(),
            "LineSelector" | "LineMode" | "LineSource" | "TimerDuration"
        ) && s.outcome != SettingOutcome::Accepted
    });
    (!refused).then(|| StrobeState {
        line: strobe.line.clone(),
        source: strobe.source.clone(),
        duration_us: strobe.duration_us,
    })
}

/// One session with the camera, from its start until it is lost.
struct Live {
    session: Session,
    device: String,
    clock: ClockMap,
    last_frame: Instant,
    /// The incomplete and lost buffers of the sessions before this one.
    base: (u64, u64),
    /// In the frame header as centi-dB, as the camera holds it.
    gain_cdb: u32,
}

/// A GenICam camera as a [`Source`]: started (and after an outage found again) by
/// [`Source::capture`], once a second while it cannot be reached.
pub struct Camera {
    settings: Settings,
    live: Option<Live>,
    period_ns: i64,
    half_exposure_ns: i64,
    last_frame_id: u64,
    /// Incomplete and lost buffers of every session so far.
    counted: (u64, u64),
    outage_since: Option<Instant>,
    next_attempt: Instant,
    /// Why the camera could not be started, while it cannot.
    failure: Option<String>,
    refusals_shown: bool,
    temperature_read: Instant,
    /// The session of a camera found gone, ended at the next capture: ending it can block for
    /// seconds on a camera that does not answer, and the outage is reported first.
    ended: bool,
}

/// How often the camera is looked for while it cannot be reached.
const RETRY: Duration = Duration::from_secs(1);

/// How often the camera's temperature is read.
const TEMPERATURE_PERIOD: Duration = Duration::from_millis(500);

impl Camera {
    pub fn new(settings: Settings) -> Camera {
        let fps = settings.config.fps;
        Camera {
            period_ns: (1e9 / fps).round() as i64,
            half_exposure_ns: (settings.config.exposure_us * 500.0) as i64,
            settings,
            live: None,
            last_frame_id: 0,
            counted: (0, 0),
            outage_since: None,
            next_attempt: Instant::now(),
            failure: None,
            refusals_shown: false,
            temperature_read: Instant::now(),
            ended: false,
        }
    }

    /// Starts a session; false (the state says disconnected) if the camera cannot be reached.
    fn connect(&mut self, frames: &Frames<'_>, state: &mut CameraState) -> bool {
        let camera = self.settings.camera;
        let device = resolve(&self.settings.device);
        let config = &self.settings.config;
        let session = match Session::start(&device, config, self.settings.buffers) {
            Ok(session) => session,
            Err(e) => {
                if self.outage_since.is_none() {
                    eprintln!("camera {camera}: {e}; looking for it every second");
                    self.outage_since = Some(Instant::now());
                }
                self.failure = Some(e.to_string());
                state.status = CameraStatus::Disconnected;
                return false;
            }
        };
        self.failure = None;
        if let Some(since) = self.outage_since.take() {
            state.reconnects += 1;
            eprintln!(
                "camera {camera}: {device} back after {:.1} s (reconnect {})",
                since.elapsed().as_secs_f64(),
                state.reconnects
            );
        }
        for setting in &session.settings {
            if setting.outcome != SettingOutcome::Accepted || !self.refusals_shown {
                eprintln!("camera {camera}: {setting}");
            }
        }
        self.refusals_shown = true;
        state.strobe = strobe_state(&config.strobe, &session.settings);
        state.temperature_c = session.temperature_c();
        state.status = CameraStatus::Streaming;
        let geometry = self.settings.aoi.geometry();
        eprintln!(
            "camera {camera}: aravis backend, {device}, {}x{} Mono8 at {} fps on {}",
            geometry.width_px,
            geometry.height_px,
            config.fps,
            frames.service()
        );
        let gain_cdb = session.gain_db().map_or(0, |g| {
            (g * 100.0).round().clamp(0.0, f64::from(u32::MAX)) as u32
        });
        self.live = Some(Live {
            session,
            device,
            clock: ClockMap::new(),
            last_frame: Instant::now(),
            base: self.counted,
            gain_cdb,
        });
        true
    }
}

impl Camera {
    /// The session in use: none while the camera cannot be reached or once it is found gone.
    fn session(&self) -> Option<&Live> {
        self.live.as_ref().filter(|_| !self.ended)
    }
}

impl Source for Camera {
    fn backend(&self) -> String {
        format!("aravis:{}", self.settings.device)
    }

    fn aoi(&self) -> Aoi {
        self.settings.aoi
    }

    fn calibration_id(&self) -> CalibrationId {
        self.settings.calibration
    }

    fn fps(&self) -> f64 {
        self.settings.config.fps
    }

    fn exposure_us(&self) -> u32 {
        self.settings.config.exposure_us as u32
    }

    fn capture(
        &mut self,
        frames: &mut Frames<'_>,
        state: &mut CameraState,
        shutdown: &Shutdown,
    ) -> anyhow::Result<Captured> {
        let camera = self.settings.camera;
        if std::mem::take(&mut self.ended) {
            self.live = None;
        }
        if self.live.is_none() {
            let wait = self.next_attempt.saturating_duration_since(Instant::now());
            sleep_unless(shutdown, wait);
            if shutdown.requested() {
                return Ok(Captured::Nothing);
            }
            self.next_attempt = Instant::now() + RETRY;
            if !self.connect(frames, state) {
                return Ok(Captured::Gone);
            }
        }
        let Some(live) = self.live.as_mut() else {
            return Ok(Captured::Nothing);
        };
        let geometry = self.settings.aoi.geometry();
        let incomplete_before = live.session.incomplete_frames;
        let mut captured = Captured::Nothing;
        match live.session.next(Duration::from_millis(50)) {
            FrameWait::Frame(frame) => {
                live.last_frame = Instant::now();
                // The camera's timestamp marks the start of exposure.
                let capture_ns =
                    live.clock.map(frame.camera_ns, frame.arrival_ns) + self.half_exposure_ns;
                // Both cameras of a hardware-triggered pair see the same trigger instant: its
                // place on the trigger grid is the shared frame_id.
                let grid = ((capture_ns + self.period_ns / 2) / self.period_ns) as u64;
                let frame_id = grid.max(self.last_frame_id + 1);
                let pixels = frame.pixels();
                if pixels.len() == geometry.frame_bytes() {
                    let header = FrameHeader {
                        frame_id,
                        capture_ns,
                        exposure_us: self.settings.config.exposure_us as u32,
                        gain_cdb: live.gain_cdb,
                        calibration_id: self.settings.calibration.0,
                        offset_x_px: self.settings.aoi.offset_x_px,
                        offset_y_px: self.settings.aoi.offset_y_px,
                        ..FrameHeader::default()
                    };
                    frames.publish(header, |out| out.copy_from_slice(pixels))?;
                    self.last_frame_id = frame_id;
                    state.last_frame_id = frame_id;
                    captured = Captured::Frame { capture_ns };
                }
            }
            FrameWait::Incomplete(why) => {
                if incomplete_before < 3 {
                    eprintln!("camera {camera}: incomplete buffer ({why}): not published");
                }
            }
            FrameWait::Timeout => {}
        }
        self.counted = (
            live.base.0 + live.session.incomplete_frames,
            live.base.1 + live.session.lost_frames,
        );
        state.incomplete_frames = self.counted.0;
        state.lost_frames = self.counted.1;
        state.frames_dropped = self.counted.0 + self.counted.1;
        state.clock_offset_ns = live.clock.offset_ns();
        state.clock_drift_ppm = live.clock.drift_ppm();
        let silent = live.last_frame.elapsed();
        if silent >= self.settings.lost_after || live.session.control_lost() {
            eprintln!(
                "camera {camera}: {} lost: {}; looking for it every second",
                live.device,
                if live.session.control_lost() {
                    "its control channel stopped answering".to_owned()
                } else {
                    format!("no frame for {:.1} s", silent.as_secs_f64())
                }
            );
            self.outage_since = Some(Instant::now() - silent);
            self.failure = Some(format!("{} lost", live.device));
            self.ended = true;
            state.status = CameraStatus::Disconnected;
            state.temperature_c = None;
            return Ok(Captured::Gone);
        }
        state.status = if silent > Duration::from_nanos(2 * self.period_ns as u64) {
            CameraStatus::Stalled
        } else {
            CameraStatus::Streaming
        };
        if state.temperature_c.is_some() && self.temperature_read.elapsed() >= TEMPERATURE_PERIOD {
            state.temperature_c = live.session.temperature_c();
            self.temperature_read = Instant::now();
        }
        Ok(captured)
    }

    fn health(&self, _state: &CameraState) -> HealthState {
        let (incomplete, lost) = self.counted;
        if self.session().is_none() {
            HealthState::Failed
        } else if incomplete + lost > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        }
    }

    fn health_detail(&self, state: &CameraState) -> String {
        let (incomplete, lost) = self.counted;
        let counts = format!(
            "{incomplete} incomplete, {lost} lost, {} reconnects",
            state.reconnects
        );
        match (self.session(), &self.failure) {
            (None, Some(failure)) => format!("{failure}; {counts}"),
            _ => counts,
        }
    }

    fn set_strobe(&mut self, duration_us: u32) -> Result<Option<StrobeState>, String> {
        let Some(configured) = &self.settings.config.strobe else {
            return Err("no strobe line configured (strobe_line in the launch file)".into());
        };
        let Some(live) = self.session() else {
            return Err("the camera is not connected".into());
        };
        let wanted = if duration_us == 0 {
            Strobe {
                source: "Off".into(),
                duration_us: None,
                ..configured.clone()
            }
        } else {
            Strobe {
                duration_us: Some(f64::from(duration_us)),
                ..configured.clone()
            }
        };
        let settings = live.session.set_strobe(&wanted);
        let refused: Vec<String> = settings
            .iter()
            .filter(|s| s.outcome != SettingOutcome::Accepted)
            .map(ToString::to_string)
            .collect();
        if refused.is_empty() {
            Ok(strobe_state(&Some(wanted), &settings))
        } else {
            Err(refused.join("; "))
        }
    }
}
