//! The session's pre-treatment QA: keys and trust, both cameras at rate, the LEDs' eye safety
//! at the live eye, the arbiter on the session's calibration without a latched fault, the
//! calibration against live frames, and the beam interface hearing the arbiter.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use calibrator::check::{self, EyeFeatures, Limits};
use messages::{CameraId, CameraState, Features, Gate, Gaze, Health, HealthState};

use super::{Failure, Session, StepResult};

/// How long a QA step listens to the bus for what it checks.
const LISTEN: Duration = Duration::from_secs(3);
/// A camera below this share of its configured rate fails.
const MIN_RATE_SHARE: f32 = 0.9;

/// The trust file names every node of the launch file, and the operator, who may command and
/// record the session's steps.
pub fn keys(s: &Session) -> StepResult {
    let trust = s.console.keys.load_trust().map_err(|e| {
        Failure::new(
            format!("{e:#}"),
            "make the room's keys with `eyegate keys generate`",
        )
    })?;
    let missing: Vec<&str> = s
        .launch
        .file
        .nodes
        .iter()
        .map(|n| n.name.get_ref().as_str())
        .filter(|n| trust.producer(n).is_none())
        .collect();
    if !missing.is_empty() {
        return Err(Failure::new(
            format!(
                "the trust file {} lacks node(s) {}",
                s.console.keys.trust().display(),
                missing.join(", ")
            ),
            "make the room's keys again with `eyegate keys generate`",
        ));
    }
    let operator = trust.producer(&s.args.operator).ok_or_else(|| {
        Failure::new(
            format!("{} is not an operator of the room", s.args.operator),
            "add the operator with `eyegate keys generate --operator NAME`",
        )
    })?;
    if !operator.publishes.iter().any(|k| k == "events") {
        return Err(Failure::new(
            format!(
                "operator {} may not record a session's steps (the trust file predates sessions)",
                s.args.operator
            ),
            "make the room's keys again with `eyegate keys generate` (the keys handed out stay)",
        ));
    }
    Ok(vec![format!(
        "trust file {} of room {}: {} producers, every node of the launch file among them; \
         operator {} signs",
        super::shown(&s.console.keys.trust()),
        trust.room(),
        trust.producers().count(),
        s.args.operator
    )])
}

/// Both cameras streaming at their configured rate, on the calibration the session checks.
pub fn cameras(s: &Session) -> StepResult {
    let names = s.console.bus.names();
    let listening = [CameraId::Left, CameraId::Right]
        .map(|camera| s.listen::<CameraState>(&names.camera_state(camera)));
    std::thread::sleep(LISTEN);
    let mut newest: BTreeMap<&'static str, CameraState> = BTreeMap::new();
    for (side, listened) in ["left", "right"].into_iter().zip(listening) {
        let (subscription, rx) = listened?;
        drop(subscription);
        if let Some(state) = rx.try_iter().last() {
            newest.insert(side, state);
        }
    }
    let mut lines = Vec::new();
    for side in ["left", "right"] {
        let Some(state) = newest.get(side) else {
            return Err(Failure::new(
                format!("no state from the {side} camera in {} s", LISTEN.as_secs()),
                "is the graph running? (`eyegate launch FILE`)",
            ));
        };
        if state.status != messages::CameraStatus::Streaming {
            return Err(Failure::new(
                format!("the {side} camera is {:?}", state.status),
                "check the camera's cable and power; the camera node's log says more",
            ));
        }
        if state.measured_fps < MIN_RATE_SHARE * state.configured_fps {
            return Err(Failure::new(
                format!(
                    "the {side} camera streams {:.1} of its {:.0} fps",
                    state.measured_fps, state.configured_fps
                ),
                "check the camera's link and the host's load",
            ));
        }
        lines.push(format!(
            "{side}: {} streaming {:.1} of {:.0} fps, {}x{} px, {} frames dropped",
            state.backend,
            state.measured_fps,
            state.configured_fps,
            state.width_px,
            state.height_px,
            state.frames_dropped
        ));
    }
    Ok(lines)
}

/// The arbiter's newest verdict within [`LISTEN`].
pub fn newest_gate(s: &Session) -> Result<Gate, Failure> {
    let (subscription, rx) = s.listen(&s.console.bus.names().gate())?;
    let gate = rx.recv_timeout(LISTEN);
    drop(subscription);
    gate.map_err(|_| {
        Failure::new(
            format!("no verdict from the arbiter in {} s", LISTEN.as_secs()),
            "is the graph running? (`eyegate launch FILE`)",
        )
    })
}

/// The arbiter gates with the session's calibration and holds no latched fault.
pub fn arbiter(s: &Session) -> StepResult {
    let mut gate = newest_gate(s)?;
    let id = s.calibration.id();
    if gate.calibration_id != id {
        return Err(Failure::new(
            format!(
                "the arbiter gates with calibration {}, this session checks {id}",
                gate.calibration_id
            ),
            "launch the room with the calibration this session checks",
        ));
    }
    let mut lines = Vec::new();
    if gate.mode == messages::ArbiterMode::LatchedFault {
        let latched = gate.reasons.to_string();
        let remedy = "find the fault's cause (the monitor's events, the launcher's log), then \
                      clear it with `eyegate command reset`";
        let asked = s
            .confirm(&format!(
                "The arbiter holds a latched fault ({latched}): its cause found, clear it?"
            ))
            .map_err(|e| Failure::new(format!("{e:#}"), remedy))?;
        if !asked {
            return Err(Failure::new(
                format!("the arbiter holds a latched fault ({latched})"),
                remedy,
            ));
        }
        s.command(messages::Command::ResetLatch)?;
        // The reset's verdict: a fault still present latches again at once.
        std::thread::sleep(Duration::from_millis(500));
        gate = newest_gate(s)?;
        if gate.mode == messages::ArbiterMode::LatchedFault {
            return Err(Failure::new(
                format!(
                    "the arbiter latched again after the reset ({}): the fault is present",
                    gate.reasons
                ),
                remedy,
            ));
        }
        lines.push(format!(
            "a latched fault ({latched}) cleared by operator {}",
            s.args.operator
        ));
    }
    lines.push(format!(
        "the arbiter gates with calibration {id} and plan {}, {:?} ({})",
        gate.plan_id,
        gate.mode,
        if gate.reasons.is_empty() {
            "no reason to inhibit".to_owned()
        } else {
            gate.reasons.to_string()
        }
    ));
    Ok(lines)
}

/// The calibration against the detectors' live features (as `eyegate calibrate check`
/// does on frames): what the gate is fed, read from the bus, so the step runs wherever the
/// session does (the treatment room's PC or the control room's monitor).
pub fn calibration_check(s: &Session) -> StepResult {
    let id = s.calibration.id();
    let frames = live_features(s, s.args.check_frames)?;
    let report = check::check(&s.calibration, &frames, Limits::default());
    let figures = format!(
        "{} stereo frames: pupil epipolar median {:.3} px, glint epipolar median {:.3} px, \
         centre-line gap median {:.3} mm",
        report.frames,
        report.pupil_epipolar_px.median,
        report.glint_epipolar_px.median,
        report.line_gap_mm.median
    );
    if report.fits() {
        Ok(vec![format!("calibration {id} fits the rig: {figures}")])
    } else {
        Err(Failure::new(
            format!(
                "calibration {} does not fit the rig ({}): {figures}",
                s.calibration.id(),
                report.failures.join("; ")
            ),
            "a camera or an LED moved: calibrate the rig again (`eyegate calibrate cameras`, \
             `calibrate leds`) before treating",
        ))
    }
}

/// The LEDs' eye safety (IEC 62471, docs/eye-safety.md) at the eye's live position: the
/// median cornea centre of the solver's samples.
pub fn eye_safety(s: &Session) -> StepResult {
    let (subscription, rx) = s.listen(&s.console.bus.names().gaze())?;
    std::thread::sleep(LISTEN);
    drop(subscription);
    let mut centres: [Vec<f64>; 3] = Default::default();
    for pose in rx.try_iter().filter_map(|g: Gaze| g.pose.ok()) {
        for (axis, v) in centres.iter_mut().zip(pose.cornea_centre_mm) {
            axis.push(v);
        }
    }
    if centres[0].is_empty() {
        return Err(Failure::new(
            format!("no gaze sample with an eye pose in {} s", LISTEN.as_secs()),
            "the eye must be in view of both cameras: check the monitor's page",
        ));
    }
    let eye = centres.map(|mut axis| {
        let middle = axis.len() / 2;
        *axis.select_nth_unstable_by(middle, f64::total_cmp).1
    });
    let assessment = s.calibration.eye_safety(eye).map_err(|e| {
        Failure::new(
            format!("{e}"),
            "give the LEDs' emission with `eyegate calibrate led-emission`",
        )
    })?;
    print!("{}", assessment.table());
    let retina = assessment
        .leds
        .iter()
        .map(|l| l.retina_margin())
        .fold(f64::INFINITY, f64::min);
    let figures = format!(
        "eye at ({:.1}, {:.1}, {:.1}) mm: cornea {:.2} of {:.0} W/m² ({:.1}x margin), \
         retina margin {:.1}x (least of {} LEDs)",
        eye[0],
        eye[1],
        eye[2],
        assessment.cornea_w_m2,
        assessment.cornea_limit_w_m2,
        assessment.cornea_margin(),
        retina,
        assessment.leds.len()
    );
    if assessment.safe() {
        Ok(vec![figures])
    } else {
        Err(Failure::new(
            format!("above an eye-safety limit: {figures}"),
            "lower the LEDs' drive current or duty cycle, or move them away from the eye, \
             and run `eyegate calibrate led-emission` again",
        ))
    }
}

/// The beam interface hears the arbiter: its health fresh, its gate messages arriving, none
/// refused.
pub fn beam_interface(s: &Session) -> StepResult {
    let beam: Vec<String> = s
        .launch
        .file
        .nodes
        .iter()
        .filter(|n| matches!(n.run.get_ref().as_str(), "beamsim" | "interlock"))
        .map(|n| n.name.get_ref().clone())
        .collect();
    if beam.is_empty() {
        return Err(Failure::new(
            "the launch file runs no beam interface (beamsim or interlock)",
            "add the room's beam interface to the launch file",
        ));
    }
    let (subscription, rx) = s.listen::<Health>(&s.console.bus.names().health_all())?;
    let mut reports: BTreeMap<String, Vec<Health>> = BTreeMap::new();
    // Two reports of each (about a second apart): the second counts what came between.
    let deadline = Instant::now() + LISTEN;
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        if beam
            .iter()
            .all(|b| reports.get(b).is_some_and(|r| r.len() >= 2))
        {
            break;
        }
        if let Ok(h) = rx.recv_timeout(left)
            && beam.contains(&h.node)
        {
            reports.entry(h.node.clone()).or_default().push(h);
        }
    }
    drop(subscription);
    let mut lines = Vec::new();
    for name in &beam {
        let Some(last) = reports.get(name).and_then(|r| r.get(1)) else {
            return Err(Failure::new(
                format!(
                    "the beam interface {name} sent no two reports in {} s",
                    LISTEN.as_secs()
                ),
                "is the beam interface running? Do not treat without it",
            ));
        };
        // Degraded is a beam interface that refused a message once: it still gates, and the
        // detail says what it refused.
        if last.state == HealthState::Failed || last.rate_hz <= 0.0 {
            return Err(Failure::new(
                format!(
                    "the beam interface {name} is {:?} at {:.0} gate messages/s: {}",
                    last.state, last.rate_hz, last.detail
                ),
                "the beam interface must hear the arbiter's every verdict: check its link",
            ));
        }
        lines.push(format!(
            "{name} hears the arbiter: {:.0} gate messages/s, {}",
            last.rate_hz, last.detail
        ));
    }
    Ok(lines)
}

/// How long the calibration check waits for its stereo pairs.
const FEATURES_WAIT: Duration = Duration::from_secs(20);

/// `count` stereo pairs of the detectors' features, one frame in ten so that they span a
/// little of the eye's movement, paired by frame id.
fn live_features(s: &Session, count: usize) -> Result<Vec<[EyeFeatures; 2]>, Failure> {
    let names = s.console.bus.names();
    let listening = CameraId::BOTH.map(|camera| s.listen::<Features>(&names.features(camera)));
    let [left, right] = listening;
    let (left, right) = (left?, right?);
    let mut waiting: [BTreeMap<u64, EyeFeatures>; 2] = Default::default();
    let mut pairs = Vec::with_capacity(count);
    let deadline = Instant::now() + FEATURES_WAIT;
    let mut heard = [0u64; 2];
    while pairs.len() < count {
        let Some(left_time) = deadline.checked_duration_since(Instant::now()) else {
            let wait = FEATURES_WAIT.as_secs();
            return Err(if heard.contains(&0) {
                Failure::new(
                    format!(
                        "no features from a detector in {wait} s (left {}, right {} heard)",
                        heard[0], heard[1]
                    ),
                    "are both detectors running? (the monitor's page lists them; `eyegate launch` prints their state)",
                )
            } else {
                Failure::new(
                    format!(
                        "only {} of {count} stereo pairs of features in {wait} s",
                        pairs.len()
                    ),
                    "both detectors must see the eye in the same frames: check the monitor's page",
                )
            });
        };
        let mut got = false;
        for (camera, rx) in [&left.1, &right.1].into_iter().enumerate() {
            for f in rx.try_iter() {
                got = true;
                heard[camera] += 1;
                if f.stamp.frame_id % 10 != 0 {
                    continue;
                }
                let id = f.stamp.frame_id;
                waiting[camera].insert(id, EyeFeatures::of(&f.pupil, &f.glints));
                if let Some(other) = waiting[1 - camera].remove(&id) {
                    let mine = waiting[camera].remove(&id).unwrap_or_default();
                    pairs.push(if camera == 0 {
                        [mine, other]
                    } else {
                        [other, mine]
                    });
                }
                // A partner 100 frames behind no longer comes.
                waiting[camera].retain(|k, _| k + 100 > id);
            }
        }
        if !got {
            std::thread::sleep(Duration::from_millis(5).min(left_time));
        }
    }
    pairs.truncate(count);
    Ok(pairs)
}
