//! The `aravis` backend: a GigE Vision or USB3 Vision camera (crates/genicam). Its buffers go
//! into shared memory as the sim backend's frames do; incomplete buffers are counted and never
//! published; the camera's clock is mapped to the host's; a camera that vanishes is looked
//! for again every second, and the outage is reported (the gate inhibits meanwhile through its
//! stale-frame path).

use std::time::{Duration, Instant};

use anyhow::Context;

use genicam::{ClockMap, Configuration, FrameWait, Session, SettingOutcome, Strobe};
use messages::{
    CalibrationId, CameraId, CameraState, CameraStatus, Command, Event, EventKind, FrameHeader,
    HealthState, OperatorCommand, StrobeState,
};
use nodekit::{HealthReporter, NodeContext, Shutdown, realtime_ns};
use transport::{Aoi, FramePublisher};

pub struct Settings {
    pub camera: CameraId,
    /// Serial number, aravis device id, or a GigE Vision camera's IP address.
    pub device: String,
    pub aoi: Aoi,
    pub config: Configuration,
    pub buffers: usize,
    /// No frame for this long: the camera is taken as gone and looked for again.
    pub lost_after: Duration,
    pub wait_subscribers: usize,
}

const STATE_PERIOD_NS: i64 = 500_000_000;

/// How the node finds `device`: by discovery (serial, id), or failing that as an address.
fn resolve(device: &str) -> String {
    genicam::find(device).map_or_else(|_| device.to_owned(), |found| found.id)
}

/// An operator's strobe command for this camera: authenticated (MAC, time window, nonce),
/// carried out on the camera, and answered on `events`; the value in force goes into the
/// camera state.
struct StrobeCommands {
    /// Strobe commands for this camera, or why one was refused by the bus (forged,
    /// replayed).
    commands: std::sync::mpsc::Receiver<Result<OperatorCommand, String>>,
    _subscription: transport::Subscription,
    events: transport::Publisher<Event>,
    node: String,
}

impl StrobeCommands {
    fn open(context: &NodeContext, camera: CameraId) -> anyhow::Result<StrobeCommands> {
        let (tx, commands) = std::sync::mpsc::sync_channel(16);
        let subscription = context
            .bus
            .subscribe(&context.names.command(), move |_, command| match command {
                Ok(command) => {
                    if matches!(command.command, Command::SetStrobe { camera: c, .. } if c == camera)
                    {
                        let _ = tx.try_send(Ok(command));
                    }
                }
                Err(why) => {
                    let _ = tx.try_send(Err(why.to_string()));
                }
            })?;
        Ok(StrobeCommands {
            commands,
            _subscription: subscription,
            events: context.bus.publisher(&context.names.events())?,
            node: context.name.to_string(),
        })
    }

    fn answer(&self, kind: EventKind, text: String) -> anyhow::Result<()> {
        eprintln!("{}: {text}", self.node);
        self.events
            .put(&Event::new(&self.node, realtime_ns(), kind, text))?;
        Ok(())
    }

    /// Carries out the commands that came; the strobe in force if one changed it.
    fn serve(
        &mut self,
        session: &Session,
        configured: Option<&Strobe>,
    ) -> anyhow::Result<Option<Option<StrobeState>>> {
        let mut changed = None;
        while let Ok(command) = self.commands.try_recv() {
            let command = match command {
                Ok(command) => command,
                Err(why) => {
                    self.answer(
                        EventKind::CommandRejected { why: why.clone() },
                        format!("strobe command refused: {why}"),
                    )?;
                    continue;
                }
            };
            let Command::SetStrobe {
                camera,
                duration_us,
            } = command.command
            else {
                continue;
            };
            if let Err(why) = command.check_issued(realtime_ns()) {
                self.answer(
                    EventKind::CommandRejected { why: why.clone() },
                    format!("strobe of camera {camera} refused: {why}"),
                )?;
                continue;
            }
            let Some(configured) = configured else {
                let why = "no strobe line configured (strobe_line in the launch file)";
                self.answer(
                    EventKind::CommandRejected { why: why.into() },
                    format!("strobe of camera {camera} refused: {why}"),
                )?;
                continue;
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
            let settings = session.set_strobe(&wanted);
            let refused: Vec<String> = settings
                .iter()
                .filter(|s| s.outcome != SettingOutcome::Accepted)
                .map(ToString::to_string)
                .collect();
            if refused.is_empty() {
                changed = Some(strobe_state(&Some(wanted), &settings));
                self.answer(
                    EventKind::CommandAccepted {
                        operator: command.operator.clone(),
                    },
                    format!(
                        "strobe of camera {camera} set to {duration_us} us by {}",
                        command.operator
                    ),
                )?;
            } else {
                let why = refused.join("; ");
                self.answer(
                    EventKind::CommandRejected { why: why.clone() },
                    format!("strobe of camera {camera} not set: {why}"),
                )?;
            }
        }
        Ok(changed)
    }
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

pub fn run(context: &NodeContext, settings: Settings, shutdown: Shutdown) -> anyhow::Result<()> {
    let camera = settings.camera;
    let geometry = settings.aoi.geometry();
    let ipc = context.ipc_node()?;
    let frames = FramePublisher::create(&ipc, &context.names, camera, geometry)
        .with_context(|| format!("camera {camera}: frame channel"))?;
    let state_publisher = context.bus.publisher(&context.names.camera_state(camera))?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let calibration: CalibrationId = context.calibration_id();
    let fps = settings.config.fps;
    let period_ns = (1e9 / fps).round() as i64;
    let half_exposure_ns = (settings.config.exposure_us * 500.0) as i64;
    let mut state = CameraState::starting(
        camera,
        format!("aravis:{}", settings.device),
        calibration,
        (geometry.width_px, geometry.height_px),
        fps as f32,
        settings.config.exposure_us as u32,
        realtime_ns(),
    );
    crate::pacing::wait_for_subscribers(&frames, camera, settings.wait_subscribers, &shutdown);
    let mut strobe_commands = StrobeCommands::open(context, camera)?;

    let mut last_frame_id = 0u64;
    let mut last_state_ns = 0i64;
    let mut since_state = 0u64;
    let mut outage_since: Option<Instant> = None;
    let mut counted = (0u64, 0u64);
    let mut refusals_shown = false;
    while !shutdown.requested() {
        let device = resolve(&settings.device);
        let mut session = match Session::start(&device, &settings.config, settings.buffers) {
            Ok(session) => session,
            Err(e) => {
                if outage_since.is_none() {
                    eprintln!("camera {camera}: {e}; looking for it every second");
                    outage_since = Some(Instant::now());
                }
                state.status = CameraStatus::Disconnected;
                state.produced_ns = realtime_ns();
                state_publisher.put(&state)?;
                health.maybe_report(realtime_ns(), HealthState::Failed, || e.to_string())?;
                sleep_unless(&shutdown, Duration::from_secs(1));
                continue;
            }
        };
        if let Some(since) = outage_since.take() {
            state.reconnects += 1;
            eprintln!(
                "camera {camera}: {device} back after {:.1} s (reconnect {})",
                since.elapsed().as_secs_f64(),
                state.reconnects
            );
        }
        for setting in &session.settings {
            if setting.outcome != SettingOutcome::Accepted || !refusals_shown {
                eprintln!("camera {camera}: {setting}");
            }
        }
        refusals_shown = true;
        state.strobe = strobe_state(&settings.config.strobe, &session.settings);
        state.temperature_c = session.temperature_c();
        eprintln!(
            "camera {camera}: aravis backend, {device}, {}x{} Mono8 at {fps} fps on {}",
            geometry.width_px,
            geometry.height_px,
            context.names.frames_service(camera)
        );
        // In the frame header as centi-dB, as the camera holds it.
        let gain_cdb = session.gain_db().map_or(0, |g| {
            (g * 100.0).round().clamp(0.0, f64::from(u32::MAX)) as u32
        });
        let mut clock = ClockMap::new();
        let mut last_frame = Instant::now();
        let base = counted;
        loop {
            if shutdown.requested() {
                break;
            }
            if let Some(strobe) =
                strobe_commands.serve(&session, settings.config.strobe.as_ref())?
            {
                state.strobe = strobe;
            }
            let incomplete_before = session.incomplete_frames;
            match session.next(Duration::from_millis(50)) {
                FrameWait::Frame(frame) => {
                    last_frame = Instant::now();
                    // The camera's timestamp marks the start of exposure.
                    let capture_ns =
                        clock.map(frame.camera_ns, frame.arrival_ns) + half_exposure_ns;
                    // Both cameras of a hardware-triggered pair see the same trigger
                    // instant: its place on the trigger grid is the shared frame_id.
                    let grid = ((capture_ns + period_ns / 2) / period_ns) as u64;
                    let frame_id = grid.max(last_frame_id + 1);
                    let pixels = frame.pixels();
                    if pixels.len() != geometry.frame_bytes() {
                        continue;
                    }
                    let header = FrameHeader {
                        frame_id,
                        capture_ns,
                        exposure_us: settings.config.exposure_us as u32,
                        gain_cdb,
                        calibration_id: calibration.0,
                        offset_x_px: settings.aoi.offset_x_px,
                        offset_y_px: settings.aoi.offset_y_px,
                        ..FrameHeader::default()
                    };
                    frames
                        .publish(header, realtime_ns, |out| out.copy_from_slice(pixels))
                        .with_context(|| format!("camera {camera}: publishing frame {frame_id}"))?;
                    last_frame_id = frame_id;
                    state.last_frame_id = frame_id;
                    state.frames_published += 1;
                    since_state += 1;
                    health.handled(realtime_ns() - capture_ns);
                }
                FrameWait::Incomplete(why) => {
                    if incomplete_before < 3 {
                        eprintln!("camera {camera}: incomplete buffer ({why}): not published");
                    }
                }
                FrameWait::Timeout => {}
            }
            counted = (
                base.0 + session.incomplete_frames,
                base.1 + session.lost_frames,
            );
            state.incomplete_frames = counted.0;
            state.lost_frames = counted.1;
            state.frames_dropped = counted.0 + counted.1;
            state.clock_offset_ns = clock.offset_ns();
            state.clock_drift_ppm = clock.drift_ppm();
            let silent = last_frame.elapsed();
            let gone = silent >= settings.lost_after || session.control_lost();
            let now = realtime_ns();
            if gone || now - last_state_ns >= STATE_PERIOD_NS {
                state.status = if gone {
                    CameraStatus::Disconnected
                } else if silent > Duration::from_nanos(2 * period_ns as u64) {
                    CameraStatus::Stalled
                } else {
                    CameraStatus::Streaming
                };
                let elapsed = (now - last_state_ns).max(1);
                state.measured_fps = (since_state as f64 * 1e9 / elapsed as f64) as f32;
                state.produced_ns = now;
                state_publisher.put(&state)?;
                since_state = 0;
                last_state_ns = now;
                if gone {
                    state.temperature_c = None;
                } else if state.temperature_c.is_some() {
                    state.temperature_c = session.temperature_c();
                }
            }
            let (incomplete, lost) = counted;
            health.skipped_frames = incomplete + lost;
            let health_state = if gone {
                HealthState::Failed
            } else if incomplete + lost > 0 {
                HealthState::Degraded
            } else {
                HealthState::Ok
            };
            health.maybe_report(now, health_state, || {
                format!(
                    "{incomplete} incomplete, {lost} lost, {} reconnects",
                    state.reconnects
                )
            })?;
            if gone {
                eprintln!(
                    "camera {camera}: {device} lost: {}; looking for it every second",
                    if session.control_lost() {
                        "its control channel stopped answering".to_owned()
                    } else {
                        format!("no frame for {:.1} s", silent.as_secs_f64())
                    }
                );
                outage_since = Some(Instant::now() - silent);
                break;
            }
        }
    }
    state.status = CameraStatus::Disconnected;
    state.produced_ns = realtime_ns();
    state_publisher.put(&state)?;
    eprintln!(
        "camera {camera}: stopping after {} frames ({} incomplete, {} lost)",
        state.frames_published, state.incomplete_frames, state.lost_frames
    );
    Ok(())
}

fn sleep_unless(shutdown: &Shutdown, total: Duration) {
    let until = Instant::now() + total;
    while !shutdown.requested() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
}
