use super::*;
use messages::{
    CalibrationId, Conditioning, EyePose, EyeState, FrameStamp, GazeSource, MissingReason,
    PoseUncertainty,
};

const MS: i64 = 1_000_000;

/// Spoils a good gaze sample one way.
type Spoil = fn(&mut Gaze);

fn settings() -> Settings {
    Settings {
        gaze_deadline_ns: 10 * MS,
        motion_deadline_ns: 10 * MS,
        max_latency_ns: 15 * MS,
        validity_ns: 8 * MS,
        settle_ns: 20 * MS,
        tolerance_mm: 1.0,
        tolerance_deg: 2.0,
        sigmas: SIGMAS,
        min_confidence: MIN_CONFIDENCE,
        reference_samples: 3,
        reference_spread_mm: 0.05,
        required_nodes: vec![NodeName::new("solver").unwrap()],
        frame_drop_limit: 4,
        clock_skew_limit_ns: CLOCK_SKEW_LIMIT_NS,
        calibration_id: CalibrationId(7),
        plan_id: PlanId(1),
        heartbeat_deadline_ns: 1_000 * MS,
        allow_uncalibrated_optics: false,
    }
}

/// The reference epoch the tests' samples carry.
const EPOCH: u64 = 0xe9;

/// A node's signed heartbeat (the bus checked the signature).
fn heartbeat(node: &str, t: i64) -> Health {
    Health {
        node: node.into(),
        produced_ns: t,
        state: messages::HealthState::Ok,
        rate_hz: 1.0,
        skipped_frames: 0,
        latency_p50_ns: 0,
        latency_max_ns: 0,
        detail: String::new(),
    }
}

fn gaze(t: i64, tumour_x: f64) -> Gaze {
    Gaze {
        stamp: FrameStamp {
            frame_id: t as u64,
            capture_ns: t,
            frame_published_ns: t,
        },
        produced_ns: t,
        calibration_id: CalibrationId(7),
        plan_id: PlanId(1),
        source: GazeSource::Stereo,
        pose: Ok(EyePose {
            tumour_mm: [tumour_x, 0.0, 420.0],
            optic_axis: [0.0, 0.0, -1.0],
            uncertainty: PoseUncertainty {
                tumour_displacement_sigma_mm: 0.01,
                optic_axis_sigma_deg: 0.01,
                torsion_sigma_deg: 0.01,
                ..PoseUncertainty::default()
            },
            conditioning: Conditioning::default(),
            ..EyePose::default()
        }),
        confidence: 0.9,
        reference_epoch: EPOCH,
        optics_calibrated: true,
    }
}

fn motion(camera: CameraId, t: i64, flags: u32) -> Motion {
    Motion {
        camera,
        stamp: FrameStamp {
            frame_id: t as u64,
            capture_ns: t,
            frame_published_ns: t,
        },
        produced_ns: t,
        calibration_id: CalibrationId(7),
        eye_state: EyeState::Open,
        flags: MotionFlags(flags),
        angular_speed_deg_s: 0.0,
        lid_aperture: 1.0,
        frames_dropped: 0,
        confidence: 1.0,
        watched_px: [0; 4],
    }
}

fn solver() -> NodeName {
    NodeName::new("solver").unwrap()
}

/// Runs a steady, healthy eye at 1 kHz from `from` for `ms`, returning the last gate.
fn steady(logic: &mut GateLogic, from: i64, ms: i64) -> Gate {
    let mut last = None;
    for i in 0..ms {
        let t = from + i * MS;
        for camera in CameraId::BOTH {
            logic.on_motion(motion(camera, t, 0), t, t);
        }
        last = Some(logic.on_gaze(gaze(t, 0.0), t, t).0);
    }
    last.unwrap()
}

fn enabled_logic() -> (GateLogic, i64) {
    let mut logic = GateLogic::new(settings());
    logic.on_health(&heartbeat("solver", 0), 0, 0);
    logic.arm();
    logic.set_reference(EPOCH, -1);
    let gate = steady(&mut logic, 0, 40);
    assert_eq!(gate.state, GateState::Enable, "{}", gate.reasons);
    (logic, 40 * MS)
}

fn reasons(list: &[Reason]) -> ReasonSet {
    list.iter().copied().collect()
}

#[test]
fn nothing_enables_before_arming() {
    let mut logic = GateLogic::new(settings());
    logic.on_health(&heartbeat("solver", 0), 0, 0);
    logic.set_reference(EPOCH, -1);
    let gate = steady(&mut logic, 0, 100);
    assert_eq!(gate.state, GateState::Inhibit);
    assert_eq!(gate.reasons, reasons(&[Reason::NotArmed]));
    assert_eq!(gate.mode, ArbiterMode::Disarmed);
}

#[test]
fn enable_waits_for_reference_and_settle_time() {
    let mut logic = GateLogic::new(settings());
    logic.on_health(&heartbeat("solver", 0), 0, 0);
    logic.arm();
    let gate = steady(&mut logic, 0, 5);
    assert_eq!(
        gate.reasons,
        reasons(&[Reason::NoReference]),
        "no capture asked for"
    );
    logic.set_reference(EPOCH, 5 * MS - 1);
    let gate = steady(&mut logic, 5 * MS, 2);
    assert!(gate.reasons.contains(Reason::NoReference));
    let gate = steady(&mut logic, 7 * MS, 10);
    let notices = logic.take_notices();
    assert!(
        notices
            .iter()
            .any(|n| matches!(n, Notice::ReferenceSet { samples: 3, .. })),
        "{notices:?}"
    );
    assert_eq!(gate.reasons, reasons(&[Reason::Settling]));
    let gate = steady(&mut logic, 17 * MS, 25);
    assert_eq!(gate.state, GateState::Enable);
    assert_eq!(gate.valid_until_ns, gate.produced_ns + 8 * MS);
}

#[test]
fn reference_capture_takes_consecutive_good_samples_made_after_the_request() {
    let mut logic = GateLogic::new(settings());
    logic.on_health(&heartbeat("solver", 0), 0, 0);
    logic.arm();
    logic.set_reference(EPOCH, 10 * MS);
    // Produced before the request: not counted, whatever they say.
    for i in 0..5 {
        let t = 10 * MS + i * MS;
        for camera in CameraId::BOTH {
            logic.on_motion(motion(camera, t, 0), t, t);
        }
        let mut g = gaze(t, 5.0);
        g.produced_ns = 10 * MS - 1;
        logic.on_gaze(g, t, t);
    }
    // Two good samples, then a blink breaks the run, then three good ones at x = 0.3.
    let mut t = 20 * MS;
    for (x, flags) in [
        (9.0, 0),
        (9.0, 0),
        (0.3, MotionFlags::BLINK),
        (0.3, 0),
        (0.3, 0),
        (0.3, 0),
    ] {
        for camera in CameraId::BOTH {
            logic.on_motion(motion(camera, t, flags), t, t);
        }
        logic.on_gaze(gaze(t, x), t, t);
        t += MS;
    }
    let set = logic
        .take_notices()
        .into_iter()
        .find_map(|n| match n {
            Notice::ReferenceSet {
                tumour_mm, samples, ..
            } => Some((tumour_mm, samples)),
            _ => None,
        })
        .expect("a reference");
    assert_eq!(set.1, 3);
    assert!((set.0[0] - 0.3).abs() < 1e-12, "{set:?}");
}

#[test]
fn a_displacement_beyond_tolerance_inhibits_at_once_and_clears_after_settling() {
    let (mut logic, t) = enabled_logic();
    for camera in CameraId::BOTH {
        logic.on_motion(motion(camera, t, 0), t, t);
    }
    let (gate, transition) = logic.on_gaze(gaze(t, 1.5), t, t);
    assert_eq!(gate.state, GateState::Inhibit);
    assert_eq!(gate.reasons, reasons(&[Reason::TumourDisplacement]));
    assert_eq!(transition.unwrap().to, GateState::Inhibit);
    let gate = steady(&mut logic, t + MS, 10);
    assert_eq!(gate.reasons, reasons(&[Reason::Settling]));
    let gate = steady(&mut logic, t + 11 * MS, 20);
    assert_eq!(gate.state, GateState::Enable);
}

#[test]
fn the_measurements_uncertainty_counts_against_the_tolerance() {
    let (mut logic, t) = enabled_logic();
    for camera in CameraId::BOTH {
        logic.on_motion(motion(camera, t, 0), t, t);
    }
    // 0.95 mm is inside 1 mm, but not by two sigmas of 0.05 mm.
    let mut g = gaze(t, 0.95);
    if let Ok(p) = &mut g.pose {
        p.uncertainty.tumour_displacement_sigma_mm = 0.05;
    }
    let (gate, _) = logic.on_gaze(g, t, t);
    assert_eq!(gate.reasons, reasons(&[Reason::TumourDisplacement]));
}

#[test]
fn a_rotation_beyond_tolerance_inhibits() {
    // Torsion alone (the tumour unmoved) and the optic axis alone.
    for turn in [(2.5, [0.0, 0.0, -1.0]), (0.0, [0.05, 0.0, -1.0])] {
        let (mut logic, t) = enabled_logic();
        for camera in CameraId::BOTH {
            logic.on_motion(motion(camera, t, 0), t, t);
        }
        let mut g = gaze(t, 0.0);
        if let Ok(p) = &mut g.pose {
            p.torsion_deg = turn.0;
            p.optic_axis = turn.1;
        }
        let (gate, _) = logic.on_gaze(g, t, t);
        assert_eq!(gate.reasons, reasons(&[Reason::Rotation]), "{turn:?}");
    }
}

#[test]
fn eye_motion_inhibits_on_the_watchdogs_message_and_clears_by_itself() {
    for (flag, reason) in [
        (MotionFlags::BLINK, Reason::Blink),
        (MotionFlags::SACCADE, Reason::Saccade),
        (MotionFlags::LID_OCCLUSION, Reason::LidOcclusion),
        (MotionFlags::BLUR, Reason::Blur),
        (MotionFlags::UNDEREXPOSED, Reason::LowConfidence),
        // A stalled camera inhibits; when its frames flow again the gate may enable.
        (MotionFlags::CAMERA_STALLED, Reason::CameraFault),
    ] {
        let (mut logic, t) = enabled_logic();
        // Immediate: the motion message itself is answered, no gaze sample needed.
        let (gate, transition) = logic
            .on_motion(motion(CameraId::Right, t, flag), t, t)
            .expect("an immediate inhibit");
        assert_eq!(gate.reasons, reasons(&[reason]), "{reason}");
        assert_eq!(transition.unwrap().to, GateState::Inhibit);
        let gate = steady(&mut logic, t + MS, 40);
        assert_eq!(
            gate.state,
            GateState::Enable,
            "{reason} must clear by itself"
        );
    }
}

#[test]
fn silence_from_the_solver_inhibits_on_the_first_tick_past_the_deadline() {
    let (mut logic, t) = enabled_logic();
    // The last gate went out at t - 1 ms: no heartbeat due yet, nothing worse.
    assert!(logic.on_tick(t + 2 * MS, t + 2 * MS, 4 * MS).is_none());
    for camera in CameraId::BOTH {
        logic.on_motion(motion(camera, t + 5 * MS, 0), t + 5 * MS, t + 5 * MS);
    }
    // The last sample arrived at t - 1 ms: fresh for 10 ms. The heartbeat at t + 8 ms
    // still enables; the tick past the deadline inhibits before the next heartbeat.
    let (gate, _) = logic.on_tick(t + 8 * MS, t + 8 * MS, 4 * MS).unwrap();
    assert_eq!(gate.state, GateState::Enable);
    assert!(logic.on_tick(t + 9 * MS, t + 9 * MS, 4 * MS).is_none());
    let (gate, _) = logic.on_tick(t + 10 * MS, t + 10 * MS, 4 * MS).unwrap();
    assert_eq!(gate.state, GateState::Inhibit);
    assert_eq!(gate.reasons, reasons(&[Reason::StaleGaze]));
}

#[test]
fn a_sample_delivered_late_is_stale_however_fresh_its_arrival() {
    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    g.stamp.capture_ns = t - 16 * MS;
    for camera in CameraId::BOTH {
        logic.on_motion(motion(camera, t, 0), t, t);
    }
    let (gate, _) = logic.on_gaze(g, t, t);
    assert_eq!(gate.reasons, reasons(&[Reason::StaleGaze]));
}

#[test]
fn silence_from_the_watchdog_inhibits() {
    let (mut logic, t) = enabled_logic();
    let mut gate = None;
    for i in 0..15 {
        let now = t + i * MS;
        logic.on_motion(motion(CameraId::Left, now, 0), now, now);
        gate = Some(logic.on_gaze(gaze(now, 0.0), now, now).0);
    }
    assert_eq!(gate.unwrap().reasons, reasons(&[Reason::StaleMotion]));
}

#[test]
fn a_lost_node_latches_until_an_operator_reset() {
    let (mut logic, t) = enabled_logic();
    let (gate, _) = logic.on_alive(solver(), false, t, t).expect("immediate");
    assert!(gate.reasons.contains(Reason::NodeLost));
    logic.on_health(&heartbeat("solver", t), t, t);
    let gate = steady(&mut logic, t + MS, 100);
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
    assert_eq!(
        gate.reasons,
        reasons(&[Reason::NodeLost, Reason::LatchedFault])
    );
    let latched: Vec<Notice> = logic
        .take_notices()
        .into_iter()
        .filter(|n| matches!(n, Notice::Latched(..)))
        .collect();
    assert!(
        matches!(latched.as_slice(), [Notice::Latched(Reason::NodeLost, _)]),
        "{latched:?}"
    );
    let t = t + 101 * MS;
    logic.on_command("physicist", Command::ResetLatch, t, t);
    let gate = steady(&mut logic, t, 40);
    assert_eq!(gate.state, GateState::Enable);
}

#[test]
fn a_required_node_never_seen_inhibits_without_latching() {
    let mut logic = GateLogic::new(settings());
    logic.arm();
    logic.set_reference(EPOCH, -1);
    let gate = steady(&mut logic, 0, 50);
    assert!(gate.reasons.contains(Reason::NodeLost));
    assert_ne!(gate.mode, ArbiterMode::LatchedFault);
    // A liveliness token proves nothing: anyone may declare one.
    logic.on_alive(solver(), true, 50 * MS, 50 * MS);
    let gate = steady(&mut logic, 50 * MS, 40);
    assert!(gate.reasons.contains(Reason::NodeLost), "{}", gate.reasons);
    // Nor does its loss latch a node never heard.
    logic.on_alive(solver(), false, 90 * MS, 90 * MS);
    logic.on_health(&heartbeat("solver", 91 * MS), 91 * MS, 91 * MS);
    let gate = steady(&mut logic, 91 * MS, 40);
    assert_eq!(gate.state, GateState::Enable, "{}", gate.reasons);
}

#[test]
fn a_node_whose_heartbeat_stops_is_missing() {
    let (mut logic, t) = enabled_logic();
    // The heartbeat deadline is 1 s: 40 ms after start plus 1 s of samples.
    let gate = steady(&mut logic, t, 1_000);
    assert!(gate.reasons.contains(Reason::NodeLost), "{}", gate.reasons);
    assert_ne!(
        gate.mode,
        ArbiterMode::LatchedFault,
        "a stale heartbeat does not latch"
    );
}

#[test]
fn a_flagged_verdict_while_settling_restarts_the_settle_time() {
    let (mut logic, t) = enabled_logic();
    // A blink: inhibit, then clean frames begin to settle.
    logic.on_motion(motion(CameraId::Left, t, MotionFlags::BLINK), t, t);
    let t = t + MS;
    steady(&mut logic, t, 15);
    // 15 ms into the 20 ms settle, one flagged verdict, overwritten by a clean one before
    // the next gaze sample.
    let t = t + 15 * MS;
    logic.on_motion(motion(CameraId::Right, t, MotionFlags::SACCADE), t, t);
    logic.on_motion(motion(CameraId::Right, t, 0), t, t);
    // 10 ms on: without the restart it would have enabled at 20 ms.
    let t = t + MS;
    let gate = steady(&mut logic, t, 10);
    assert_eq!(gate.state, GateState::Inhibit, "{}", gate.reasons);
    let gate = steady(&mut logic, t + 10 * MS, 15);
    assert_eq!(gate.state, GateState::Enable, "{}", gate.reasons);
}

#[test]
fn a_settle_time_restarted_between_samples_is_published_at_once() {
    let (mut logic, t) = enabled_logic();
    logic.on_motion(motion(CameraId::Left, t, MotionFlags::BLINK), t, t);
    let t = t + MS;
    steady(&mut logic, t, 5);
    // Settling: a flagged verdict between two samples restarts it, and says so now (the
    // record then holds the instant the gate's course changed).
    let t = t + 5 * MS;
    let restarted = logic.on_motion(motion(CameraId::Right, t, MotionFlags::SACCADE), t, t);
    let (gate, _) = restarted.expect("the restart is published");
    assert_eq!(gate.state, GateState::Inhibit);
    assert!(gate.reasons.contains(Reason::Saccade), "{}", gate.reasons);
    // Once restarted and inhibited, the same again is no news.
    let again = logic.on_motion(motion(CameraId::Right, t, MotionFlags::SACCADE), t, t);
    assert!(again.is_none());
}

#[test]
fn a_flagged_verdict_on_the_gaze_frame_counts_though_a_clean_one_followed() {
    let (mut logic, t) = enabled_logic();
    let mut flagged = motion(CameraId::Left, t, MotionFlags::BLINK);
    flagged.stamp.frame_id = t as u64;
    logic.on_motion(flagged, t, t);
    let mut clean = motion(CameraId::Left, t, 0);
    clean.stamp.frame_id = t as u64 + 1;
    logic.on_motion(clean, t, t);
    let (gate, _) = logic.on_gaze(gaze(t, 0.0), t, t);
    assert!(gate.reasons.contains(Reason::Blink), "{}", gate.reasons);
}

#[test]
fn enable_needs_each_cameras_verdict_on_the_gaze_frame() {
    let (mut logic, t) = enabled_logic();
    let mut gate = None;
    for i in 0..5 {
        let now = t + i * MS;
        for camera in CameraId::BOTH {
            // Fresh verdicts, but of frames long past.
            let mut m = motion(camera, now, 0);
            m.stamp.frame_id = 3;
            logic.on_motion(m, now, now);
        }
        gate = Some(logic.on_gaze(gaze(now, 0.0), now, now).0);
    }
    let gate = gate.unwrap();
    assert_eq!(
        gate.reasons,
        reasons(&[Reason::StaleMotion]),
        "{}",
        gate.reasons
    );
}

#[test]
fn samples_of_another_epoch_or_without_the_subjects_optics_inhibit() {
    let (mut logic, t) = enabled_logic();
    let mut other = gaze(t, 0.0);
    other.reference_epoch = EPOCH + 1;
    let (gate, _) = logic.on_gaze(other, t, t);
    assert!(
        gate.reasons.contains(Reason::OtherReference),
        "{}",
        gate.reasons
    );
    let mut uncalibrated = gaze(t + MS, 0.0);
    uncalibrated.optics_calibrated = false;
    let (gate, _) = logic.on_gaze(uncalibrated, t + MS, t + MS);
    assert!(
        gate.reasons.contains(Reason::UncalibratedOptics),
        "{}",
        gate.reasons
    );
}

#[test]
fn a_failed_node_latches_and_a_stalled_camera_inhibits() {
    let (mut logic, t) = enabled_logic();
    let health = Health {
        node: "solver".into(),
        produced_ns: t,
        state: HealthState::Failed,
        rate_hz: 0.0,
        skipped_frames: 0,
        latency_p50_ns: 0,
        latency_max_ns: 0,
        detail: "out of memory".into(),
    };
    let (gate, _) = logic.on_health(&health, t, t).expect("immediate");
    assert!(gate.reasons.contains(Reason::NodeFailed));
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);

    let (mut logic, t) = enabled_logic();
    let mut camera = CameraState {
        status: CameraStatus::Disconnected,
        ..CameraState::starting(
            CameraId::Left,
            "sim".into(),
            CalibrationId(7),
            (1280, 1024),
            224.0,
            3000,
            t,
        )
    };
    let (gate, _) = logic.on_camera(&camera, t, t).expect("immediate");
    assert_eq!(gate.reasons, reasons(&[Reason::CameraFault]));
    camera.status = CameraStatus::Streaming;
    logic.on_camera(&camera, t, t);
    assert_eq!(steady(&mut logic, t, 40).state, GateState::Enable);
}

#[test]
fn mismatched_ids_clock_skew_and_drops_latch() {
    let cases: [(Spoil, Reason); 3] = [
        (
            |g| g.calibration_id = CalibrationId(8),
            Reason::CalibrationMismatch,
        ),
        (|g| g.plan_id = PlanId(2), Reason::PlanMismatch),
        (|g| g.produced_ns += 100 * MS, Reason::ClockSkew),
    ];
    for (spoil, reason) in cases {
        let (mut logic, t) = enabled_logic();
        let mut g = gaze(t, 0.0);
        spoil(&mut g);
        let (gate, _) = logic.on_gaze(g, t, t);
        assert!(gate.reasons.contains(reason), "{reason}");
        let gate = steady(&mut logic, t + MS, 50);
        assert_eq!(gate.mode, ArbiterMode::LatchedFault, "{reason} latches");
    }

    let (mut logic, t) = enabled_logic();
    let mut m = motion(CameraId::Left, t, MotionFlags::FRAMES_DROPPED);
    m.frames_dropped = 5;
    logic.on_motion(m, t, t).expect("immediate");
    let gate = steady(&mut logic, t, 50);
    assert!(gate.reasons.contains(Reason::FramesDropped));
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
}

#[test]
fn a_late_delivery_or_a_backlog_is_stale_and_a_clock_behind_ours_latches_once_it_dates_a_second() {
    let (mut logic, t) = enabled_logic();
    // One sample delivered 100 ms after it was made (a busy machine): stale, no latch.
    let mut g = gaze(t - 100 * MS, 0.0);
    g.stamp.capture_ns = t - 101 * MS;
    let (gate, _) = logic.on_gaze(g, t, t);
    assert!(gate.reasons.contains(Reason::StaleGaze), "{}", gate.reasons);
    assert_ne!(gate.mode, ArbiterMode::LatchedFault);
    let gate = steady(&mut logic, t + MS, 250);
    assert_eq!(
        gate.state,
        GateState::Enable,
        "a late delivery does not latch"
    );

    // A stalled host, then the backlog of 150 ms of one stream delivered at once (40
    // messages, every one of them late): stale, no latch, and the gate enables again.
    let (mut logic, t) = enabled_logic();
    let after = t + 150 * MS;
    for i in 0..40 {
        let made = t + i * 3_750_000;
        let now = after + i * 50_000;
        logic.on_motion(motion(CameraId::Left, made, 0), now, now);
        let (gate, _) = logic.on_tick(now, now, 0).expect("heartbeat");
        assert_ne!(gate.mode, ArbiterMode::LatchedFault, "backlog message {i}");
    }
    let gate = steady(&mut logic, after + 2 * MS, 250);
    assert_eq!(gate.state, GateState::Enable, "{}", gate.reasons);

    // A producer whose clock runs 100 ms behind ours dates every message in our past: the
    // run of them latches once it has lasted SKEW_RUN_NS, and not before.
    let (mut logic, t) = enabled_logic();
    let period = 4_464_286;
    let messages = SKEW_RUN_NS / period + 1;
    assert!(messages > i64::from(SKEW_RUN));
    let mut mode = None;
    for i in 0..=messages {
        let now = t + i * period;
        logic.on_motion(motion(CameraId::Left, now - 100 * MS, 0), now, now);
        mode = Some(logic.on_tick(now, now, 0).expect("heartbeat").0.mode);
        if i * period < SKEW_RUN_NS {
            assert_ne!(mode, Some(ArbiterMode::LatchedFault), "message {i}");
        }
    }
    assert_eq!(mode, Some(ArbiterMode::LatchedFault));
}

#[test]
fn a_jump_of_the_arbiters_own_clock_latches() {
    let (mut logic, t) = enabled_logic();
    // The realtime clock steps 1 s ahead of the monotonic one.
    let decided = logic.on_tick(t + MS, t + MS + 1_000_000_000, 4 * MS);
    let (gate, _) = decided.expect("immediate");
    assert!(gate.reasons.contains(Reason::ClockSkew));
    assert!(logic.own_clock_jumped());
}

#[test]
fn a_slewed_clock_is_no_jump() {
    let (mut logic, t) = enabled_logic();
    // 5 ms/s of slew (seen on a VM catching up its realtime clock), ticked every 1 ms.
    for k in 1..2000 {
        logic.on_tick(t + k * MS, t + k * MS + k * 5_000, 4 * MS);
    }
    assert!(!logic.own_clock_jumped());
}

#[test]
fn missing_pose_low_confidence_degenerate_geometry_and_monocular_inhibit() {
    let cases: [(Spoil, Reason); 6] = [
        (|g| g.pose = Err(MissingReason::NoStereo), Reason::NoGaze),
        (
            |g| g.pose = Err(MissingReason::DegenerateGeometry),
            Reason::DegenerateGeometry,
        ),
        (|g| g.confidence = 0.1, Reason::LowConfidence),
        (|g| g.confidence = f32::NAN, Reason::LowConfidence),
        (
            |g| {
                if let Ok(p) = &mut g.pose {
                    p.conditioning.degenerate = true;
                }
            },
            Reason::DegenerateGeometry,
        ),
        (
            |g| g.source = GazeSource::Monocular(CameraId::Left),
            Reason::NoGaze,
        ),
    ];
    for (spoil, reason) in cases {
        let (mut logic, t) = enabled_logic();
        let mut g = gaze(t, 0.0);
        spoil(&mut g);
        let (gate, _) = logic.on_gaze(g, t, t);
        assert!(gate.reasons.contains(reason), "{reason}: {}", gate.reasons);
        assert_eq!(gate.state, GateState::Inhibit);
    }
    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    if let Ok(pose) = &mut g.pose {
        pose.tumour_mm[0] = f64::NAN;
    }
    let (gate, _) = logic.on_gaze(g, t, t);
    assert!(gate.reasons.contains(Reason::TumourDisplacement));
}

#[test]
fn a_bad_input_inhibits_at_once_and_restarts_settling() {
    let (mut logic, t) = enabled_logic();
    let (gate, _) = logic.on_bad_input(t, t);
    assert_eq!(gate.reasons, reasons(&[Reason::BadInput]));
    let gate = steady(&mut logic, t + MS, 10);
    assert_eq!(gate.reasons, reasons(&[Reason::Settling]));
    assert_eq!(steady(&mut logic, t + 11 * MS, 20).state, GateState::Enable);
}

#[test]
fn disarming_inhibits_and_every_mode_change_is_a_transition() {
    let (mut logic, t) = enabled_logic();
    let (gate, transition) = logic.on_command("therapist", Command::Disarm, t, t);
    assert_eq!(gate.mode, ArbiterMode::Disarmed);
    let transition = transition.unwrap();
    assert_eq!(
        (transition.from_mode, transition.mode),
        (ArbiterMode::Enabled, ArbiterMode::Disarmed)
    );
    // Armed again: inhibited (settling) is a mode change without a gate change.
    let (_, transition) = logic.on_command("therapist", Command::Arm, t + MS, t + MS);
    let transition = transition.unwrap();
    assert_eq!(transition.from, GateState::Inhibit);
    assert_eq!(transition.to, GateState::Inhibit);
    assert_eq!(transition.mode, ArbiterMode::ArmedInhibit);
}

#[test]
fn a_restarted_arbiter_waits_for_an_operator_reset() {
    let mut logic = GateLogic::new(settings());
    logic.latch_restart(1);
    logic.on_health(&heartbeat("solver", 0), 0, 0);
    logic.arm();
    logic.set_reference(EPOCH, -1);
    let gate = steady(&mut logic, 0, 100);
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
    assert!(gate.reasons.contains(Reason::NodeFailed));
    logic.on_command("physicist", Command::ResetLatch, 100 * MS, 100 * MS);
    assert_eq!(steady(&mut logic, 100 * MS, 40).state, GateState::Enable);
}

#[test]
fn an_eye_that_drifts_gives_no_reference_until_it_holds_still() {
    let mut logic = GateLogic::new(settings());
    logic.on_health(&heartbeat("solver", 0), 0, 0);
    logic.arm();
    logic.set_reference(EPOCH, -1);
    // A slow turn (no saccade for the watchdog): 0.1 mm per sample.
    for i in 0..20 {
        let t = i * MS;
        for camera in CameraId::BOTH {
            logic.on_motion(motion(camera, t, 0), t, t);
        }
        logic.on_gaze(gaze(t, 0.1 * i as f64), t, t);
    }
    assert!(
        !logic
            .take_notices()
            .iter()
            .any(|n| matches!(n, Notice::ReferenceSet { .. }))
    );
    // Then still, at 2.0 mm: three samples make the reference there.
    let gate = steady_at(&mut logic, 20 * MS, 3, 2.0);
    assert!(gate.reasons.contains(Reason::Settling) || gate.reasons.is_empty());
    let set = logic.take_notices().into_iter().find_map(|n| match n {
        Notice::ReferenceSet { tumour_mm, .. } => Some(tumour_mm),
        _ => None,
    });
    assert_eq!(set.map(|t| t[0]), Some(2.0));
}

fn steady_at(logic: &mut GateLogic, from: i64, ms: i64, x: f64) -> Gate {
    let mut last = None;
    for i in 0..ms {
        let t = from + i * MS;
        for camera in CameraId::BOTH {
            logic.on_motion(motion(camera, t, 0), t, t);
        }
        last = Some(logic.on_gaze(gaze(t, x), t, t).0);
    }
    last.unwrap()
}

#[test]
fn another_hosts_clock_beyond_its_bound_latches_within_it_does_not() {
    let clock = |offset_ns: i64, round_trip_ns: i64| messages::ClockOffset {
        host: "beam".into(),
        offset_ns,
        round_trip_ns,
        measured_ns: 0,
    };
    // Within the bound, or within it once half the round trip is allowed: no latch.
    for (offset, round_trip) in [(5 * MS, MS), (-9 * MS, MS), (12 * MS, 6 * MS)] {
        let (mut logic, t) = enabled_logic();
        logic.on_host_clock(&clock(offset, round_trip), t, t);
        let (gate, _) = logic.on_tick(t + MS, t + MS, 0).expect("heartbeat");
        assert_ne!(gate.mode, ArbiterMode::LatchedFault, "offset {offset} ns");
    }
    // The clinic test's host 30 ms behind: latched, and it stays latched when the clock
    // comes back.
    let (mut logic, t) = enabled_logic();
    logic.on_host_clock(&clock(-30 * MS, MS), t, t);
    let (gate, _) = logic.on_tick(t + MS, t + MS, 0).expect("heartbeat");
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
    assert!(gate.reasons.contains(Reason::ClockSkew));
    logic.on_host_clock(&clock(0, MS), t + 2 * MS, t + 2 * MS);
    let (gate, _) = logic.on_tick(t + 3 * MS, t + 3 * MS, 0).expect("heartbeat");
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
}

/// Each gate message names the newest verdict of each camera it used and when the arbiter
/// received it (its realtime clock): a recording holds what the motion deadline counted
/// from, however late the verdict was on its way.
#[test]
fn the_gate_names_each_cameras_newest_verdict_and_its_receipt() {
    let (mut logic, t) = enabled_logic();
    let late = motion(CameraId::Left, t, 0);
    // Produced at t, received 3 ms later on the monotonic clock, at t + 1003 ms realtime.
    logic.on_motion(late, t + 3 * MS, t + 1_003 * MS);
    let gate = logic.on_gaze(gaze(t, 0.0), t + 4 * MS, t + 1_004 * MS).0;
    assert_eq!(
        gate.motion[0],
        Some(MotionHeld {
            frame_id: t as u64,
            produced_ns: t,
            received_ns: t + 1_003 * MS,
        })
    );
    // The right camera's newest is still the steady run's last.
    let right = gate.motion[1].unwrap();
    assert_eq!(right.frame_id, (t - MS) as u64);
    assert_eq!(right.received_ns, t - MS);
}
