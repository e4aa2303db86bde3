use super::*;
use messages::{
    CalibrationId, Conditioning, EyePose, EyeState, FrameStamp, GazeSource, MissingReason,
};

const MS: i64 = 1_000_000;

fn settings() -> Settings {
    Settings {
        gaze_deadline_ns: 10 * MS,
        motion_deadline_ns: 10 * MS,
        validity_ns: 8 * MS,
        settle_ns: 20 * MS,
        tolerance_mm: 1.0,
        min_confidence: 0.3,
        reference_samples: 3,
        required_nodes: vec![NodeName::new("solver").unwrap()],
        frame_drop_limit: 4,
        clock_skew_limit_ns: 50 * MS,
        calibration_id: CalibrationId(7),
        plan_id: PlanId(1),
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
        source: GazeSource::Stereo,
        pose: Ok(EyePose {
            tumour_mm: [tumour_x, 0.0, 420.0],
            conditioning: Conditioning::default(),
            ..EyePose::default()
        }),
        confidence: 0.9,
    }
}

fn motion(camera: CameraId, t: i64, flags: u32) -> Motion {
    Motion {
        camera,
        stamp: FrameStamp::default(),
        produced_ns: t,
        calibration_id: CalibrationId(7),
        eye_state: EyeState::Open,
        flags: MotionFlags(flags),
        angular_speed_deg_s: 0.0,
        lid_aperture: 1.0,
        frames_dropped: 0,
        confidence: 1.0,
    }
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
    logic.on_alive(NodeName::new("solver").unwrap(), true);
    logic.arm();
    let gate = steady(&mut logic, 0, 40);
    assert_eq!(gate.state, GateState::Enable, "{}", gate.reasons);
    (logic, 40 * MS)
}

#[test]
fn nothing_enables_before_arming() {
    let mut logic = GateLogic::new(settings());
    logic.on_alive(NodeName::new("solver").unwrap(), true);
    let gate = steady(&mut logic, 0, 100);
    assert_eq!(gate.state, GateState::Inhibit);
    assert!(gate.reasons.contains(Reason::NotArmed));
    assert_eq!(gate.mode, ArbiterMode::Disarmed);
}

#[test]
fn enable_waits_for_reference_and_settle_time() {
    let mut logic = GateLogic::new(settings());
    logic.on_alive(NodeName::new("solver").unwrap(), true);
    logic.arm();
    let gate = steady(&mut logic, 0, 2);
    assert!(gate.reasons.contains(Reason::NoReference));
    let gate = steady(&mut logic, 2 * MS, 10);
    assert!(logic.reference_mm().is_some());
    assert_eq!(gate.reasons, [Reason::Settling].into_iter().collect());
    let gate = steady(&mut logic, 12 * MS, 25);
    assert_eq!(gate.state, GateState::Enable);
    assert_eq!(gate.valid_until_ns, gate.produced_ns + 8 * MS);
}

#[test]
fn a_displacement_beyond_tolerance_inhibits_at_once_and_clears_after_settling() {
    let (mut logic, t) = enabled_logic();
    for camera in CameraId::BOTH {
        logic.on_motion(motion(camera, t, 0), t, t);
    }
    let (gate, transition) = logic.on_gaze(gaze(t, 1.5), t, t);
    assert_eq!(gate.state, GateState::Inhibit);
    assert!(gate.reasons.contains(Reason::TumourDisplacement));
    assert_eq!(transition.unwrap().to, GateState::Inhibit);
    let gate = steady(&mut logic, t + MS, 10);
    assert_eq!(gate.reasons, [Reason::Settling].into_iter().collect());
    let gate = steady(&mut logic, t + 11 * MS, 20);
    assert_eq!(gate.state, GateState::Enable);
}

#[test]
fn blink_and_saccade_inhibit_and_clear_by_themselves() {
    for (flag, reason) in [
        (MotionFlags::BLINK, Reason::Blink),
        (MotionFlags::SACCADE, Reason::Saccade),
        (MotionFlags::LID_OCCLUSION, Reason::LidOcclusion),
        (MotionFlags::BLUR, Reason::Blur),
        // A stalled camera inhibits; when its frames flow again the gate may enable.
        (MotionFlags::CAMERA_STALLED, Reason::CameraFault),
    ] {
        let (mut logic, t) = enabled_logic();
        logic.on_motion(motion(CameraId::Right, t, flag), t, t);
        logic.on_motion(motion(CameraId::Left, t, 0), t, t);
        let (gate, _) = logic.on_gaze(gaze(t, 0.0), t, t);
        assert!(gate.reasons.contains(reason), "{reason}");
        assert_eq!(gate.state, GateState::Inhibit);
        let gate = steady(&mut logic, t + MS, 40);
        assert_eq!(
            gate.state,
            GateState::Enable,
            "{reason} must clear by itself"
        );
    }
}

#[test]
fn silence_from_the_solver_inhibits_on_the_next_tick_past_the_deadline() {
    let (mut logic, t) = enabled_logic();
    let (gate, _) = logic.on_tick(t + 5 * MS, t + 5 * MS, 4 * MS).unwrap();
    assert_eq!(gate.state, GateState::Enable);
    let (gate, _) = logic.on_tick(t + 11 * MS, t + 11 * MS, 4 * MS).unwrap();
    assert_eq!(gate.state, GateState::Inhibit);
    assert!(gate.reasons.contains(Reason::StaleGaze));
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
    let gate = gate.unwrap();
    assert!(gate.reasons.contains(Reason::StaleMotion));
}

#[test]
fn a_lost_node_latches_even_after_it_returns() {
    let (mut logic, t) = enabled_logic();
    let solver = NodeName::new("solver").unwrap();
    logic.on_alive(solver.clone(), false);
    let (gate, _) = logic.on_gaze(gaze(t, 0.0), t, t);
    assert!(gate.reasons.contains(Reason::NodeLost));
    logic.on_alive(solver, true);
    let gate = steady(&mut logic, t + MS, 100);
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
    assert!(gate.reasons.contains(Reason::LatchedFault));
}

#[test]
fn a_required_node_never_seen_inhibits_without_latching() {
    let mut logic = GateLogic::new(settings());
    logic.arm();
    let gate = steady(&mut logic, 0, 50);
    assert!(gate.reasons.contains(Reason::NodeLost));
    assert_ne!(gate.mode, ArbiterMode::LatchedFault);
    logic.on_alive(NodeName::new("solver").unwrap(), true);
    let gate = steady(&mut logic, 50 * MS, 40);
    assert_eq!(gate.state, GateState::Enable);
}

#[test]
fn calibration_mismatch_clock_skew_and_drops_latch() {
    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    g.calibration_id = CalibrationId(8);
    let (gate, _) = logic.on_gaze(g, t, t);
    assert!(gate.reasons.contains(Reason::CalibrationMismatch));

    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    g.produced_ns = t - 100 * MS;
    let (gate, _) = logic.on_gaze(g, t, t);
    assert!(gate.reasons.contains(Reason::ClockSkew));

    let (mut logic, t) = enabled_logic();
    let mut m = motion(CameraId::Left, t, MotionFlags::FRAMES_DROPPED);
    m.frames_dropped = 5;
    logic.on_motion(m, t, t);
    let gate = steady(&mut logic, t, 50);
    assert!(gate.reasons.contains(Reason::FramesDropped));
    assert_eq!(gate.mode, ArbiterMode::LatchedFault);
}

#[test]
fn missing_pose_low_confidence_and_degenerate_geometry_inhibit() {
    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    g.pose = Err(MissingReason::NoStereo);
    assert!(logic.on_gaze(g, t, t).0.reasons.contains(Reason::NoGaze));

    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    g.confidence = 0.1;
    assert!(
        logic
            .on_gaze(g, t, t)
            .0
            .reasons
            .contains(Reason::LowConfidence)
    );

    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    if let Ok(pose) = &mut g.pose {
        pose.conditioning.degenerate = true;
    }
    assert!(
        logic
            .on_gaze(g, t, t)
            .0
            .reasons
            .contains(Reason::DegenerateGeometry)
    );

    let (mut logic, t) = enabled_logic();
    let mut g = gaze(t, 0.0);
    if let Ok(pose) = &mut g.pose {
        pose.tumour_mm[0] = f64::NAN;
    }
    assert!(
        logic
            .on_gaze(g, t, t)
            .0
            .reasons
            .contains(Reason::TumourDisplacement)
    );
}
