//! The camera node's one loop, whatever the backend: operators' strobe commands from a typed
//! inbox, then the next frame from the [`Source`] (the synthetic rig on the trigger grid, or
//! a GenICam camera's buffers) into shared memory, and the camera's state and health.

use std::time::Duration;

use anyhow::Context;

use messages::{
    CalibrationId, CameraId, CameraState, CameraStatus, Command, Event, EventKind, FrameHeader,
    HealthState, OperatorCommand, StrobeState,
};
use nodekit::{HealthReporter, Inbox, Next, NodeContext, Shutdown, realtime_ns};
use transport::{Aoi, FramePublisher};

/// What the loop needs of a frame source.
pub trait Source {
    /// The camera state's backend, e.g. `sim` or `aravis:<device>`.
    fn backend(&self) -> String;
    fn aoi(&self) -> Aoi;
    fn calibration_id(&self) -> CalibrationId;
    fn fps(&self) -> f64;
    fn exposure_us(&self) -> u32;
    /// Waits, bounded (a frame period, or 50 ms), for the next frame and publishes it into
    /// `frames`; keeps `state`'s counts, clock and status up to date.
    fn capture(
        &mut self,
        frames: &mut Frames<'_>,
        state: &mut CameraState,
        shutdown: &Shutdown,
    ) -> anyhow::Result<Captured>;
    /// The health to report now.
    fn health(&self, state: &CameraState) -> HealthState;
    /// Its detail, made only when a report goes out (once a second, not every frame).
    fn health_detail(&self, state: &CameraState) -> String;
    /// Carries out an operator's strobe setting (0 µs: off): the strobe then in force, or
    /// why not.
    fn set_strobe(&mut self, duration_us: u32) -> Result<Option<StrobeState>, String>;
}

/// What one [`Source::capture`] did.
#[derive(Debug, PartialEq, Eq)]
pub enum Captured {
    /// A frame went out, exposed around this instant (ns, this host's clock).
    Frame { capture_ns: i64 },
    /// No frame this time (an incomplete buffer, a timeout).
    Nothing,
    /// The camera is gone: its state goes out at once and it is looked for again.
    Gone,
}

/// The frame channel as a source sees it.
pub struct Frames<'a> {
    publisher: &'a FramePublisher,
    camera: CameraId,
    service: String,
}

impl Frames<'_> {
    /// The shared-memory service the frames go to, for the log.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Publishes one frame; `fill` writes its pixels into shared memory.
    pub fn publish(
        &mut self,
        header: FrameHeader,
        fill: impl FnOnce(&mut [u8]),
    ) -> anyhow::Result<()> {
        let frame_id = header.frame_id;
        self.publisher
            .publish(header, realtime_ns, fill)
            .with_context(|| format!("camera {}: publishing frame {frame_id}", self.camera))
    }
}

pub struct Settings {
    pub camera: CameraId,
    /// Frame subscribers to wait for (bounded) before the first frame.
    pub wait_subscribers: usize,
}

/// The longest a camera waits for its subscribers before streaming anyway.
const SUBSCRIBER_WAIT: Duration = Duration::from_secs(10);

/// How often the camera's state goes out while all is well.
const STATE_PERIOD_NS: i64 = 500_000_000;

/// The graph's consumers (detector, watchdog, recorder) see the first frame: the audit trail
/// is complete and a re-processing of it starts from the same state as the nodes.
fn wait_for_subscribers(
    frames: &FramePublisher,
    camera: CameraId,
    wanted: usize,
    shutdown: &Shutdown,
) {
    let waiting = std::time::Instant::now();
    while frames.subscribers() < wanted
        && waiting.elapsed() < SUBSCRIBER_WAIT
        && !shutdown.requested()
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    if frames.subscribers() < wanted {
        eprintln!(
            "camera {camera}: {} of {wanted} frame subscribers after {SUBSCRIBER_WAIT:?}; streaming anyway",
            frames.subscribers(),
        );
    }
}

/// The node's loop until shutdown.
pub fn run(
    context: &NodeContext,
    settings: Settings,
    source: &mut dyn Source,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let camera = settings.camera;
    let geometry = source.aoi().geometry();
    let ipc = context.ipc_node()?;
    let publisher = FramePublisher::create(&ipc, &context.names, camera, geometry)
        .with_context(|| format!("camera {camera}: frame channel"))?;
    let state_topic = context.names.camera_state(camera);
    let state_publisher = context
        .bus
        .publisher(&state_topic)
        .with_context(|| format!("camera {camera}: {}", state_topic.key()))?;
    let events = context.bus.publisher(&context.names.events())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    // Commands are rare: a short queue, polled between frames, never waited on.
    let inbox = Inbox::new(16, Duration::ZERO, shutdown);
    let _commands = inbox.subscribe(&context.bus, &context.names.command(), |c| c)?;
    let answer = |kind: EventKind, text: String| -> anyhow::Result<()> {
        eprintln!("{}: {text}", context.name);
        events.put(&Event::new(
            context.name.as_str(),
            realtime_ns(),
            kind,
            text,
        ))?;
        Ok(())
    };

    let mut state = CameraState::starting(
        camera,
        source.backend(),
        source.calibration_id(),
        (geometry.width_px, geometry.height_px),
        source.fps() as f32,
        source.exposure_us(),
        realtime_ns(),
    );
    wait_for_subscribers(&publisher, camera, settings.wait_subscribers, &shutdown);
    let mut frames = Frames {
        publisher: &publisher,
        camera,
        service: context.names.frames_service(camera).to_string(),
    };
    let mut last_state_ns = realtime_ns();
    let mut since_state = 0u64;
    let mut refusals = Refusals::default();
    'frames: while !shutdown.requested() {
        loop {
            match inbox.next() {
                Next::Input(command) => {
                    if let Some((kind, text)) = serve(source, &mut state, camera, &command) {
                        answer(kind, text)?;
                    }
                }
                // Refused by the bus (forged, replayed, oversized): the camera cannot tell
                // whose it was, so it says so for any, a few times a second at most (anyone
                // on the bus can send these as fast as it likes; the frames come first).
                Next::Garbage(why) => {
                    if refusals.allow(realtime_ns()) {
                        answer(
                            EventKind::CommandRejected { why: why.clone() },
                            format!("strobe command refused: {why}"),
                        )?;
                    }
                }
                Next::Tick => break,
                Next::Stop => break 'frames,
            }
        }
        let captured = source.capture(&mut frames, &mut state, &shutdown)?;
        if let Captured::Frame { capture_ns } = captured {
            state.frames_published += 1;
            since_state += 1;
            health.handled(realtime_ns() - capture_ns);
        }
        let now = realtime_ns();
        let gone = captured == Captured::Gone;
        if gone || now - last_state_ns >= STATE_PERIOD_NS {
            let elapsed = (now - last_state_ns).max(1);
            state.measured_fps = (since_state as f64 * 1e9 / elapsed as f64) as f32;
            state.produced_ns = now;
            state_publisher.put(&state)?;
            since_state = 0;
            last_state_ns = now;
        }
        health.skipped_frames = state.frames_dropped;
        let health_state = source.health(&state);
        health.maybe_report(now, health_state, || source.health_detail(&state))?;
    }
    state.status = CameraStatus::Disconnected;
    state.produced_ns = realtime_ns();
    state_publisher.put(&state)?;
    eprintln!(
        "camera {camera}: stopping after {} frames ({} incomplete, {} lost, {} dropped in all)",
        state.frames_published, state.incomplete_frames, state.lost_frames, state.frames_dropped
    );
    Ok(())
}

/// An operator's command, if it is a strobe setting for this camera: authenticated by the
/// bus (MAC, nonce), inside its time window, then carried out; the answer for `events`.
fn serve(
    source: &mut dyn Source,
    state: &mut CameraState,
    camera: CameraId,
    command: &OperatorCommand,
) -> Option<(EventKind, String)> {
    let Command::SetStrobe {
        camera: wanted,
        duration_us,
    } = command.command
    else {
        return None;
    };
    if wanted != camera {
        return None;
    }
    let refused = |why: String| {
        Some((
            EventKind::CommandRejected { why: why.clone() },
            format!("strobe of camera {camera} refused: {why}"),
        ))
    };
    if let Err(why) = command.check_issued(realtime_ns()) {
        return refused(why);
    }
    match source.set_strobe(duration_us) {
        Ok(strobe) => {
            state.strobe = strobe;
            Some((
                EventKind::CommandAccepted {
                    operator: command.operator.clone(),
                },
                format!(
                    "strobe of camera {camera} set to {duration_us} us by {}",
                    command.operator
                ),
            ))
        }
        Err(why) => refused(why),
    }
}

/// Answers to commands the bus refused: at most [`Refusals::PER_SECOND`] a second; the rest
/// go unanswered.
#[derive(Default)]
struct Refusals {
    second: i64,
    answered: u32,
}

impl Refusals {
    const PER_SECOND: u32 = 5;

    fn allow(&mut self, now_ns: i64) -> bool {
        let second = now_ns.div_euclid(1_000_000_000);
        if second != self.second {
            (self.second, self.answered) = (second, 0);
        }
        self.answered += 1;
        self.answered <= Self::PER_SECOND
    }
}

/// Sleeps `total`, waking early for a shutdown.
pub fn sleep_unless(shutdown: &Shutdown, total: Duration) {
    let until = std::time::Instant::now() + total;
    while !shutdown.requested() && std::time::Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20).min(total));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_commands_are_answered_a_few_times_a_second() {
        let mut refusals = Refusals::default();
        let answered = (0..100)
            .filter(|i| refusals.allow(5_000_000_000 + i * 1_000_000))
            .count();
        assert_eq!(answered, Refusals::PER_SECOND as usize);
        assert!(refusals.allow(6_000_000_000), "a new second answers again");
    }
}
