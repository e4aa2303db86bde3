//! Re-processing in process (docs/design.md §8): a recording's frames through today's
//! detector (`pupil`, per camera), watchdog (`eyewatch`), solver (`gaze`) and arbiter
//! (`gate::Arbiter`), in one thread, on the recorded times.
//!
//! What the live graph decided by timing is taken from the recording ([`schedule`]): which
//! frames each detector and the watchdog took, the order of the solver's pair decisions,
//! when each input reached the arbiter and when it published. What the nodes computed is
//! made again. The clock is the recording's, so two runs over one file give the same
//! results, byte for byte, however busy the machine.

pub mod schedule;

use std::collections::{BTreeMap, VecDeque};

use calibration::Calibration;
use calibration::plan::Plan;
use eyewatch::EyeWatch;
use gate::arbiter::{Arbiter, Input, Output};
use gaze::pairing::Paired;
use gaze::solve::Solver;
use messages::{CameraId, Features, FrameStamp, Gaze, Motion, NodeName, TopicKind};
use recording::frames::{FrameError, Frames};
use recording::{Damage, Entry, Recording};

use schedule::{Arrival, Schedule};

/// The recorded graph's nodes and settings, from its launch file and attachments.
pub struct Setup {
    pub calibration: Option<Calibration>,
    pub plan: Option<Plan>,
    /// Which cameras' detectors ran.
    pub detectors: [bool; 2],
    /// The watchdog's frame period (s), if it ran.
    pub watchdog: Option<f64>,
    /// The arbiter's options, if it ran.
    pub arbiter: Option<gate::Options>,
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("the recorded graph ran an arbiter without a plan attached")]
    NoPlan,
    #[error("the recorded graph ran a solver without a calibration attached")]
    NoCalibration,
    #[error("plan: required node {0:?} is no node name")]
    RequiredNode(String),
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("a re-made result did not turn into JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// What re-processing made, and what it read.
pub struct Outcome {
    /// The re-made results in the order they were made, as JSON.
    pub outputs: Vec<(TopicKind, serde_json::Value)>,
    /// The recorded results (features, motion, gaze, gate), as JSON.
    pub recorded: Vec<(TopicKind, serde_json::Value)>,
    /// Per camera, the frames the recording holds.
    pub frames: [Vec<u64>; 2],
    pub damage: Vec<Damage>,
    /// Recorded time from the first to the last message, ns.
    pub span_ns: i64,
    /// Capture time from the first to the last frame re-processed, ns (a recording whose
    /// cameras started late holds less of them than its span).
    pub frames_span_ns: i64,
    /// How long each pass took (the results never depend on it).
    pub took: [std::time::Duration; 2],
}

/// One camera's detector and its reference epoch.
struct Detect {
    detector: pupil::Detector,
    epoch: u64,
}

struct Steps {
    detect: [Option<Detect>; 2],
    watch: [Option<EyeWatch>; 2],
    watch_settings: [Option<eyewatch::Settings>; 2],
    solver: Option<Solver>,
    arbiter: Option<Arbiter>,
    /// Re-made results waiting for the steps after them, by camera and frame.
    features: [BTreeMap<u64, Features>; 2],
    motion: [BTreeMap<u64, Motion>; 2],
    gaze: BTreeMap<u64, VecDeque<Gaze>>,
    /// The next pair decision, arbiter input and announced epoch to take.
    next_pair: usize,
    next_announced: usize,
    announced: u64,
    next_arrival: usize,
    outputs: Vec<(TopicKind, serde_json::Value)>,
    gate_out: Vec<Output>,
}

/// Results of frames this far behind the newest frame made are no longer waited for.
const WAIT_FRAMES: u64 = 64;

/// Re-processes `recording` with `setup`; `progress` gets the bytes read of each pass
/// (first the schedule, then the frames) and the file's length.
pub fn run(
    recording: &Recording,
    setup: &Setup,
    progress: &mut dyn FnMut(Pass, u64),
) -> Result<Outcome, PipelineError> {
    run_alongside(recording, setup, progress, |_| ()).map(|(outcome, ())| outcome)
}

/// [`run`], and `alongside` on the recorded results in a thread of its own while the frames
/// are re-processed (work on them that need not wait for the re-made ones).
pub fn run_alongside<T: Send>(
    recording: &Recording,
    setup: &Setup,
    progress: &mut dyn FnMut(Pass, u64),
    alongside: impl FnOnce(&[(TopicKind, serde_json::Value)]) -> T + Send,
) -> Result<(Outcome, T), PipelineError> {
    let started = std::time::Instant::now();
    let schedule = Schedule::read(recording, &mut |at| progress(Pass::Schedule, at));
    let read = started.elapsed();
    let (frames, beside) = std::thread::scope(|scope| {
        let beside = scope.spawn(|| alongside(&schedule.recorded));
        let frames = reprocess_frames(recording, setup, &schedule, progress);
        let beside = beside
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (frames, beside)
    });
    let (outputs, seen, frames_span_ns) = frames?;
    let span_ns = schedule.span_ns.map(|(a, b)| b - a).unwrap_or(0);
    let outcome = Outcome {
        outputs,
        recorded: schedule.recorded,
        frames: seen,
        damage: schedule.damage,
        span_ns,
        frames_span_ns,
        took: [read, started.elapsed() - read],
    };
    Ok((outcome, beside))
}

/// The frames pass: the re-made results, the frames seen per camera, and their span (ns).
type Remade = (Vec<(TopicKind, serde_json::Value)>, [Vec<u64>; 2], i64);

fn reprocess_frames(
    recording: &Recording,
    setup: &Setup,
    schedule: &Schedule,
    progress: &mut dyn FnMut(Pass, u64),
) -> Result<Remade, PipelineError> {
    let mut steps = Steps::new(setup, schedule)?;
    let mut frames = Frames::new(recording.names());
    let mut seen: [Vec<u64>; 2] = [Vec::new(), Vec::new()];
    let mut captured: Option<(i64, i64)> = None;
    recording.entries_ahead(|entries| -> Result<(), PipelineError> {
        let mut at_end = false;
        loop {
            let entry = entries.next();
            progress(Pass::Frames, entries.offset());
            match entry {
                Some(Ok(Entry::Message { channel, data, .. })) if channel.kind.is_none() => {
                    frames.push(&channel.topic, &data)?;
                }
                // Damage was reported by the first pass.
                Some(_) => continue,
                None => at_end = true,
            }
            while let Some(frame) = frames.next(at_end)? {
                let record = &frame.record;
                let camera = record.camera;
                seen[camera.index()].push(record.frame_id);
                let at = record.capture_ns;
                captured = Some(captured.map_or((at, at), |(a, b)| (a.min(at), b.max(at))));
                steps.frame(camera, record, frame.pixels, schedule);
                // Frames come in trigger order: every frame before this one is made.
                steps.advance(schedule, Some(record.frame_id.saturating_sub(1)), false)?;
            }
            if at_end {
                break;
            }
        }
        Ok(())
    })?;
    steps.advance(schedule, None, true)?;
    Ok((steps.outputs, seen, captured.map_or(0, |(a, b)| b - a)))
}

/// Which pass over the file [`run`]'s progress is of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    Schedule,
    Frames,
}

impl Steps {
    fn new(setup: &Setup, schedule: &Schedule) -> Result<Steps, PipelineError> {
        let calibration = setup.calibration.as_ref();
        let detect = CameraId::BOTH.map(|camera| {
            setup.detectors[camera.index()].then(|| Detect {
                detector: pupil::Detector::new(
                    pupil::Settings::default(),
                    calibration,
                    camera.index(),
                ),
                epoch: 0,
            })
        });
        let solver = match (&schedule.pairs.is_empty(), calibration) {
            (true, _) => None,
            (false, Some(calibration)) => {
                let settings = setup
                    .plan
                    .as_ref()
                    .map(gaze::solve::Settings::for_plan)
                    .unwrap_or_default();
                Some(Solver::new(calibration, settings))
            }
            (false, None) => return Err(PipelineError::NoCalibration),
        };
        let arbiter = match &setup.arbiter {
            None => None,
            Some(options) => {
                let plan = setup.plan.as_ref().ok_or(PipelineError::NoPlan)?;
                let required = plan
                    .required_nodes
                    .iter()
                    .map(|n| NodeName::new(n).map_err(|_| PipelineError::RequiredNode(n.clone())))
                    .collect::<Result<Vec<_>, _>>()?;
                let settings = options.settings(
                    plan,
                    required,
                    calibration.map(Calibration::id).unwrap_or_default(),
                    plan.id(),
                );
                // The recorded arbiter's epochs, in the order it made them; past them, a
                // count (deterministic, and no recorded one).
                let mut epochs: VecDeque<u64> = schedule.epochs.iter().copied().collect();
                let mut counter = 0u64;
                let start = schedule.timeline.first().map(|(at, _)| *at).unwrap_or(0);
                Some(Arbiter::new(
                    gate::GateLogic::new(settings),
                    "arbiter",
                    options.auto_arm,
                    start,
                    Box::new(move || {
                        epochs.pop_front().unwrap_or_else(|| {
                            counter += 1;
                            counter
                        })
                    }),
                ))
            }
        };
        let mut steps = Steps {
            detect,
            watch: [None, None],
            watch_settings: CameraId::BOTH.map(|camera| {
                setup.watchdog.map(|period_s| {
                    eyewatch::Settings::for_camera(calibration, camera.index(), period_s)
                })
            }),
            solver,
            arbiter,
            features: Default::default(),
            motion: Default::default(),
            gaze: BTreeMap::new(),
            next_pair: 0,
            next_announced: 0,
            announced: 0,
            next_arrival: 0,
            outputs: Vec::new(),
            gate_out: Vec::new(),
        };
        steps.presence(schedule);
        Ok(steps)
    }

    /// What the recorded arbiter knew of the nodes when a later file of a session began:
    /// each node's first recorded heartbeat, at the start (they report once a second). The
    /// first file begins with the graph, when the arbiter had heard no one yet.
    fn presence(&mut self, schedule: &Schedule) {
        let Some(arbiter) = self.arbiter.as_mut() else {
            return;
        };
        if schedule.file_index.is_none_or(|i| i == 0) {
            return;
        }
        let Some(start) = schedule.timeline.first().map(|(at, _)| *at) else {
            return;
        };
        let mut heard = std::collections::BTreeSet::new();
        for (_, arrival) in &schedule.timeline {
            if let Arrival::Health(h) = arrival
                && heard.insert(h.node.clone())
            {
                arbiter.step(Input::Health(h.clone()), start, start, &mut self.gate_out);
            }
        }
        self.gate_out.clear();
    }

    /// One rebuilt frame through the detector and the watchdog of its camera, if the
    /// recorded ones took it.
    fn frame(
        &mut self,
        camera: CameraId,
        record: &recording::FrameRecord,
        pixels: &[u8],
        schedule: &Schedule,
    ) {
        let i = camera.index();
        let stamp = FrameStamp {
            frame_id: record.frame_id,
            capture_ns: record.capture_ns,
            frame_published_ns: record.published_ns,
        };
        let calibration_id = messages::CalibrationId(record.calibration_id);
        let (width, height) = (
            record.frame_width_px as usize,
            record.frame_height_px as usize,
        );
        if let (Some(detect), Some(live)) = (
            self.detect[i].as_mut(),
            schedule.features[i].get(&record.frame_id),
        ) {
            // The live detector re-took its torsion reference when a new epoch was
            // announced: at the first frame measured against it.
            if live.reference_epoch != detect.epoch {
                detect.detector.set_reference();
                detect.epoch = live.reference_epoch;
            }
            let offset = [f64::from(record.offset_x_px), f64::from(record.offset_y_px)];
            let detection = pupil::Image::new(pixels, width, height)
                .map(|image| detect.detector.detect(&image, offset));
            let origin = pupil::Origin {
                camera,
                stamp,
                calibration_id,
                reference_epoch: detect.epoch,
            };
            let features = pupil::features(&origin, detection, live.produced_ns, 0);
            self.emit(TopicKind::Features(camera), &features);
            self.features[i].insert(record.frame_id, features);
        }
        if let (Some(settings), Some(live)) = (
            self.watch_settings[i],
            schedule.motion[i].get(&record.frame_id),
        ) {
            let eye = self.watch[i].get_or_insert_with(|| EyeWatch::new(settings, width, height));
            let verdict = eye.step(record.frame_id, pixels);
            let motion = verdict.motion(camera, stamp, calibration_id, live.produced_ns);
            self.emit(TopicKind::Motion, &motion);
            self.motion[i].insert(record.frame_id, motion);
        }
    }

    /// A re-made result as the recorder writes it: through JSON text, so that an `f32`
    /// reads back as the recorded one does (its shortest decimal, not its `f64` widening).
    fn emit<M: serde::Serialize>(&mut self, kind: TopicKind, message: &M) {
        let value = serde_json::to_vec(message).and_then(|json| serde_json::from_slice(&json));
        if let Ok(value) = value {
            self.outputs.push((kind, value));
        }
    }

    /// The solver and the arbiter as far as their inputs are made (`made_through`: every
    /// frame up to it; `all`: the file is read, nothing more will come).
    fn advance(
        &mut self,
        schedule: &Schedule,
        made_through: Option<u64>,
        all: bool,
    ) -> Result<(), PipelineError> {
        let ready = |frame: u64| all || made_through.is_some_and(|m| frame <= m);
        // Given up on: a result this far behind will not be made.
        let lost = |frame: u64| all || made_through.is_some_and(|m| frame + WAIT_FRAMES < m);
        while let Some(pair) = schedule.pairs.get(self.next_pair) {
            if !ready(pair.frame_id) {
                break;
            }
            self.next_pair += 1;
            let f = pair.frame_id;
            let paired = match pair.alone {
                Some(camera) => self.features[camera.index()]
                    .get(&f)
                    .cloned()
                    .map(Paired::Alone),
                None => match (self.features[0].get(&f), self.features[1].get(&f)) {
                    (Some(l), Some(r)) => Some(Paired::Stereo {
                        left: l.clone(),
                        right: r.clone(),
                    }),
                    _ => None,
                },
            };
            let (Some(paired), Some(solver)) = (paired, self.solver.as_mut()) else {
                continue;
            };
            // The arbiter's newest epoch the live solver had heard of.
            while let Some((at, epoch)) = schedule.announced.get(self.next_announced)
                && *at <= pair.produced_ns
            {
                self.announced = *epoch;
                self.next_announced += 1;
            }
            solver.announce(self.announced);
            let gaze = solver.gaze(&paired, pair.produced_ns);
            solver.learn();
            self.emit(TopicKind::Gaze, &gaze);
            self.gaze.entry(f).or_default().push_back(gaze);
        }
        while let Some((at, arrival)) = schedule.timeline.get(self.next_arrival) {
            let input = match arrival {
                Arrival::Gaze(f) => match self.gaze.get_mut(f).and_then(VecDeque::pop_front) {
                    Some(gaze) => Some(Input::Gaze(gaze)),
                    None if lost(*f) => None,
                    None => break,
                },
                // Each camera's frames come in order: one before the newest is made or never.
                Arrival::Motion(camera, f) => match self.motion[camera.index()].remove(f) {
                    Some(motion) => Some(Input::Motion(motion)),
                    None if ready(*f) => None,
                    None => break,
                },
                Arrival::Stall {
                    camera,
                    stamp,
                    calibration_id,
                    produced_ns,
                } => {
                    let stalled = eyewatch::stalled(*camera, *stamp, *calibration_id, *produced_ns);
                    self.emit(TopicKind::Motion, &stalled);
                    Some(Input::Motion(stalled))
                }
                Arrival::Health(h) => Some(Input::Health(h.clone())),
                Arrival::Camera(c) => Some(Input::Camera(c.clone())),
                Arrival::Command(c) => Some(Input::Command(c.clone())),
                Arrival::HostClock(c) => Some(Input::HostClock(c.clone())),
                Arrival::Tick => Some(Input::Tick),
            };
            self.next_arrival += 1;
            let (Some(input), Some(arbiter)) = (input, self.arbiter.as_mut()) else {
                continue;
            };
            arbiter.step(input, *at, *at, &mut self.gate_out);
            // Taken and given back: no allocation per input.
            let mut outs = std::mem::take(&mut self.gate_out);
            for out in outs.drain(..) {
                if let Output::Gate(gate) = out {
                    self.emit(TopicKind::Gate, &gate);
                }
            }
            self.gate_out = outs;
        }
        // What the steps after a frame no longer need.
        if let Some(m) = made_through {
            let keep = m.saturating_sub(2 * WAIT_FRAMES);
            for map in &mut self.features {
                *map = map.split_off(&keep);
            }
            self.gaze = self.gaze.split_off(&keep);
        }
        Ok(())
    }
}
