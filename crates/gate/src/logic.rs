//! The gate's decision, sample by sample (docs/design.md §6). No I/O and no clock of its own: every
//! call gets the arbiter's monotonic time (deadlines) and realtime (message validity, the
//! producers' clocks).
//!
//! Every entry point that can only make things worse (a motion flag, a lost node, a bad
//! input, an expired deadline) answers with a gate message at once when the gate is
//! enabled: inhibit is immediate. Enabling waits for a gaze sample and the settle time.

use std::collections::BTreeMap;

use messages::{
    ArbiterMode, CalibrationId, CameraId, CameraState, CameraStatus, Command, Gate, GateState,
    Gaze, GazeSource, Health, HealthState, MissingReason, Motion, MotionFlags, MotionHeld,
    NodeName, PlanId, Reason, ReasonSet,
};

/// The measurement's own uncertainty counted against a tolerance: a displacement plus two
/// of its sigmas must stay within it (a one-sided 97.7 % bound for a normal error).
pub const SIGMAS: f64 = 2.0;
/// A gaze sample whose confidence is below this inhibits (the solver's confidence: residuals,
/// conditioning, contour coverage).
pub const MIN_CONFIDENCE: f32 = 0.3;
/// More frames than this missing at once from one camera is a system fault that latches
/// (fewer are a lost frame or two, which the deadlines already cover).
pub const FRAME_DROP_LIMIT: u32 = 10;
/// A producer's clock this far from ours, or a step of our own realtime clock this large
/// against our monotonic one, is clock skew (PTP keeps a clinic's hosts within microseconds).
pub const CLOCK_SKEW_LIMIT_NS: i64 = 50_000_000;
/// How far another host's clock may stand from the arbiter's host's, as its launcher
/// measures it over the bus, beyond half the round trip of the measurement: further, the
/// beam interface's checks of the gate's times (2 ms, dead_man.rs) and the messages' own
/// times cannot be trusted, and the arbiter latches. PTP keeps hosts within microseconds.
pub const HOST_CLOCK_LIMIT_NS: i64 = 10_000_000;

#[derive(Clone, Debug)]
pub struct Settings {
    /// Gaze older than this (arbiter's monotonic clock) inhibits.
    pub gaze_deadline_ns: i64,
    /// A camera's watchdog verdict older than this inhibits.
    pub motion_deadline_ns: i64,
    /// Capture to arrival: a sample older than this is stale however fresh its delivery.
    pub max_latency_ns: i64,
    /// How long one gate message stays valid.
    pub validity_ns: i64,
    /// All conditions must hold this long before ENABLE.
    pub settle_ns: i64,
    pub tolerance_mm: f64,
    pub tolerance_deg: f64,
    /// Sigmas of the measurement's own uncertainty added to a displacement or rotation
    /// before it is compared with its tolerance.
    pub sigmas: f64,
    pub min_confidence: f32,
    /// Gaze samples averaged into the reference.
    pub reference_samples: usize,
    /// Largest distance of one of them from their mean, mm.
    pub reference_spread_mm: f64,
    pub required_nodes: Vec<NodeName>,
    /// More frames missing at once than this is a system fault.
    pub frame_drop_limit: u32,
    /// Largest accepted difference between a producer's clock and ours, and the largest
    /// jump of our own realtime clock against our monotonic one.
    pub clock_skew_limit_ns: i64,
    pub calibration_id: CalibrationId,
    pub plan_id: PlanId,
    /// A required node whose signed health is older than this is missing: presence is a
    /// heartbeat, never a liveliness token alone.
    pub heartbeat_deadline_ns: i64,
    /// Whether samples solved with the population's eye optics may enable (the plan's).
    pub allow_uncalibrated_optics: bool,
}

/// Motion verdicts kept per camera, to find the one of a gaze sample's frame.
const MOTION_HISTORY: usize = 8;

/// Consecutive messages of one stream dated further in our past than the skew limit before
/// the producer's clock is blamed. One late message is a late delivery (a busy machine), not
/// a clock: it is stale, and the deadlines inhibit for it; a clock behind ours dates them all.
const SKEW_RUN: u32 = 16;

/// How long, on our monotonic clock, such a run must have lasted too. A stall of the host or
/// a retransmission holds a stream back and then delivers its backlog at once, every message
/// of it late: a run of 16 arriving within milliseconds (latched on 2026-12-25 after a
/// 147 ms stall). A clock behind ours keeps dating them late, however long we wait. Its
/// messages are stale meanwhile, so the gate inhibits for them until the latch.
const SKEW_RUN_NS: i64 = 1_000_000_000;

/// A stream's newest messages in a row dated beyond the skew limit in our past.
#[derive(Clone, Copy, Default)]
struct LateRun {
    count: u32,
    /// Our monotonic clock at the arrival of the run's first message.
    since_mono_ns: i64,
}

/// The streams whose producers' clocks are checked, each with its own run of late dates.
#[derive(Clone, Copy)]
enum Stream {
    Gaze,
    Motion(CameraId),
    Camera(CameraId),
}

impl Stream {
    fn index(self) -> usize {
        match self {
            Stream::Gaze => 0,
            Stream::Motion(c) => 1 + c.index(),
            Stream::Camera(c) => 3 + c.index(),
        }
    }
}

/// A change of the gate's state or mode, for `events`.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub from: GateState,
    pub to: GateState,
    pub from_mode: ArbiterMode,
    pub mode: ArbiterMode,
    pub reasons: ReasonSet,
}

/// Something the arbiter concluded that is not a gate message, for `events` and the log.
#[derive(Clone, Debug, PartialEq)]
pub enum Notice {
    /// A system fault latched: the reason and what caused it.
    Latched(Reason, String),
    ReferenceSet {
        tumour_mm: [f64; 3],
        samples: usize,
        /// Largest distance of a sample's tumour from the mean, mm.
        spread_mm: f64,
    },
    CommandAccepted(String, Command),
}

pub type Decision = (Gate, Option<Transition>);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Presence {
    /// Its newest signed heartbeat arrived at this instant (monotonic).
    Heard(i64),
    /// Heard, then its liveliness went: a fault that latches.
    Lost,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Reference {
    tumour_mm: [f64; 3],
    axis: [f64; 3],
    torsion_deg: f64,
}

/// Reference capture in progress: the last consecutive good samples (tumour, axis, torsion).
#[derive(Clone, Debug, Default)]
struct Capture {
    /// Samples produced before this (realtime) predate the request.
    after_ns: i64,
    samples: std::collections::VecDeque<([f64; 3], [f64; 3], f64)>,
}

pub struct GateLogic {
    settings: Settings,
    armed: bool,
    reference: Option<Reference>,
    capture: Option<Capture>,
    gaze: Option<(Gaze, i64)>,
    /// Each camera's newest motion verdicts with their arrival (monotonic, realtime), newest
    /// last.
    motion: [std::collections::VecDeque<(Motion, i64, i64)>; 2],
    /// The reference epoch in force (0: none).
    epoch: u64,
    cameras: [Option<CameraStatus>; 2],
    presence: BTreeMap<NodeName, Presence>,
    latched: ReasonSet,
    /// Set by a bad input, cleared by the next decision: it inhibits and restarts settling.
    bad_input: bool,
    clear_since_ns: Option<i64>,
    state: GateState,
    mode: ArbiterMode,
    seq: u64,
    last_published_ns: i64,
    /// realtime - monotonic at the last call: a jump of our own clock.
    clock_offset_ns: Option<i64>,
    /// Our own realtime clock jumped: every validity we sign is suspect, and the beam
    /// interface refuses this run from then on.
    own_clock_jumped: bool,
    /// Per [`Stream`]: its newest messages in a row dated beyond the skew limit in our past.
    dated_behind: [LateRun; 5],
    notices: Vec<Notice>,
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn angle_deg(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let norms = distance(a, &[0.0; 3]) * distance(b, &[0.0; 3]);
    (dot / norms).clamp(-1.0, 1.0).acos().to_degrees()
}

impl GateLogic {
    pub fn new(settings: Settings) -> GateLogic {
        GateLogic {
            settings,
            armed: false,
            reference: None,
            capture: None,
            gaze: None,
            motion: Default::default(),
            epoch: 0,
            cameras: [None, None],
            presence: BTreeMap::new(),
            latched: ReasonSet::EMPTY,
            bad_input: false,
            clear_since_ns: None,
            state: GateState::Inhibit,
            mode: ArbiterMode::Disarmed,
            seq: 0,
            last_published_ns: i64::MIN / 2,
            clock_offset_ns: None,
            own_clock_jumped: false,
            dated_behind: [LateRun::default(); 5],
            notices: Vec::new(),
        }
    }

    /// What happened since the last call, oldest first.
    pub fn take_notices(&mut self) -> Vec<Notice> {
        std::mem::take(&mut self.notices)
    }

    fn latch(&mut self, reason: Reason, why: String) {
        if !self.latched.contains(reason) {
            self.latched.insert(reason);
            self.notices.push(Notice::Latched(reason, why));
        }
    }

    /// An authenticated operator command (commands.rs checked it).
    pub fn on_command(
        &mut self,
        operator: &str,
        command: Command,
        mono_ns: i64,
        real_ns: i64,
    ) -> Decision {
        self.clock(mono_ns, real_ns);
        match command {
            Command::Arm => self.armed = true,
            Command::Disarm => self.armed = false,
            // The main loop makes the epoch and calls `set_reference` with it.
            Command::SetReference => {}
            Command::ResetLatch => self.latched = ReasonSet::EMPTY,
            // The camera node's to carry out and to answer.
            Command::SetStrobe { .. } => return self.decide(mono_ns, real_ns),
        }
        self.notices
            .push(Notice::CommandAccepted(operator.to_owned(), command));
        self.decide(mono_ns, real_ns)
    }

    /// Starts a reference capture of `epoch` from the samples produced from now on.
    pub fn set_reference(&mut self, epoch: u64, real_ns: i64) {
        self.reference = None;
        self.epoch = epoch;
        self.capture = Some(Capture {
            after_ns: real_ns,
            ..Capture::default()
        });
    }

    /// The epoch being captured, while a reference capture is in progress: the main loop
    /// announces it again for nodes that join meanwhile.
    pub fn capturing(&self) -> Option<u64> {
        self.capture.as_ref().map(|_| self.epoch)
    }

    /// The arbiter was restarted after a failure: nothing enables until an operator reset.
    pub fn latch_restart(&mut self, restarts: u32) {
        self.latch(
            Reason::NodeFailed,
            format!("the arbiter was restarted after a failure ({restarts} so far)"),
        );
    }

    /// Arms without a command: the synthetic demo only (`--auto-arm`).
    pub fn arm(&mut self) {
        self.armed = true;
    }

    /// An input that did not decode or authenticate.
    pub fn on_bad_input(&mut self, mono_ns: i64, real_ns: i64) -> Decision {
        self.clock(mono_ns, real_ns);
        self.bad_input = true;
        self.decide(mono_ns, real_ns)
    }

    pub fn on_alive(
        &mut self,
        node: NodeName,
        alive: bool,
        mono_ns: i64,
        real_ns: i64,
    ) -> Option<Decision> {
        self.clock(mono_ns, real_ns);
        // A token proves nothing (anyone may declare one): only the loss of a node that
        // was heard counts, as the fast path of a killed process.
        let heard = matches!(self.presence.get(&node), Some(Presence::Heard(_)));
        if !alive && heard {
            if self.settings.required_nodes.contains(&node) {
                self.latch(Reason::NodeLost, format!("node {node} lost its liveliness"));
            }
            self.presence.insert(node, Presence::Lost);
        }
        self.worsened(mono_ns, real_ns)
    }

    /// A node's signed health (the bus checked that `health.node` signed it): its heartbeat.
    pub fn on_health(&mut self, health: &Health, mono_ns: i64, real_ns: i64) -> Option<Decision> {
        self.clock(mono_ns, real_ns);
        // A heartbeat after a loss is the node back (restarted): the loss stays latched.
        if let Ok(node) = NodeName::new(&health.node) {
            self.presence.insert(node, Presence::Heard(mono_ns));
        }
        let required = self
            .settings
            .required_nodes
            .iter()
            .any(|n| n.as_str() == health.node);
        if required && health.state == HealthState::Failed {
            self.latch(
                Reason::NodeFailed,
                format!("node {} reports failure: {}", health.node, health.detail),
            );
        }
        self.worsened(mono_ns, real_ns)
    }

    /// Another host's clock against ours: beyond [`HOST_CLOCK_LIMIT_NS`] (net of half the
    /// measurement's round trip), latched.
    pub fn on_host_clock(
        &mut self,
        clock: &messages::ClockOffset,
        mono_ns: i64,
        real_ns: i64,
    ) -> Option<Decision> {
        self.clock(mono_ns, real_ns);
        let off = clock.offset_ns.saturating_abs();
        if off.saturating_sub(clock.round_trip_ns.max(0) / 2) > HOST_CLOCK_LIMIT_NS {
            self.latch(
                Reason::ClockSkew,
                format!(
                    "host {}'s clock is {:.1} ms {} the arbiter's host's (round trip {:.1} ms)",
                    clock.host,
                    off as f64 / 1e6,
                    if clock.offset_ns < 0 {
                        "behind"
                    } else {
                        "ahead of"
                    },
                    clock.round_trip_ns as f64 / 1e6
                ),
            );
        }
        self.worsened(mono_ns, real_ns)
    }

    pub fn on_camera(
        &mut self,
        camera: &CameraState,
        mono_ns: i64,
        real_ns: i64,
    ) -> Option<Decision> {
        self.clock(mono_ns, real_ns);
        self.check_ids_and_clock(
            Stream::Camera(camera.camera),
            "camera state",
            (camera.calibration_id, None),
            camera.produced_ns,
            mono_ns,
            real_ns,
        );
        self.cameras[camera.camera.index()] = Some(camera.status);
        self.worsened(mono_ns, real_ns)
    }

    pub fn on_motion(&mut self, motion: Motion, mono_ns: i64, real_ns: i64) -> Option<Decision> {
        self.clock(mono_ns, real_ns);
        if motion.frames_dropped > self.settings.frame_drop_limit {
            self.latch(
                Reason::FramesDropped,
                format!(
                    "camera {:?}: {} frames missing at once (limit {})",
                    motion.camera, motion.frames_dropped, self.settings.frame_drop_limit
                ),
            );
        }
        self.check_ids_and_clock(
            Stream::Motion(motion.camera),
            "motion",
            (motion.calibration_id, None),
            motion.produced_ns,
            mono_ns,
            real_ns,
        );
        let history = &mut self.motion[motion.camera.index()];
        history.push_back((motion, mono_ns, real_ns));
        if history.len() > MOTION_HISTORY {
            history.pop_front();
        }
        self.worsened(mono_ns, real_ns)
    }

    /// A gaze sample: always answered with a gate message.
    pub fn on_gaze(&mut self, gaze: Gaze, mono_ns: i64, real_ns: i64) -> Decision {
        self.clock(mono_ns, real_ns);
        self.check_ids_and_clock(
            Stream::Gaze,
            "gaze",
            (gaze.calibration_id, Some(gaze.plan_id)),
            gaze.produced_ns,
            mono_ns,
            real_ns,
        );
        self.gaze = Some((gaze, mono_ns));
        self.accumulate_reference(mono_ns, real_ns);
        self.decide(mono_ns, real_ns)
    }

    /// Between inputs: a gate message when the last one is `heartbeat_ns` old, or at once
    /// when a deadline has just passed with the gate enabled.
    pub fn on_tick(&mut self, mono_ns: i64, real_ns: i64, heartbeat_ns: i64) -> Option<Decision> {
        self.clock(mono_ns, real_ns);
        if mono_ns.saturating_sub(self.last_published_ns) >= heartbeat_ns {
            return Some(self.decide(mono_ns, real_ns));
        }
        self.worsened(mono_ns, real_ns)
    }

    /// A decision now if something forbids enabling and the gate is enabled or settling.
    /// Whatever the state, anything adverse restarts the settle time: a blink seen while
    /// settling must not be forgotten because a clean verdict followed it before the next
    /// gaze sample. A restarted settle time is published too, so that every change of the
    /// gate's course is in the record, at the instant it was decided (re-processing runs the
    /// gate again on those instants).
    fn worsened(&mut self, mono_ns: i64, real_ns: i64) -> Option<Decision> {
        if self.eye_reasons(mono_ns, real_ns).is_empty() {
            return None;
        }
        let was_settling = self.clear_since_ns.take().is_some();
        (self.state == GateState::Enable || was_settling).then(|| self.decide(mono_ns, real_ns))
    }

    /// Whether our own realtime clock has jumped in this run: the run is over (the beam
    /// interface, on the same host, refuses it), and only a new one can enable again.
    pub fn own_clock_jumped(&self) -> bool {
        self.own_clock_jumped
    }

    /// Our own realtime clock against our monotonic one: a step is a clock jump.
    fn clock(&mut self, mono_ns: i64, real_ns: i64) {
        let offset = real_ns - mono_ns;
        if let Some(previous) = self.clock_offset_ns
            && (offset - previous).abs() > self.settings.clock_skew_limit_ns
        {
            self.own_clock_jumped = true;
            self.latch(
                Reason::ClockSkew,
                format!(
                    "the arbiter's realtime clock jumped by {:.1} ms",
                    (offset - previous) as f64 / 1e6
                ),
            );
        }
        self.clock_offset_ns = Some(offset);
    }

    fn check_ids_and_clock(
        &mut self,
        stream: Stream,
        what: &str,
        (calibration, plan): (CalibrationId, Option<PlanId>),
        produced_ns: i64,
        mono_ns: i64,
        real_ns: i64,
    ) {
        if calibration != self.settings.calibration_id {
            self.latch(
                Reason::CalibrationMismatch,
                format!(
                    "{what} made with calibration {calibration}, the arbiter holds {}",
                    self.settings.calibration_id
                ),
            );
        }
        if let Some(plan) = plan
            && plan != self.settings.plan_id
        {
            self.latch(
                Reason::PlanMismatch,
                format!(
                    "{what} made with plan {plan}, the arbiter holds {}",
                    self.settings.plan_id
                ),
            );
        }
        // Positive: produced in our past.
        let behind = real_ns - produced_ns;
        let limit = self.settings.clock_skew_limit_ns;
        let run = &mut self.dated_behind[stream.index()];
        if behind < -limit {
            // No delivery is early: only a clock ahead of ours dates a message in our future.
            self.latch(
                Reason::ClockSkew,
                format!(
                    "{what} produced {:.1} ms ahead of the arbiter's clock",
                    -behind as f64 / 1e6
                ),
            );
        } else if behind > limit {
            if run.count == 0 {
                run.since_mono_ns = mono_ns;
            }
            run.count = run.count.saturating_add(1);
            let lasted_ns = mono_ns - run.since_mono_ns;
            if run.count >= SKEW_RUN && lasted_ns >= SKEW_RUN_NS {
                let count = run.count;
                self.latch(
                    Reason::ClockSkew,
                    format!(
                        "{what}: {count} messages in a row over {:.0} ms produced more than \
                         {:.1} ms behind the arbiter's clock (newest {:.1} ms)",
                        lasted_ns as f64 / 1e6,
                        limit as f64 / 1e6,
                        behind as f64 / 1e6
                    ),
                );
            }
        } else {
            run.count = 0;
        }
    }

    fn accumulate_reference(&mut self, mono_ns: i64, real_ns: i64) {
        if self.capture.is_none() {
            return;
        }
        // Only samples that would otherwise enable count toward the reference.
        let reasons = self.eye_reasons(mono_ns, real_ns);
        let sample = self
            .fresh_gaze(mono_ns, real_ns)
            .filter(|g| g.produced_ns > self.capture.as_ref().map_or(i64::MAX, |c| c.after_ns))
            .filter(|g| g.reference_epoch == self.epoch)
            .and_then(|g| g.pose.as_ref().ok())
            .map(|p| (p.tumour_mm, p.optic_axis, p.torsion_deg));
        let needed = self.settings.reference_samples;
        let Some(capture) = self.capture.as_mut() else {
            return;
        };
        match sample {
            Some(sample) if reasons.is_empty() => {
                capture.samples.push_back(sample);
                if capture.samples.len() > needed {
                    capture.samples.pop_front();
                }
                if capture.samples.len() < needed {
                    return;
                }
                let n = capture.samples.len() as f64;
                let mut mean = [0.0; 3];
                let mut axis = [0.0; 3];
                let mut torsion = 0.0;
                for (t, a, r) in &capture.samples {
                    for k in 0..3 {
                        mean[k] += t[k] / n;
                        axis[k] += a[k] / n;
                    }
                    torsion += r / n;
                }
                let spread = capture
                    .samples
                    .iter()
                    .map(|(t, _, _)| distance(t, &mean))
                    .fold(0.0, f64::max);
                // Stable samples only: an eye that drifts or turns slowly (no saccade for
                // the watchdog) is no reference. The window slides until it holds still.
                if !(spread <= self.settings.reference_spread_mm) {
                    return;
                }
                self.reference = Some(Reference {
                    tumour_mm: mean,
                    axis,
                    torsion_deg: torsion,
                });
                self.notices.push(Notice::ReferenceSet {
                    tumour_mm: mean,
                    samples: capture.samples.len(),
                    spread_mm: spread,
                });
                self.capture = None;
            }
            // Consecutive samples only: anything that breaks the run starts it again.
            _ => capture.samples.clear(),
        }
    }

    fn fresh_gaze(&self, mono_ns: i64, real_ns: i64) -> Option<&Gaze> {
        self.gaze
            .as_ref()
            .filter(|(g, at)| {
                mono_ns - at <= self.settings.gaze_deadline_ns
                    && real_ns - g.stamp.capture_ns <= self.settings.max_latency_ns
            })
            .map(|(g, _)| g)
    }

    /// Everything but arming, reference, tolerance and settling.
    fn eye_reasons(&self, mono_ns: i64, real_ns: i64) -> ReasonSet {
        let mut reasons = self.latched;
        if !self.latched.is_empty() {
            reasons.insert(Reason::LatchedFault);
        }
        if self.bad_input {
            reasons.insert(Reason::BadInput);
        }
        for node in &self.settings.required_nodes {
            match self.presence.get(node) {
                Some(Presence::Heard(at))
                    if mono_ns - at <= self.settings.heartbeat_deadline_ns => {}
                _ => reasons.insert(Reason::NodeLost),
            }
        }
        match self.fresh_gaze(mono_ns, real_ns) {
            None => reasons.insert(Reason::StaleGaze),
            Some(gaze) => match &gaze.pose {
                Err(MissingReason::DegenerateGeometry) => {
                    reasons.insert(Reason::DegenerateGeometry)
                }
                Err(MissingReason::BadInput) => reasons.insert(Reason::BadInput),
                Err(_) => reasons.insert(Reason::NoGaze),
                Ok(pose) => {
                    if self.epoch != 0 && gaze.reference_epoch != self.epoch {
                        reasons.insert(Reason::OtherReference);
                    }
                    if !gaze.optics_calibrated && !self.settings.allow_uncalibrated_optics {
                        reasons.insert(Reason::UncalibratedOptics);
                    }
                    if gaze.source != GazeSource::Stereo {
                        // The plan format has no monocular allowance: stereo only.
                        reasons.insert(Reason::NoGaze);
                    }
                    if !(gaze.confidence >= self.settings.min_confidence) {
                        reasons.insert(Reason::LowConfidence);
                    }
                    if pose.conditioning.degenerate {
                        reasons.insert(Reason::DegenerateGeometry);
                    }
                }
            },
        }
        for camera in CameraId::BOTH {
            if matches!(
                self.cameras[camera.index()],
                Some(CameraStatus::Stalled | CameraStatus::Disconnected)
            ) {
                reasons.insert(Reason::CameraFault);
            }
            // ENABLE needs this camera's verdict on the gaze sample's frame (one either
            // side: the two arrive in either order), and none of the verdicts around it
            // flagged.
            let history = &self.motion[camera.index()];
            let mut flags = history.back().map(|(m, ..)| m.flags).unwrap_or_default();
            if let Some((gaze, _)) = &self.gaze {
                let frame = gaze.stamp.frame_id;
                let near = |m: &Motion| m.stamp.frame_id.abs_diff(frame) <= 1;
                if !history.iter().any(|(m, ..)| near(m)) {
                    reasons.insert(Reason::StaleMotion);
                }
                for (m, ..) in history.iter().filter(|(m, ..)| near(m)) {
                    flags = MotionFlags(flags.0 | m.flags.0);
                }
            }
            match history.back() {
                Some((_, at, _)) if mono_ns - at <= self.settings.motion_deadline_ns => {
                    let map = [
                        (MotionFlags::BLINK, Reason::Blink),
                        (MotionFlags::SACCADE, Reason::Saccade),
                        (MotionFlags::LID_OCCLUSION, Reason::LidOcclusion),
                        (MotionFlags::BLUR, Reason::Blur),
                        (MotionFlags::UNDEREXPOSED, Reason::LowConfidence),
                        (MotionFlags::OVEREXPOSED, Reason::LowConfidence),
                        (MotionFlags::CAMERA_STALLED, Reason::CameraFault),
                    ];
                    for (flag, reason) in map {
                        if flags.contains(flag) {
                            reasons.insert(reason);
                        }
                    }
                }
                _ => reasons.insert(Reason::StaleMotion),
            }
        }
        reasons
    }

    /// Tolerance reasons against the reference, from the freshest sample.
    fn pose_reasons(&self, mono_ns: i64, real_ns: i64) -> ReasonSet {
        let mut reasons = ReasonSet::EMPTY;
        let Some(reference) = self.reference else {
            reasons.insert(Reason::NoReference);
            return reasons;
        };
        let Some(pose) = self
            .fresh_gaze(mono_ns, real_ns)
            .and_then(|g| g.pose.as_ref().ok())
        else {
            // The eye reasons already say why there is no pose.
            return reasons;
        };
        let u = &pose.uncertainty;
        let s = self.settings.sigmas;
        let displacement = distance(&pose.tumour_mm, &reference.tumour_mm);
        // NaN compares false: a non-finite value inhibits too.
        if !(displacement + s * u.tumour_displacement_sigma_mm <= self.settings.tolerance_mm) {
            reasons.insert(Reason::TumourDisplacement);
        }
        // Small rotations: the axis's turn and the torsion's add as a vector.
        let rotation = angle_deg(&pose.optic_axis, &reference.axis)
            .hypot(pose.torsion_deg - reference.torsion_deg);
        let sigma = u.optic_axis_sigma_deg.hypot(u.torsion_sigma_deg);
        if !(rotation + s * sigma <= self.settings.tolerance_deg) {
            reasons.insert(Reason::Rotation);
        }
        reasons
    }

    fn decide(&mut self, mono_ns: i64, real_ns: i64) -> Decision {
        let mut reasons = self.eye_reasons(mono_ns, real_ns);
        self.bad_input = false;
        if !self.armed {
            reasons.insert(Reason::NotArmed);
        }
        reasons = reasons.union(self.pose_reasons(mono_ns, real_ns));
        if reasons.is_empty() {
            let since = *self.clear_since_ns.get_or_insert(mono_ns);
            if mono_ns - since < self.settings.settle_ns {
                reasons.insert(Reason::Settling);
            }
        } else {
            self.clear_since_ns = None;
        }
        let state = if reasons.is_empty() {
            GateState::Enable
        } else {
            GateState::Inhibit
        };
        let mode = if !self.armed {
            ArbiterMode::Disarmed
        } else if !self.latched.is_empty() {
            ArbiterMode::LatchedFault
        } else if state == GateState::Enable {
            ArbiterMode::Enabled
        } else {
            ArbiterMode::ArmedInhibit
        };
        let transition = (state != self.state || mode != self.mode).then_some(Transition {
            from: self.state,
            to: state,
            from_mode: self.mode,
            mode,
            reasons,
        });
        self.state = state;
        self.mode = mode;
        self.seq += 1;
        self.last_published_ns = mono_ns;
        let gate = Gate {
            seq: self.seq,
            state,
            mode,
            reasons,
            produced_ns: real_ns,
            valid_until_ns: real_ns + self.settings.validity_ns,
            stamp: self.gaze.as_ref().map(|(g, _)| g.stamp),
            calibration_id: self.settings.calibration_id,
            plan_id: self.settings.plan_id,
            motion: self.motion.each_ref().map(|history| {
                history.back().map(|(m, _, received_ns)| MotionHeld {
                    frame_id: m.stamp.frame_id,
                    produced_ns: m.produced_ns,
                    received_ns: *received_ns,
                })
            }),
        };
        (gate, transition)
    }
}

#[cfg(test)]
mod tests;
