//! One fixed instance of every wire message, shared by the pinning and fuzz tests.

use messages::*;

pub fn stamp() -> FrameStamp {
    FrameStamp {
        frame_id: 4242,
        capture_ns: 1_700_000_000_123_456_789,
        frame_published_ns: 1_700_000_000_124_000_000,
    }
}

pub fn camera_state() -> CameraState {
    CameraState {
        camera: CameraId::Right,
        status: CameraStatus::Streaming,
        backend: "sim".into(),
        produced_ns: 1_700_000_000_200_000_000,
        calibration_id: CalibrationId(0x0123_4567_89ab_cdef),
        last_frame_id: 4242,
        frames_published: 1000,
        frames_dropped: 2,
        configured_fps: 224.0,
        measured_fps: 223.5,
        width_px: 1280,
        height_px: 1024,
        exposure_us: 2000,
        incomplete_frames: 3,
        lost_frames: 1,
        reconnects: 1,
        temperature_c: Some(41.5),
        strobe: Some(StrobeState {
            line: "Line1".into(),
            source: "Timer1Active".into(),
            duration_us: Some(800.0),
        }),
        clock_offset_ns: -1_250_000,
        clock_drift_ppm: 3.5,
    }
}

pub fn features() -> Features {
    Features {
        camera: CameraId::Left,
        stamp: stamp(),
        produced_ns: 1_700_000_000_124_500_000,
        processing_ns: 412_000,
        calibration_id: CalibrationId(7),
        pupil: Missing::Found(Pupil {
            ellipse: Ellipse {
                centre_px: [640.25, 511.75],
                semi_axes_px: [52.5, 50.0],
                angle_deg: 12.5,
            },
            centre_cov_px2: [0.0004, 0.0, 0.0004],
            undistorted_centre_px: [640.0, 512.0],
            boundary_px: vec![[600.5, 500.25], [680.0, 520.0]],
            confidence: 0.98,
        }),
        glints: vec![Glint {
            led: 1,
            centre_px: [650.5, 490.25],
            undistorted_centre_px: [650.0, 490.0],
            centre_cov_px2: [0.001, 0.0, 0.001],
            confidence: 0.9,
        }],
        glints_missing: Some(MissingReason::OneGlint),
        torsion: Missing::Missing(MissingReason::NoReference),
        reference_epoch: 0x1122_3344_5566_7788,
    }
}

pub fn motion() -> Motion {
    Motion {
        camera: CameraId::Right,
        stamp: stamp(),
        produced_ns: 1_700_000_000_124_300_000,
        calibration_id: CalibrationId(7),
        eye_state: EyeState::Closing,
        flags: MotionFlags(MotionFlags::BLINK | MotionFlags::LID_OCCLUSION),
        angular_speed_deg_s: 12.5,
        lid_aperture: 0.4,
        frames_dropped: 0,
        confidence: 0.95,
        watched_px: [384, 288, 512, 448],
    }
}

pub fn gaze() -> Gaze {
    Gaze {
        stamp: stamp(),
        produced_ns: 1_700_000_000_124_800_000,
        calibration_id: CalibrationId(7),
        plan_id: PlanId(9),
        source: GazeSource::Stereo,
        pose: Ok(EyePose {
            cornea_centre_mm: [1.0, -2.0, 400.0],
            pupil_centre_mm: [1.0, -2.0, 395.8],
            rotation_centre_mm: [1.0, -2.0, 405.7],
            optic_axis: [0.0, 0.0, -1.0],
            torsion_deg: 0.25,
            tumour_mm: [3.0, -1.0, 415.0],
            tumour_displacement_mm: Some(0.12),
            rotation_deg: Some(0.5),
            uncertainty: PoseUncertainty {
                cornea_centre_cov_mm2: [0.01, 0.0, 0.0, 0.01, 0.0, 0.04],
                optic_axis_sigma_deg: 0.05,
                torsion_sigma_deg: 0.1,
                tumour_displacement_sigma_mm: 0.02,
            },
            conditioning: Conditioning {
                m2_condition: 35.0,
                plane_angle_deg: 11.0,
                degenerate: false,
            },
        }),
        confidence: 0.97,
        reference_epoch: 0x1122_3344_5566_7788,
        optics_calibrated: false,
    }
}

pub fn gate() -> Gate {
    let mut reasons = ReasonSet::EMPTY;
    reasons.insert(Reason::Blink);
    reasons.insert(Reason::Settling);
    Gate {
        seq: 99,
        state: GateState::Inhibit,
        mode: ArbiterMode::ArmedInhibit,
        reasons,
        produced_ns: 1_700_000_000_125_000_000,
        valid_until_ns: 1_700_000_000_135_000_000,
        stamp: Some(stamp()),
        calibration_id: CalibrationId(7),
        plan_id: PlanId(9),
        motion: [
            Some(MotionHeld {
                frame_id: 41,
                produced_ns: 1_700_000_000_119_000_000,
                received_ns: 1_700_000_000_120_000_000,
            }),
            None,
        ],
    }
}

pub fn health() -> Health {
    Health {
        node: "detector-left".into(),
        produced_ns: 1_700_000_001_000_000_000,
        state: HealthState::Ok,
        rate_hz: 224.0,
        skipped_frames: 3,
        latency_p50_ns: 400_000,
        latency_max_ns: 1_200_000,
        detail: "tracking".into(),
    }
}

pub fn event() -> Event {
    Event {
        node: "arbiter".into(),
        produced_ns: 1_700_000_001_000_000_000,
        kind: EventKind::GateTransition {
            from: GateState::Enable,
            to: GateState::Inhibit,
            mode: ArbiterMode::ArmedInhibit,
            reasons: ReasonSet(1 << Reason::Saccade as u8),
        },
        text: "saccade".into(),
    }
}

pub fn command() -> OperatorCommand {
    OperatorCommand {
        operator: "therapist1".into(),
        command: Command::SetReference,
        issued_ns: 1_700_000_002_000_000_000,
    }
}

pub fn reference() -> ReferenceEpoch {
    ReferenceEpoch {
        epoch: 0x1122_3344_5566_7788,
        produced_ns: 1_700_000_002_000_000_000,
        operator: "therapist1".into(),
    }
}

pub fn preview() -> Preview {
    Preview {
        camera: CameraId::Left,
        stamp: stamp(),
        width_px: 2,
        height_px: 2,
        scale: 8,
        offset_px: [16, 8],
        encoding: PreviewEncoding::Mono8,
        data: vec![0, 64, 128, 255],
    }
}
