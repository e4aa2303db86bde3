//! The room's bus as the page sees it: each message turned into a small JSON update, thinned
//! to what a screen can show, with a snapshot for a page that joins late.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine;
use serde_json::{Value, json};
use tokio::sync::broadcast;

use messages::{
    ArbiterMode, CameraId, CameraState, Event, EventKind, EyeState, Features, Freshness, Gate,
    GateState, Gaze, Health, Motion, Names, NodeName, Preview, PreviewEncoding, TopicKind, Trust,
    decode,
};

/// Gate updates at most this often, and at once on every change of state, mode or reasons.
const GATE_EVERY: Duration = Duration::from_millis(33);
/// Gaze samples for the plots.
const GAZE_EVERY: Duration = Duration::from_millis(16);
/// A camera's motion verdicts, and at once on every change of eye state or flags.
const MOTION_EVERY: Duration = Duration::from_millis(100);
/// Features kept per camera to draw over the preview of the same frame.
const FEATURES_KEPT: usize = 64;
const EVENTS_KEPT: usize = 200;
/// A sample older than this on arrival is the past: dropped, counted.
const LATE: Duration = Duration::from_secs(1);

/// A live update queued for a page longer than this is skipped: the page would show it
/// as now, and its next one replaces it anyway (a page that falls behind must still turn to
/// NO DATA within its 0.5 s of silence; docs/monitor.md).
pub const STALE_IN_QUEUE: Duration = Duration::from_millis(200);

/// One update, its JSON text made once and shared by every page.
pub type Update = Arc<Made>;

pub struct Made {
    pub text: String,
    pub at: Instant,
    pub class: Class,
    /// A gate's production time (realtime ns): its age is added as it leaves for a page.
    pub produced_ns: Option<i64>,
}

/// What a page may go without when it falls behind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Class {
    /// Health, liveliness, cameras, events: never skipped.
    State,
    /// A sample of a stream the page draws (gate, gaze, motion): the next one replaces it.
    Live,
    /// A preview: the bulk of the feed, held back first.
    Bulk,
}

impl Made {
    /// The text as it leaves now: a gate with its age, so that the page counts its silence
    /// from when the arbiter made the verdict, not from when a lagging socket let it through.
    pub fn text_now(&self) -> String {
        match self.produced_ns {
            // The text is a JSON object: its closing brace gives way to one more field.
            Some(produced_ns) if self.text.ends_with('}') => {
                let age_ms = (nodekit::realtime_ns() - produced_ns).max(0) as f64 / 1e6;
                format!(
                    "{},\"age_ms\":{age_ms}}}",
                    &self.text[..self.text.len() - 1]
                )
            }
            _ => self.text.clone(),
        }
    }

    /// Whether a page's socket took too long to take it (see [`STALE_IN_QUEUE`]).
    pub fn stale(&self) -> bool {
        self.class != Class::State && self.at.elapsed() > STALE_IN_QUEUE
    }
}

pub struct Feed {
    names: Names,
    /// Every sample is verified against the room's trust file, fresh and in order: a gate
    /// that is not the arbiter's is shown as an event, never as the state.
    trust: Option<Arc<Trust>>,
    freshness: Mutex<Freshness>,
    updates: broadcast::Sender<Update>,
    inner: Mutex<Inner>,
    /// Counts gate messages (their capture -> monitor latency) for the monitor's own health.
    reporter: Mutex<Option<nodekit::HealthReporter>>,
    /// When a gate message last arrived (realtime ns), verified or not: the room's pulse.
    gate_heard_ns: AtomicI64,
}

/// Features as received; `sealed` is dropped once they are verified.
struct KeptFeatures {
    features: Features,
    key: String,
    sealed: Option<Vec<u8>>,
}

#[derive(Default)]
struct Inner {
    gate_sent: Option<(Instant, (GateState, ArbiterMode, u32))>,
    gaze_sent: Option<(Instant, bool)>,
    motion_sent: [Option<(Instant, (EyeState, u32))>; 2],
    features: [VecDeque<KeptFeatures>; 2],
    health: BTreeMap<String, Value>,
    alive: BTreeMap<String, bool>,
    cameras: [Option<Value>; 2],
    events: VecDeque<Value>,
    undecodable: u64,
    forged_gates: u64,
    /// Samples that arrived more than [`LATE`] after they were sent.
    late: u64,
    /// Live updates skipped for a page too slow to take them (stale in the queue, or held
    /// back while too much was on the way to it).
    skipped: u64,
    /// Refused samples per key, for the log.
    refused: BTreeMap<String, u64>,
}

impl Feed {
    pub fn new(
        names: Names,
        trust: Option<Arc<Trust>>,
        reporter: Option<nodekit::HealthReporter>,
    ) -> Feed {
        let (updates, _) = broadcast::channel(4096);
        Feed {
            names,
            trust,
            freshness: Mutex::new(Freshness::new()),
            updates,
            inner: Mutex::new(Inner::default()),
            reporter: Mutex::new(reporter),
            gate_heard_ns: AtomicI64::new(nodekit::realtime_ns()),
        }
    }

    /// How long since a gate message last arrived.
    pub fn gate_silence(&self) -> Duration {
        let ns = nodekit::realtime_ns() - self.gate_heard_ns.load(Ordering::Relaxed);
        Duration::from_nanos(ns.max(0) as u64)
    }

    /// Publishes the monitor's health when a period has passed: gate messages received per
    /// second and their latency from capture, the pages connected, what did not decode.
    pub fn report_health(&self) -> Result<(), transport::BusError> {
        let (undecodable, forged, late, skipped) = {
            let inner = self.lock();
            (
                inner.undecodable,
                inner.forged_gates,
                inner.late,
                inner.skipped,
            )
        };
        let pages = self.updates.receiver_count();
        let state = messages::HealthState::degraded_if(undecodable + forged > 0);
        let mut reporter = self.reporter.lock().unwrap_or_else(|e| e.into_inner());
        match reporter.as_mut() {
            Some(r) => r.maybe_report(nodekit::realtime_ns(), state, || {
                format!(
                    "{pages} page(s) connected, {undecodable} undecodable, \
                     {forged} gate(s) failing authentication, {late} late (dropped), \
                     {skipped} skipped for slow pages"
                )
            }),
            None => Ok(()),
        }
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Update> {
        self.updates.subscribe()
    }

    /// What a page that connects now needs before the live updates: the nodes, the cameras,
    /// the recent events.
    pub fn snapshot(&self) -> Value {
        let inner = self.lock();
        json!({
            "health": inner.health.values().collect::<Vec<_>>(),
            "alive": inner.alive,
            "cameras": inner.cameras.iter().flatten().collect::<Vec<_>>(),
            "events": inner.events,
            "undecodable": inner.undecodable,
            "late": inner.late,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic elsewhere must not stop the display: the data is still coherent per field.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn send(&self, update: Value) {
        self.publish(update, Class::State, None);
    }

    fn send_live(&self, update: Value) {
        self.publish(update, Class::Live, None);
    }

    fn publish(&self, update: Value, class: Class, produced_ns: Option<i64>) {
        let made = Made {
            text: update.to_string(),
            at: Instant::now(),
            class,
            produced_ns,
        };
        // No page connected is not an error.
        let _ = self.updates.send(Arc::new(made));
    }

    /// Counts a live update a page was too slow to take (the monitor's health shows it).
    pub fn skipped(&self, n: u64) {
        self.lock().skipped += n;
    }

    pub fn on_alive(&self, node: NodeName, alive: bool) {
        self.lock().alive.insert(node.as_str().to_owned(), alive);
        self.send(json!({"t": "alive", "node": node.as_str(), "alive": alive}));
    }

    /// Every sample of the room, from Zenoh's thread. A signature check costs tens of
    /// microseconds and the room sends over a thousand samples a second, most of which the
    /// page never shows: each sample is thinned on what it says first, and only one that
    /// would be shown is verified (and checked for freshness) before it is. A sample that
    /// says it was sent more than [`LATE`] ago is dropped unverified, so a monitor that fell
    /// behind catches up instead of showing the past as the present.
    pub fn on_sample(&self, key: &str, sealed: &[u8]) {
        let Some(kind) = self.names.classify(key) else {
            return;
        };
        if kind == TopicKind::Gate {
            self.gate_heard_ns
                .store(nodekit::realtime_ns(), Ordering::Relaxed);
        }
        let opened = match messages::open(sealed) {
            Ok(opened) => opened,
            Err(e) => return self.refused(key, &kind, &e),
        };
        if nodekit::realtime_ns() - opened.sent_ns > LATE.as_nanos() as i64 {
            self.lock().late += 1;
            return;
        }
        let bytes = opened.body;
        let authentic = || self.authentic(key, &kind, sealed);
        let decoded = match kind {
            TopicKind::Gate => {
                decode::<Gate>(bytes).map(|g| self.gate(&g, opened.producer, authentic))
            }
            TopicKind::Gaze => decode::<Gaze>(bytes).map(|g| self.gaze(&g, authentic)),
            TopicKind::Motion => decode::<Motion>(bytes).map(|m| self.motion(&m, authentic)),
            TopicKind::Features(_) => {
                decode::<Features>(bytes).map(|f| self.features(f, key, sealed))
            }
            TopicKind::Preview(_) => decode::<Preview>(bytes).map(|p| {
                if authentic() {
                    self.preview(&p)
                }
            }),
            TopicKind::Health(_) => decode::<Health>(bytes).map(|h| {
                if authentic() {
                    self.health(&h)
                }
            }),
            TopicKind::CameraState(_) => decode::<CameraState>(bytes).map(|c| {
                if authentic() {
                    self.camera(&c)
                }
            }),
            TopicKind::Events => decode::<Event>(bytes).map(|e| {
                if authentic() {
                    self.event(&e)
                }
            }),
            // Commands, reference epochs and hosts' clocks: the arbiter's events say what
            // they did.
            TopicKind::Command | TopicKind::Reference | TopicKind::Clock(_) => Ok(()),
        };
        if decoded.is_err() {
            self.lock().undecodable += 1;
        }
    }

    /// The producer's signature, its permission for the key, freshness and order; a refusal
    /// is counted and logged.
    fn authentic(&self, key: &str, kind: &TopicKind, sealed: &[u8]) -> bool {
        let checked = match self.trust.as_ref() {
            Some(trust) => trust.verify(key, sealed).and_then(|opened| {
                self.freshness
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .admit(key, &opened, nodekit::realtime_ns())
            }),
            None => Err(messages::InputError::NoTrust),
        };
        match checked {
            Ok(()) => true,
            Err(e) => {
                self.refused(key, kind, &e);
                false
            }
        }
    }

    /// A sample that is not its producer's, or not fresh: never shown as what it says.
    fn refused(&self, key: &str, kind: &TopicKind, why: &messages::InputError) {
        let refused = {
            let mut inner = self.lock();
            let n = inner.refused.entry(key.to_owned()).or_default();
            *n += 1;
            *n
        };
        // The first of each key's refusals and one in 1000 after: enough to say why.
        if refused % 1000 == 1 {
            eprintln!("monitor: refused {key} ({refused} so far): {why}");
        }
        if *kind != TopicKind::Gate {
            self.lock().undecodable += 1;
            return;
        }
        {
            let forged = {
                let mut inner = self.lock();
                inner.forged_gates += 1;
                inner.forged_gates
            };
            // One event per 1000, so a flood of forgeries does not flood the log.
            if forged % 1000 == 1 {
                self.send(json!({"t": "event", "event": {
                    "node": "monitor", "produced_ns": nodekit::realtime_ns(), "kind": "Fault",
                    "text": format!("{forged} gate message(s) failed authentication: not shown"),
                }}));
            }
        }
    }

    fn gate(&self, gate: &Gate, producer: &str, authentic: impl FnOnce() -> bool) {
        let now = Instant::now();
        let shape = (gate.state, gate.mode, gate.reasons.0);
        let due = match self.lock().gate_sent {
            Some((at, sent)) => sent != shape || now.duration_since(at) >= GATE_EVERY,
            None => true,
        };
        if !due || !authentic() {
            return;
        }
        self.lock().gate_sent = Some((now, shape));
        if let Some(r) = self
            .reporter
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_mut()
        {
            r.handled(
                nodekit::realtime_ns() - gate.stamp.map_or(gate.produced_ns, |s| s.capture_ns),
            );
        }
        let mut update = gate_json(gate);
        // The dead-man rule at the monitor: an expired ENABLE is shown as what it means.
        update["enabled_now"] = json!(gate.enables_at(nodekit::realtime_ns()));
        // Whose verdict: the page shows NO DATA at once when that node leaves the room.
        update["from"] = json!(producer);
        // Its age is added as it leaves for each page (Made::text_now): the page counts its
        // silence from when the verdict was made, so that a backlog let through after a cut
        // does not hold off NO DATA.
        update["t"] = json!("gate");
        self.publish(update, Class::Live, Some(gate.produced_ns));
    }

    fn gaze(&self, gaze: &Gaze, authentic: impl FnOnce() -> bool) {
        let now = Instant::now();
        let solved = gaze.pose.is_ok();
        let due = match self.lock().gaze_sent {
            Some((at, was)) => was != solved || now.duration_since(at) >= GAZE_EVERY,
            None => true,
        };
        if !due || !authentic() {
            return;
        }
        self.lock().gaze_sent = Some((now, solved));
        let mut update = gaze_json(gaze);
        update["t"] = json!("gaze");
        self.send_live(update);
    }

    fn motion(&self, motion: &Motion, authentic: impl FnOnce() -> bool) {
        let now = Instant::now();
        let i = motion.camera.index();
        let shape = (motion.eye_state, motion.flags.0);
        let due = match self.lock().motion_sent[i] {
            Some((at, sent)) => sent != shape || now.duration_since(at) >= MOTION_EVERY,
            None => true,
        };
        if !due || !authentic() {
            return;
        }
        self.lock().motion_sent[i] = Some((now, shape));
        let mut update = motion_json(motion);
        update["t"] = json!("motion");
        self.send_live(update);
    }

    /// Kept unverified: only the features drawn over a preview are verified, when it is.
    fn features(&self, features: Features, key: &str, sealed: &[u8]) {
        let mut inner = self.lock();
        let kept = &mut inner.features[features.camera.index()];
        if kept.len() == FEATURES_KEPT {
            kept.pop_front();
        }
        kept.push_back(KeptFeatures {
            features,
            key: key.to_owned(),
            sealed: Some(sealed.to_vec()),
        });
    }

    /// The features of the preview's frame, or the newest authentic ones before it.
    fn features_for(&self, preview: &Preview) -> Option<Value> {
        let camera = preview.camera.index();
        loop {
            let (key, sealed) = {
                let inner = self.lock();
                let kept = inner.features[camera]
                    .iter()
                    .rev()
                    .find(|k| k.features.stamp.frame_id <= preview.stamp.frame_id)?;
                match &kept.sealed {
                    None => return Some(features_json(&kept.features)),
                    Some(sealed) => (kept.key.clone(), sealed.clone()),
                }
            };
            let kind = TopicKind::Features(preview.camera);
            let authentic = self.authentic(&key, &kind, &sealed);
            let mut inner = self.lock();
            let kept = &mut inner.features[camera];
            // Another thread may have pushed meanwhile (and dropped the oldest).
            let Some(i) = kept
                .iter()
                .position(|k| k.sealed.as_deref() == Some(&sealed[..]))
            else {
                continue;
            };
            if authentic {
                kept[i].sealed = None;
                return Some(features_json(&kept[i].features));
            }
            kept.remove(i);
        }
    }

    fn preview(&self, preview: &Preview) {
        let features = self.features_for(preview);
        let mut update = preview_json(preview);
        update["t"] = json!("preview");
        update["features"] = features.unwrap_or(Value::Null);
        self.publish(update, Class::Bulk, None);
    }

    fn health(&self, health: &Health) {
        let update = health_json(health);
        self.lock()
            .health
            .insert(health.node.clone(), update.clone());
        self.send(json!({"t": "health", "health": update}));
    }

    fn camera(&self, state: &CameraState) {
        let update = camera_json(state);
        self.lock().cameras[state.camera.index()] = Some(update.clone());
        self.send(json!({"t": "camera", "camera": update}));
    }

    fn event(&self, event: &Event) {
        let update = event_json(event);
        {
            let mut inner = self.lock();
            if inner.events.len() == EVENTS_KEPT {
                inner.events.pop_front();
            }
            inner.events.push_back(update.clone());
        }
        self.send(json!({"t": "event", "event": update}));
    }
}

// The JSON of each message for the page; the review of a recording uses the same.

pub fn gate_json(gate: &Gate) -> Value {
    json!({
        "seq": gate.seq,
        "state": format!("{:?}", gate.state),
        "mode": format!("{:?}", gate.mode),
        "reasons": gate.reasons.iter().map(|r| r.as_str()).collect::<Vec<_>>(),
        "produced_ns": gate.produced_ns,
        "capture_ns": gate.stamp.map(|s| s.capture_ns),
        "frame_id": gate.stamp.map(|s| s.frame_id),
        "calibration_id": gate.calibration_id.to_string(),
        "plan_id": gate.plan_id.to_string(),
    })
}

pub fn gaze_json(gaze: &Gaze) -> Value {
    let source = match gaze.source {
        messages::GazeSource::Stereo => "stereo".to_owned(),
        messages::GazeSource::Monocular(camera) => format!("monocular {camera}"),
    };
    let mut update = json!({
        "frame_id": gaze.stamp.frame_id,
        "capture_ns": gaze.stamp.capture_ns,
        "produced_ns": gaze.produced_ns,
        "source": source,
        "confidence": gaze.confidence,
    });
    match &gaze.pose {
        Ok(pose) => {
            update["pose"] = json!({
                "cornea_centre_mm": pose.cornea_centre_mm,
                "pupil_centre_mm": pose.pupil_centre_mm,
                "rotation_centre_mm": pose.rotation_centre_mm,
                "optic_axis": pose.optic_axis,
                "torsion_deg": pose.torsion_deg,
                "tumour_mm": pose.tumour_mm,
                "displacement_mm": pose.tumour_displacement_mm,
                "rotation_deg": pose.rotation_deg,
                "displacement_sigma_mm": pose.uncertainty.tumour_displacement_sigma_mm,
                "optic_axis_sigma_deg": pose.uncertainty.optic_axis_sigma_deg,
            });
        }
        Err(why) => update["missing"] = json!(format!("{why:?}")),
    }
    update
}

pub fn motion_json(motion: &Motion) -> Value {
    json!({
        "camera": motion.camera.as_str(),
        "frame_id": motion.stamp.frame_id,
        "capture_ns": motion.stamp.capture_ns,
        "eye_state": format!("{:?}", motion.eye_state),
        "flags": motion.flags.names().collect::<Vec<_>>(),
        "speed_deg_s": motion.angular_speed_deg_s,
        "lid_aperture": motion.lid_aperture,
    })
}

pub fn features_json(features: &Features) -> Value {
    let pupil = features.pupil.found().map(|p| {
        json!({
            "centre_px": p.ellipse.centre_px,
            "semi_axes_px": p.ellipse.semi_axes_px,
            "angle_deg": p.ellipse.angle_deg,
            "confidence": p.confidence,
        })
    });
    let missing = match &features.pupil {
        messages::Missing::Missing(why) => Some(format!("{why:?}")),
        messages::Missing::Found(_) => None,
    };
    json!({
        "frame_id": features.stamp.frame_id,
        "pupil": pupil,
        "pupil_missing": missing,
        "glints": features.glints.iter().map(|g| json!({"led": g.led, "centre_px": g.centre_px}))
            .collect::<Vec<_>>(),
        "torsion_deg": features.torsion.found().map(|t| t.torsion_deg),
    })
}

pub fn preview_json(preview: &Preview) -> Value {
    let media = match preview.encoding {
        PreviewEncoding::Jpeg => "image/jpeg",
        PreviewEncoding::Png => "image/png",
        // Raw pixels have no image type a browser shows.
        PreviewEncoding::Mono8 => "",
    };
    json!({
        "camera": preview.camera.as_str(),
        "frame_id": preview.stamp.frame_id,
        "capture_ns": preview.stamp.capture_ns,
        "width_px": preview.width_px,
        "height_px": preview.height_px,
        "scale": preview.scale,
        "offset_px": preview.offset_px,
        "image": if media.is_empty() {
            Value::Null
        } else {
            json!(format!(
                "data:{media};base64,{}",
                base64::engine::general_purpose::STANDARD.encode(&preview.data)
            ))
        },
    })
}

pub fn health_json(health: &Health) -> Value {
    json!({
        "node": health.node,
        "produced_ns": health.produced_ns,
        "state": format!("{:?}", health.state),
        "rate_hz": health.rate_hz,
        "skipped_frames": health.skipped_frames,
        "latency_p50_ms": health.latency_p50_ns as f64 / 1e6,
        "latency_max_ms": health.latency_max_ns as f64 / 1e6,
        "detail": health.detail,
    })
}

pub fn camera_json(state: &CameraState) -> Value {
    json!({
        "camera": state.camera.as_str(),
        "status": format!("{:?}", state.status),
        "backend": state.backend,
        "produced_ns": state.produced_ns,
        "frames_published": state.frames_published,
        "frames_dropped": state.frames_dropped,
        "configured_fps": state.configured_fps,
        "measured_fps": state.measured_fps,
        "width_px": state.width_px,
        "height_px": state.height_px,
        "exposure_us": state.exposure_us,
        "incomplete_frames": state.incomplete_frames,
        "lost_frames": state.lost_frames,
        "reconnects": state.reconnects,
        "temperature_c": state.temperature_c,
        "strobe": state.strobe.as_ref().map(|s| match s.duration_us {
            Some(d) => format!("{} {} {d} us", s.line, s.source),
            None => format!("{} {}", s.line, s.source),
        }),
    })
}

pub fn event_json(event: &Event) -> Value {
    let kind = match &event.kind {
        EventKind::GateTransition { .. } => "GateTransition",
        EventKind::BeamTransition { .. } => "BeamTransition",
        EventKind::NodeStarted { .. } => "NodeStarted",
        EventKind::NodeExited { .. } => "NodeExited",
        EventKind::CommandAccepted { .. } => "CommandAccepted",
        EventKind::ReferenceSet { .. } => "ReferenceSet",
        EventKind::CommandRejected { .. } => "CommandRejected",
        EventKind::Fault { .. } => "Fault",
        EventKind::OperatorAction { .. } => "OperatorAction",
    };
    json!({
        "node": event.node,
        "produced_ns": event.produced_ns,
        "kind": kind,
        "text": event.text,
    })
}

/// The cameras of a calibration for the page's geometry view: position and viewing
/// direction in the world (left camera) frame, mm.
pub fn geometry_json(calibration: &calibration::Calibration) -> Value {
    let camera = |name: &str, c: &calibration::CameraCalibration| {
        let r = c.world_from_camera.rotation;
        json!({
            "name": name,
            "position_mm": c.world_from_camera.translation_mm,
            // The camera's z axis (its optical axis) in the world: the rotation's third column.
            "axis": [r[0][2], r[1][2], r[2][2]],
        })
    };
    json!({
        "cameras": [camera(CameraId::Left.as_str(), &calibration.cameras.left),
                    camera(CameraId::Right.as_str(), &calibration.cameras.right)],
        "leds": calibration.leds.iter()
            .map(|l| json!({"name": l.name, "position_mm": l.position_mm}))
            .collect::<Vec<_>>(),
        "cornea_radius_mm": calibration.eye.as_ref().map(|e| e.cornea_radius_mm),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{
        CalibrationId, FrameStamp, PlanId, Reason, ReasonSet, Role, Room, SecretKey, Signer,
    };

    fn gate(seq: u64, state: GateState, reasons: &[Reason], valid_for_ns: i64) -> Gate {
        let now = nodekit::realtime_ns();
        Gate {
            seq,
            state,
            mode: ArbiterMode::Enabled,
            reasons: reasons.iter().copied().collect::<ReasonSet>(),
            produced_ns: now,
            valid_until_ns: now + valid_for_ns,
            stamp: Some(FrameStamp::default()),
            calibration_id: CalibrationId(1),
            plan_id: PlanId(2),
            motion: [None, None],
        }
    }

    fn room() -> Room {
        Room::new("monitor-test").unwrap_or_else(|e| panic!("{e}"))
    }

    fn arbiter(seed: u8) -> Signer {
        Signer::new("arbiter", room(), &SecretKey::from_bytes([seed; 32]), 1)
    }

    fn feed() -> (Feed, broadcast::Receiver<Update>, Names) {
        let names = Names::new(room());
        let mut trust = Trust::new(room());
        trust.add(
            "arbiter",
            Role::Node,
            arbiter(7).public_key(),
            vec!["gate".into()],
        );
        let feed = Feed::new(names.clone(), Some(Arc::new(trust)), None);
        let rx = feed.subscribe();
        (feed, rx, names)
    }

    fn sealed(signer: &Signer, names: &Names, g: &Gate) -> Vec<u8> {
        signer.seal(
            names.gate().key(),
            g.seq,
            g.produced_ns,
            &messages::encode(g),
        )
    }

    fn next(rx: &mut broadcast::Receiver<Update>) -> Option<Value> {
        rx.try_recv()
            .ok()
            .and_then(|u| serde_json::from_str(&u.text_now()).ok())
    }

    #[test]
    fn an_expired_enable_is_not_shown_as_enabled() {
        let (feed, mut rx, names) = feed();
        let g = gate(1, GateState::Enable, &[], -1);
        feed.on_sample(names.gate().key(), &sealed(&arbiter(7), &names, &g));
        let update = next(&mut rx).unwrap_or_else(|| panic!("no update"));
        assert_eq!(update["state"], "Enable");
        assert_eq!(update["enabled_now"], false);
    }

    #[test]
    fn gates_are_thinned_but_every_change_goes_out() {
        let (feed, mut rx, names) = feed();
        let key = names.gate().key().to_owned();
        let send = |g: &Gate| feed.on_sample(&key, &sealed(&arbiter(7), &names, g));
        send(&gate(1, GateState::Enable, &[], 10_000_000));
        send(&gate(2, GateState::Enable, &[], 10_000_000));
        send(&gate(3, GateState::Inhibit, &[Reason::Blink], 10_000_000));
        let states: Vec<Value> = std::iter::from_fn(|| next(&mut rx)).collect();
        assert_eq!(
            states.len(),
            2,
            "the repeat within 33 ms is thinned: {states:?}"
        );
        assert_eq!(states[1]["reasons"], json!(["blink"]));
    }

    #[test]
    fn a_gate_that_is_not_the_arbiters_or_is_replayed_is_never_the_state() {
        let (feed, mut rx, names) = feed();
        let forged = gate(1, GateState::Enable, &[], 10_000_000);
        feed.on_sample(names.gate().key(), &sealed(&arbiter(8), &names, &forged));
        let update = next(&mut rx).unwrap_or_else(|| panic!("no update"));
        assert_eq!(update["t"], "event", "{update}");
        let good = sealed(
            &arbiter(7),
            &names,
            &gate(2, GateState::Enable, &[], 10_000_000),
        );
        feed.on_sample(names.gate().key(), &good);
        assert_eq!(next(&mut rx).map(|u| u["t"].clone()), Some(json!("gate")));
        feed.on_sample(names.gate().key(), &good);
        assert!(next(&mut rx).is_none(), "a replay shows nothing");
    }

    #[test]
    fn a_gate_sent_over_a_second_ago_is_dropped_not_shown() {
        let (feed, mut rx, names) = feed();
        let mut g = gate(1, GateState::Enable, &[], 10_000_000);
        g.produced_ns -= 1_500_000_000;
        feed.on_sample(names.gate().key(), &sealed(&arbiter(7), &names, &g));
        assert!(next(&mut rx).is_none());
        assert_eq!(feed.snapshot()["late"], 1);
    }

    #[test]
    fn a_forged_gate_in_the_thinning_window_does_not_hold_back_the_real_change() {
        let (feed, mut rx, names) = feed();
        let key = names.gate().key().to_owned();
        feed.on_sample(
            &key,
            &sealed(
                &arbiter(7),
                &names,
                &gate(1, GateState::Enable, &[], 10_000_000),
            ),
        );
        // A forged change is verified (it is a change), refused, and not taken as sent.
        let forged = gate(2, GateState::Inhibit, &[Reason::Blink], 10_000_000);
        feed.on_sample(&key, &sealed(&arbiter(8), &names, &forged));
        let real = gate(3, GateState::Inhibit, &[Reason::Blink], 10_000_000);
        feed.on_sample(&key, &sealed(&arbiter(7), &names, &real));
        let updates: Vec<Value> = std::iter::from_fn(|| next(&mut rx)).collect();
        let gates: Vec<&Value> = updates.iter().filter(|u| u["t"] == "gate").collect();
        assert_eq!(gates.len(), 2, "{updates:?}");
        assert_eq!(gates[1]["seq"], 3, "{updates:?}");
    }

    #[test]
    fn undecodable_samples_are_counted() {
        let (feed, mut rx, names) = feed();
        feed.on_sample(names.gaze().key(), b"\x04\x00garbage");
        assert!(next(&mut rx).is_none());
        assert_eq!(feed.snapshot()["undecodable"], 1);
    }

    #[test]
    fn a_gate_left_in_a_page_s_queue_goes_stale_and_its_state_does_not() {
        let (feed, mut rx, names) = feed();
        let g = gate(1, GateState::Enable, &[], 10_000_000);
        feed.on_sample(names.gate().key(), &sealed(&arbiter(7), &names, &g));
        feed.on_alive(
            NodeName::new("arbiter").unwrap_or_else(|e| panic!("{e}")),
            false,
        );
        let gate = rx.try_recv().unwrap_or_else(|e| panic!("{e}"));
        let alive = rx.try_recv().unwrap_or_else(|e| panic!("{e}"));
        assert!(!gate.stale(), "fresh");
        let sent: Value = serde_json::from_str(&gate.text_now()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sent["seq"], 1);
        assert!(
            sent["age_ms"].as_f64().is_some_and(|ms| ms >= 0.0),
            "{sent}"
        );
        std::thread::sleep(STALE_IN_QUEUE + Duration::from_millis(20));
        assert!(gate.stale(), "a gate queued past STALE_IN_QUEUE is skipped");
        assert!(!alive.stale(), "liveliness is state: never skipped");
    }
}
