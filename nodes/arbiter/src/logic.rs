//! The gate's decision, sample by sample (DESIGN §6). No I/O and no clock of its own: every
//! call gets the arbiter's monotonic time (deadlines) and realtime (message validity).

use std::collections::BTreeMap;

use messages::{
    ArbiterMode, CalibrationId, CameraId, Gate, GateState, Gaze, Motion, MotionFlags, NodeName,
    PlanId, Reason, ReasonSet,
};

#[derive(Clone, Debug)]
pub struct Settings {
    /// Gaze older than this (arbiter's monotonic clock) inhibits.
    pub gaze_deadline_ns: i64,
    /// A camera's watchdog verdict older than this inhibits.
    pub motion_deadline_ns: i64,
    /// How long one gate message stays valid.
    pub validity_ns: i64,
    /// All conditions must hold this long before ENABLE.
    pub settle_ns: i64,
    pub tolerance_mm: f64,
    pub min_confidence: f32,
    /// Gaze samples averaged into the reference.
    pub reference_samples: usize,
    pub required_nodes: Vec<NodeName>,
    /// More frames missing at once than this is a system fault.
    pub frame_drop_limit: u32,
    /// Largest accepted difference between a producer's clock and ours.
    pub clock_skew_limit_ns: i64,
    pub calibration_id: CalibrationId,
    pub plan_id: PlanId,
}

/// A change of the gate's state, for `events`.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub from: GateState,
    pub to: GateState,
    pub mode: ArbiterMode,
    pub reasons: ReasonSet,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Presence {
    Alive,
    /// Seen alive, then gone: a fault that latches.
    Lost,
}

pub struct GateLogic {
    settings: Settings,
    armed: bool,
    reference_sum: [f64; 3],
    reference_count: usize,
    reference_mm: Option<[f64; 3]>,
    gaze: Option<(Gaze, i64)>,
    motion: [Option<(Motion, i64)>; 2],
    presence: BTreeMap<NodeName, Presence>,
    latched: ReasonSet,
    clear_since_ns: Option<i64>,
    state: GateState,
    seq: u64,
    last_published_ns: i64,
}

impl GateLogic {
    pub fn new(settings: Settings) -> GateLogic {
        GateLogic {
            settings,
            armed: false,
            reference_sum: [0.0; 3],
            reference_count: 0,
            reference_mm: None,
            gaze: None,
            motion: [None, None],
            presence: BTreeMap::new(),
            latched: ReasonSet::EMPTY,
            clear_since_ns: None,
            state: GateState::Inhibit,
            seq: 0,
            last_published_ns: i64::MIN,
        }
    }

    pub fn arm(&mut self) {
        self.armed = true;
    }

    pub fn reference_mm(&self) -> Option<[f64; 3]> {
        self.reference_mm
    }

    pub fn on_alive(&mut self, node: NodeName, alive: bool) {
        let presence = if alive {
            Presence::Alive
        } else {
            Presence::Lost
        };
        let known = self.presence.contains_key(&node);
        if alive || known {
            self.presence.insert(node.clone(), presence);
        }
        if !alive && known && self.settings.required_nodes.contains(&node) {
            self.latched.insert(Reason::NodeLost);
        }
    }

    pub fn on_motion(&mut self, motion: Motion, mono_ns: i64, real_ns: i64) {
        if motion.frames_dropped > self.settings.frame_drop_limit {
            self.latched.insert(Reason::FramesDropped);
        }
        self.check_ids_and_clock(motion.calibration_id, motion.produced_ns, real_ns);
        let slot = motion.camera.index();
        self.motion[slot] = Some((motion, mono_ns));
    }

    /// A gaze sample: always answered with a gate message.
    pub fn on_gaze(
        &mut self,
        gaze: Gaze,
        mono_ns: i64,
        real_ns: i64,
    ) -> (Gate, Option<Transition>) {
        self.check_ids_and_clock(gaze.calibration_id, gaze.produced_ns, real_ns);
        self.gaze = Some((gaze, mono_ns));
        self.accumulate_reference(mono_ns);
        self.decide(mono_ns, real_ns)
    }

    /// Between gaze samples: a gate message when the last one is `heartbeat_ns` old.
    pub fn on_tick(
        &mut self,
        mono_ns: i64,
        real_ns: i64,
        heartbeat_ns: i64,
    ) -> Option<(Gate, Option<Transition>)> {
        (mono_ns.saturating_sub(self.last_published_ns) >= heartbeat_ns)
            .then(|| self.decide(mono_ns, real_ns))
    }

    fn check_ids_and_clock(&mut self, calibration: CalibrationId, produced_ns: i64, real_ns: i64) {
        if calibration != self.settings.calibration_id {
            self.latched.insert(Reason::CalibrationMismatch);
        }
        if (real_ns - produced_ns).abs() > self.settings.clock_skew_limit_ns {
            self.latched.insert(Reason::ClockSkew);
        }
    }

    fn accumulate_reference(&mut self, mono_ns: i64) {
        if !self.armed || self.reference_mm.is_some() {
            return;
        }
        // Only samples that would otherwise enable count toward the reference.
        let reasons = self.eye_reasons(mono_ns);
        let tumour = self
            .fresh_gaze(mono_ns)
            .and_then(|g| g.pose.as_ref().ok())
            .map(|p| p.tumour_mm);
        match tumour {
            Some(t) if reasons.is_empty() => {
                for (sum, v) in self.reference_sum.iter_mut().zip(t) {
                    *sum += v;
                }
                self.reference_count += 1;
                if self.reference_count >= self.settings.reference_samples {
                    let n = self.reference_count as f64;
                    self.reference_mm = Some(self.reference_sum.map(|s| s / n));
                }
            }
            _ => {
                self.reference_sum = [0.0; 3];
                self.reference_count = 0;
            }
        }
    }

    fn fresh_gaze(&self, mono_ns: i64) -> Option<&Gaze> {
        self.gaze
            .as_ref()
            .filter(|(_, at)| mono_ns - at <= self.settings.gaze_deadline_ns)
            .map(|(g, _)| g)
    }

    /// Everything but arming, reference, tolerance and settling.
    fn eye_reasons(&self, mono_ns: i64) -> ReasonSet {
        let mut reasons = self.latched;
        if !self.latched.is_empty() {
            reasons.insert(Reason::LatchedFault);
        }
        for node in &self.settings.required_nodes {
            if self.presence.get(node) != Some(&Presence::Alive) {
                reasons.insert(Reason::NodeLost);
            }
        }
        match self.fresh_gaze(mono_ns) {
            None => reasons.insert(Reason::StaleGaze),
            Some(gaze) => match &gaze.pose {
                Err(_) => reasons.insert(Reason::NoGaze),
                Ok(pose) => {
                    if gaze.confidence < self.settings.min_confidence {
                        reasons.insert(Reason::LowConfidence);
                    }
                    if pose.conditioning.degenerate {
                        reasons.insert(Reason::DegenerateGeometry);
                    }
                }
            },
        }
        for camera in CameraId::BOTH {
            match &self.motion[camera.index()] {
                Some((motion, at)) if mono_ns - at <= self.settings.motion_deadline_ns => {
                    let flags = motion.flags;
                    let map = [
                        (MotionFlags::BLINK, Reason::Blink),
                        (MotionFlags::SACCADE, Reason::Saccade),
                        (MotionFlags::LID_OCCLUSION, Reason::LidOcclusion),
                        (MotionFlags::BLUR, Reason::Blur),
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

    fn decide(&mut self, mono_ns: i64, real_ns: i64) -> (Gate, Option<Transition>) {
        let mut reasons = self.eye_reasons(mono_ns);
        if !self.armed {
            reasons.insert(Reason::NotArmed);
        }
        match self.reference_mm {
            None => reasons.insert(Reason::NoReference),
            Some(reference) => {
                let tumour = self
                    .fresh_gaze(mono_ns)
                    .and_then(|g| g.pose.as_ref().ok())
                    .map(|p| p.tumour_mm);
                if let Some(t) = tumour {
                    let d2: f64 = t.iter().zip(reference).map(|(a, b)| (a - b).powi(2)).sum();
                    // NaN compares false: make a non-finite displacement an inhibit too.
                    if !(d2.sqrt() <= self.settings.tolerance_mm) {
                        reasons.insert(Reason::TumourDisplacement);
                    }
                }
            }
        }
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
        let transition = (state != self.state).then_some(Transition {
            from: self.state,
            to: state,
            mode,
            reasons,
        });
        self.state = state;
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
        };
        (gate, transition)
    }
}

#[cfg(test)]
mod tests;
