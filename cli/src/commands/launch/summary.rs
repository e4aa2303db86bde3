//! What a run did, gathered over Zenoh: frames per camera, gate samples, beam-on fraction,
//! inhibits by reason, the gating path's latency by stage, dropped frames, the watchdog's
//! events, node exits.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};

use serde::Serialize;

use messages::{
    CameraId, CameraState, Event, EventKind, Features, Gate, GateState, Gaze, Health, Motion,
    MotionFlags, Reason,
};
use transport::{Bus, BusError, Subscription};

use crate::stages::{Histogram, StageLatencies, Stages};

#[derive(Default)]
struct CameraCounts {
    frames_published: u64,
    frames_dropped: u64,
    measured_fps: f32,
    features: u64,
    features_with_pupil: u64,
}

/// The watchdog's verdicts on one camera.
#[derive(Default)]
struct MotionCounts {
    verdicts: u64,
    previous: MotionFlags,
    /// Onsets: verdicts with a flag the previous verdict did not have.
    events: BTreeMap<&'static str, u64>,
    /// For each stall: its report's production minus the last frame's publication.
    stall_reported_after_ns: Vec<i64>,
}

/// The solver's samples.
struct GazeCounts {
    samples: u64,
    missing: BTreeMap<String, u64>,
    /// Of the solved samples: optic-axis sigma (deg) and tumour-displacement sigma (mm).
    axis_sigma_deg: Histogram,
    tumour_sigma_mm: Histogram,
}

impl Default for GazeCounts {
    fn default() -> GazeCounts {
        GazeCounts {
            samples: 0,
            missing: BTreeMap::new(),
            axis_sigma_deg: Histogram::new(-6, 3),
            tumour_sigma_mm: Histogram::new(-6, 3),
        }
    }
}

#[derive(Default)]
pub struct Collector {
    cameras: [CameraCounts; 2],
    gaze: GazeCounts,
    motion: [MotionCounts; 2],
    gate_samples: u64,
    enable_samples: u64,
    last_gate: Option<Gate>,
    first_gate_ns: Option<i64>,
    enabled_ns: i64,
    inhibit_samples_by_reason: BTreeMap<&'static str, u64>,
    inhibit_episodes: u64,
    /// Time inhibited, attributed to every reason of each gate message, ns.
    inhibit_ns_by_reason: BTreeMap<&'static str, i64>,
    /// Breaches not yet answered: (what, capture of the first frame that shows it).
    pending_breaches: Vec<(&'static str, i64)>,
    /// (what, breach capture -> beam off, ns) of every breach that began with the beam on.
    breaches: Vec<(&'static str, i64)>,
    /// The beam interface's switches: (its realtime, on).
    beam_switches: Vec<(i64, bool)>,
    /// The gating path's latency by stage.
    stages: Stages,
    /// Latency counts from this long after the first frame reached the gate.
    latency_after_ns: Option<i64>,
    latency_after_s: f64,
    first_stamped_gate_ns: Option<i64>,
    undecodable: u64,
    skipped_by_node: BTreeMap<String, u64>,
    health_detail: BTreeMap<String, String>,
    node_exits: Vec<NodeExit>,
}

#[derive(Clone, Debug, Serialize)]
pub struct NodeExit {
    pub node: String,
    pub status: String,
    pub after_s: f64,
    pub restarted: bool,
}

#[derive(Debug, Serialize)]
pub struct CameraSummary {
    pub frames_published: u64,
    pub frames_dropped: u64,
    pub measured_fps: f32,
    pub features: u64,
    pub features_with_pupil: u64,
}

#[derive(Debug, Serialize)]
pub struct MotionSummary {
    pub verdicts: u64,
    /// Onsets by flag name (blink, saccade, lid_occlusion, camera_stalled, ...).
    pub events: BTreeMap<&'static str, u64>,
    /// Per stall, how long after the last frame's publication the watchdog reported it.
    pub stall_reported_after_ms: Vec<f64>,
}

#[derive(Debug, Serialize)]
pub struct GazeSummary {
    pub samples: u64,
    pub solved: u64,
    /// Samples without a pose, by reason (no_stereo, no_pupil, degenerate_geometry, ...).
    pub missing: BTreeMap<String, u64>,
    pub optic_axis_sigma_deg_p50: f64,
    pub tumour_displacement_sigma_mm_p50: f64,
}

#[derive(Debug, Serialize)]
pub struct Summary {
    pub room: String,
    pub duration_s: f64,
    pub cameras: BTreeMap<String, CameraSummary>,
    pub gate_samples: u64,
    pub enable_samples: u64,
    pub beam_on_fraction: f64,
    pub inhibit_episodes: u64,
    pub inhibit_samples_by_reason: BTreeMap<&'static str, u64>,
    pub timeline: Timeline,
    /// By stage, from the messages' own stamps (frame published -> features -> gaze -> gate
    /// -> beam interface).
    pub latency: StageLatencies,
    /// The latency figures leave out this first stretch after the first frame reached the
    /// gate (`--latency-after`), s.
    pub latency_after_s: f64,
    /// The watchdog's verdicts and events per camera.
    pub motion: BTreeMap<String, MotionSummary>,
    /// The solver's samples and their reported uncertainty.
    pub gaze: GazeSummary,
    pub dropped_frames: u64,
    pub skipped_frames_by_node: BTreeMap<String, u64>,
    pub undecodable_messages: u64,
    pub node_exits: Vec<NodeExit>,
    pub health: BTreeMap<String, String>,
}

/// The gate over the run (from the gate messages and the beam interface's events).
#[derive(Debug, Serialize)]
pub struct Timeline {
    /// From the beam interface's own switches.
    pub beam_on_fraction: f64,
    pub beam_switches: usize,
    /// Time inhibited with each reason (a message's interval counts for each of its
    /// reasons), ms.
    pub inhibit_ms_by_reason: BTreeMap<&'static str, f64>,
    /// Eye-motion onsets (the watchdog's blink, saccade, lid occlusion, blur) and tolerance
    /// breaches (the first gate with a displacement or rotation beyond tolerance) that began
    /// with the beam on: from the capture of the frame that shows them to the beam off.
    pub breaches: Vec<Breach>,
    pub worst_breach_to_off_ms: f64,
}

#[derive(Debug, Serialize)]
pub struct Breach {
    pub what: &'static str,
    pub to_beam_off_ms: f64,
}

/// A live view for the status line.
pub struct Status {
    pub gate: Option<(GateState, String)>,
    pub fps: [f32; 2],
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub beam_on_fraction: f64,
    /// Blink and saccade onsets so far, per camera.
    pub blinks: [u64; 2],
    pub saccades: [u64; 2],
}

/// Nearest rank, µs.
fn percentile_us(sorted: &[i64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)] as f64 / 1e3
}

impl Collector {
    pub fn new(latency_after: Option<std::time::Duration>) -> Collector {
        Collector {
            latency_after_ns: latency_after.map(|d| d.as_nanos() as i64),
            latency_after_s: latency_after.map_or(0.0, |d| d.as_secs_f64()),
            ..Collector::default()
        }
    }

    fn on_gate(&mut self, gate: Gate) {
        if gate.stamp.is_some() {
            let first = *self.first_stamped_gate_ns.get_or_insert(gate.produced_ns);
            // The start is over: what was measured so far is forgotten, once.
            if let Some(after) = self.latency_after_ns
                && gate.produced_ns - first >= after
            {
                self.stages = Stages::default();
                self.latency_after_ns = None;
            }
        }
        self.stages.on_gate(&gate);
        self.gate_samples += 1;
        self.first_gate_ns.get_or_insert(gate.produced_ns);
        if gate.state == GateState::Enable {
            self.enable_samples += 1;
        } else {
            for reason in gate.reasons.iter() {
                *self
                    .inhibit_samples_by_reason
                    .entry(reason.as_str())
                    .or_default() += 1;
            }
        }
        if let Some(previous) = &self.last_gate {
            if previous.state == GateState::Inhibit {
                let span = gate.produced_ns - previous.produced_ns;
                for reason in previous.reasons.iter() {
                    *self
                        .inhibit_ns_by_reason
                        .entry(reason.as_str())
                        .or_default() += span;
                }
            }
            let breached = |g: &Gate| {
                g.reasons.contains(Reason::TumourDisplacement)
                    || g.reasons.contains(Reason::Rotation)
            };
            if previous.state == GateState::Enable
                && breached(&gate)
                && let Some(stamp) = gate.stamp
            {
                self.pending_breaches.push(("tolerance", stamp.capture_ns));
            }
            if previous.state == GateState::Enable {
                let end = gate.produced_ns.min(previous.valid_until_ns);
                self.enabled_ns += (end - previous.produced_ns).max(0);
            }
            if previous.state == GateState::Enable && gate.state == GateState::Inhibit {
                self.inhibit_episodes += 1;
            }
        }
        self.last_gate = Some(gate);
    }

    fn on_camera(&mut self, state: CameraState) {
        let c = &mut self.cameras[state.camera.index()];
        c.frames_published = c.frames_published.max(state.frames_published);
        c.frames_dropped = c.frames_dropped.max(state.frames_dropped);
        c.measured_fps = state.measured_fps;
    }

    fn on_features(&mut self, features: Features) {
        self.stages.on_features(&features);
        let c = &mut self.cameras[features.camera.index()];
        c.features += 1;
        if features.pupil.found().is_some() {
            c.features_with_pupil += 1;
        }
    }

    fn on_gaze(&mut self, gaze: Gaze) {
        self.stages.on_gaze(&gaze);
        let g = &mut self.gaze;
        g.samples += 1;
        match &gaze.pose {
            Ok(pose) => {
                g.axis_sigma_deg.add(pose.uncertainty.optic_axis_sigma_deg);
                g.tumour_sigma_mm
                    .add(pose.uncertainty.tumour_displacement_sigma_mm);
            }
            Err(reason) => *g.missing.entry(format!("{reason:?}")).or_default() += 1,
        }
    }

    fn on_motion(&mut self, motion: Motion) {
        let m = &mut self.motion[motion.camera.index()];
        m.verdicts += 1;
        let onsets = MotionFlags(motion.flags.0 & !m.previous.0);
        for name in onsets.names() {
            *m.events.entry(name).or_default() += 1;
        }
        let enabled = self
            .last_gate
            .as_ref()
            .is_some_and(|g| g.state == GateState::Enable);
        for (flag, what) in [
            (MotionFlags::BLINK, "blink"),
            (MotionFlags::SACCADE, "saccade"),
            (MotionFlags::LID_OCCLUSION, "lid_occlusion"),
            (MotionFlags::BLUR, "blur"),
        ] {
            // Both cameras see one blink: the first onset while enabled counts.
            if enabled
                && onsets.contains(flag)
                && !self.pending_breaches.iter().any(|(w, _)| *w == what)
            {
                self.pending_breaches.push((what, motion.stamp.capture_ns));
            }
        }
        if onsets.contains(MotionFlags::CAMERA_STALLED) {
            m.stall_reported_after_ns
                .push(motion.produced_ns - motion.stamp.frame_published_ns);
        }
        m.previous = motion.flags;
    }

    fn on_health(&mut self, health: Health) {
        self.skipped_by_node
            .insert(health.node.clone(), health.skipped_frames);
        self.health_detail.insert(health.node, health.detail);
    }

    fn on_event(&mut self, event: Event) {
        self.stages.on_event(&event);
        if let EventKind::BeamTransition { beam_on, .. } = event.kind {
            self.beam_switches.push((event.produced_ns, beam_on));
            if !beam_on {
                for (what, capture) in self.pending_breaches.drain(..) {
                    self.breaches.push((what, event.produced_ns - capture));
                }
            }
        }
    }

    fn timeline(&self) -> Timeline {
        let (mut on_ns, mut since) = (0i64, None);
        for (at, on) in &self.beam_switches {
            match (on, since) {
                (true, None) => since = Some(*at),
                (false, Some(from)) => {
                    on_ns += at - from;
                    since = None;
                }
                _ => {}
            }
        }
        let span = match (self.first_gate_ns, &self.last_gate) {
            (Some(first), Some(last)) => (last.produced_ns - first).max(1),
            _ => 1,
        };
        if let (Some(from), Some(last)) = (since, &self.last_gate) {
            on_ns += (last.produced_ns - from).max(0);
        }
        let breaches: Vec<Breach> = self
            .breaches
            .iter()
            .map(|(what, ns)| Breach {
                what,
                to_beam_off_ms: *ns as f64 / 1e6,
            })
            .collect();
        Timeline {
            beam_on_fraction: on_ns as f64 / span as f64,
            beam_switches: self.beam_switches.len(),
            inhibit_ms_by_reason: self
                .inhibit_ns_by_reason
                .iter()
                .map(|(r, ns)| (*r, *ns as f64 / 1e6))
                .collect(),
            worst_breach_to_off_ms: breaches
                .iter()
                .map(|b| b.to_beam_off_ms)
                .fold(0.0, f64::max),
            breaches,
        }
    }

    pub fn node_exited(&mut self, exit: NodeExit) {
        self.node_exits.push(exit);
    }

    fn beam_on_fraction(&self) -> f64 {
        match (&self.first_gate_ns, &self.last_gate) {
            (Some(first), Some(last)) if last.produced_ns > *first => {
                self.enabled_ns as f64 / (last.produced_ns - first) as f64
            }
            _ => 0.0,
        }
    }

    pub fn status(&self) -> Status {
        let mut recent = self.stages.recent_frame_to_gate();
        recent.sort_unstable();
        Status {
            gate: self
                .last_gate
                .as_ref()
                .map(|g| (g.state, g.reasons.to_string())),
            fps: [self.cameras[0].measured_fps, self.cameras[1].measured_fps],
            latency_p50_us: percentile_us(&recent, 50.0),
            latency_p99_us: percentile_us(&recent, 99.0),
            beam_on_fraction: self.beam_on_fraction(),
            blinks: self
                .motion
                .each_ref()
                .map(|m| m.events.get("blink").copied().unwrap_or(0)),
            saccades: self
                .motion
                .each_ref()
                .map(|m| m.events.get("saccade").copied().unwrap_or(0)),
        }
    }

    pub fn summary(&self, room: &str, duration_s: f64) -> Summary {
        let cameras = CameraId::BOTH
            .into_iter()
            .map(|cam| {
                let c = &self.cameras[cam.index()];
                (
                    cam.to_string(),
                    CameraSummary {
                        frames_published: c.frames_published,
                        frames_dropped: c.frames_dropped,
                        measured_fps: c.measured_fps,
                        features: c.features,
                        features_with_pupil: c.features_with_pupil,
                    },
                )
            })
            .collect();
        let motion = CameraId::BOTH
            .into_iter()
            .map(|cam| {
                let m = &self.motion[cam.index()];
                (
                    cam.to_string(),
                    MotionSummary {
                        verdicts: m.verdicts,
                        events: m.events.clone(),
                        stall_reported_after_ms: m
                            .stall_reported_after_ns
                            .iter()
                            .map(|ns| *ns as f64 / 1e6)
                            .collect(),
                    },
                )
            })
            .collect();
        let median = |h: &Histogram| {
            if h.len() == 0 {
                f64::NAN
            } else {
                h.percentile(50.0)
            }
        };
        let gaze = GazeSummary {
            samples: self.gaze.samples,
            solved: self.gaze.axis_sigma_deg.len(),
            missing: self.gaze.missing.clone(),
            optic_axis_sigma_deg_p50: median(&self.gaze.axis_sigma_deg),
            tumour_displacement_sigma_mm_p50: median(&self.gaze.tumour_sigma_mm),
        };
        let camera_drops: u64 = self.cameras.iter().map(|c| c.frames_dropped).sum();
        let skipped: u64 = self
            .skipped_by_node
            .iter()
            .filter(|(n, _)| !n.starts_with("camera"))
            .map(|(_, s)| *s)
            .sum();
        Summary {
            room: room.to_owned(),
            duration_s,
            cameras,
            gate_samples: self.gate_samples,
            enable_samples: self.enable_samples,
            beam_on_fraction: self.beam_on_fraction(),
            inhibit_episodes: self.inhibit_episodes,
            inhibit_samples_by_reason: self.inhibit_samples_by_reason.clone(),
            timeline: self.timeline(),
            latency: self.stages.summary(),
            latency_after_s: self.latency_after_s,
            motion,
            gaze,
            dropped_frames: camera_drops + skipped,
            skipped_frames_by_node: self.skipped_by_node.clone(),
            undecodable_messages: self.undecodable,
            node_exits: self.node_exits.clone(),
            health: self.health_detail.clone(),
        }
    }
}

pub type Shared = Arc<Mutex<Collector>>;

pub fn lock(shared: &Shared) -> std::sync::MutexGuard<'_, Collector> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Subscribes the collector to the room's topics; keep the subscriptions alive. The
/// launcher is the host's router: its Zenoh threads only queue each sample, and a thread of
/// normal priority counts them. The summary is a report of what was sent, not a consumer
/// that acts: it opens the envelopes without checking signatures (a check per message
/// costs ~75 µs here, a tenth of a core for the whole room). It subscribes to what it counts
/// and no more: a subscriber to the previews has the detectors encode them (~10 % of a core
/// for the two, BENCHMARKS.md) and the router carry them, for nobody when no monitor runs.
pub fn collect(bus: &Bus, shared: &Shared) -> Result<Vec<Subscription>, BusError> {
    use messages::{CameraId, Message, TopicKind};
    let names = bus.names().clone();
    let (tx, rx) = std::sync::mpsc::channel::<(String, Vec<u8>)>();
    let mut keys = vec![
        names.gate().key().to_owned(),
        names.gaze().key().to_owned(),
        names.motion().key().to_owned(),
        names.events().key().to_owned(),
        names.health_all().key().to_owned(),
    ];
    for camera in CameraId::BOTH {
        keys.push(names.camera_state(camera).key().to_owned());
        keys.push(names.features(camera).key().to_owned());
    }
    let subscriptions = keys
        .iter()
        .map(|key| {
            let tx = tx.clone();
            bus.subscribe_raw(key, move |key, bytes| {
                let _ = tx.send((key.to_owned(), bytes.to_vec()));
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    drop(tx);
    let c = shared.clone();
    std::thread::Builder::new()
        .name("summary".into())
        .spawn(move || {
            let _ = nodekit::sched::this_thread(None);
            fn opened<M: Message>(bytes: &[u8]) -> Option<M> {
                messages::decode::<M>(messages::open(bytes).ok()?.body).ok()
            }
            for (key, bytes) in rx {
                let Some(kind) = names.classify(&key) else {
                    continue;
                };
                let counted = match kind {
                    TopicKind::Gate => opened(&bytes).map(|m| lock(&c).on_gate(m)),
                    TopicKind::CameraState(_) => opened(&bytes).map(|m| lock(&c).on_camera(m)),
                    TopicKind::Features(_) => opened(&bytes).map(|m| lock(&c).on_features(m)),
                    TopicKind::Gaze => opened(&bytes).map(|m| lock(&c).on_gaze(m)),
                    TopicKind::Motion => opened(&bytes).map(|m| lock(&c).on_motion(m)),
                    TopicKind::Events => opened(&bytes).map(|m| lock(&c).on_event(m)),
                    TopicKind::Health(_) => opened(&bytes).map(|m| lock(&c).on_health(m)),
                    TopicKind::Preview(_)
                    | TopicKind::Command
                    | TopicKind::Reference
                    | TopicKind::Clock(_) => Some(()),
                };
                if counted.is_none() {
                    lock(&c).undecodable += 1;
                }
            }
        })
        .map_err(|e| BusError::Declare {
            what: "summary thread",
            key: String::new(),
            source: Box::new(e),
        })?;
    Ok(subscriptions)
}
