#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Pins the exact bytes of one instance of every message: a wire change must be deliberate
//! (bump `WIRE_VERSION` and update these pins together).

mod samples;

use messages::*;
use std::mem::{offset_of, size_of};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `EYEGATE_REPIN=1` rewrites the pins instead (after a deliberate change).
fn pin<M: Message + PartialEq + std::fmt::Debug>(message: M, expected_hex: &str) {
    let bytes = encode(&message);
    if std::env::var_os("EYEGATE_REPIN").is_some() {
        let file = format!(
            "{}/tests/pins/{}.hex",
            env!("CARGO_MANIFEST_DIR"),
            snake(M::NAME)
        );
        std::fs::write(&file, format!("{}\n", hex(&bytes))).unwrap();
        return;
    }
    assert_eq!(
        hex(&bytes),
        expected_hex,
        "{} changed on the wire; if deliberate, bump WIRE_VERSION and re-pin (EYEGATE_REPIN=1)",
        M::NAME
    );
    let back: M = decode(&bytes).unwrap();
    assert_eq!(back, message);
}

fn snake(name: &str) -> String {
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_lowercase());
    }
    // The operator's command is pinned as `command`.
    out.replace("operator_command", "command")
}

#[test]
fn wire_version_is_pinned() {
    assert_eq!(WIRE_VERSION, 6);
}

#[test]
fn camera_state_bytes() {
    pin(
        samples::camera_state(),
        include_str!("pins/camera_state.hex").trim(),
    );
}

#[test]
fn features_bytes() {
    pin(
        samples::features(),
        include_str!("pins/features.hex").trim(),
    );
}

#[test]
fn motion_bytes() {
    pin(samples::motion(), include_str!("pins/motion.hex").trim());
}

#[test]
fn gaze_bytes() {
    pin(samples::gaze(), include_str!("pins/gaze.hex").trim());
}

#[test]
fn gate_bytes() {
    pin(samples::gate(), include_str!("pins/gate.hex").trim());
}

#[test]
fn health_bytes() {
    pin(samples::health(), include_str!("pins/health.hex").trim());
}

#[test]
fn event_bytes() {
    pin(samples::event(), include_str!("pins/event.hex").trim());
}

#[test]
fn command_bytes() {
    pin(samples::command(), include_str!("pins/command.hex").trim());
}

#[test]
fn reference_bytes() {
    pin(
        samples::reference(),
        include_str!("pins/reference_epoch.hex").trim(),
    );
}

/// The sealed envelope's layout (signed.rs), with a fixed key and run: the signature is
/// deterministic (Ed25519), so the whole payload is pinned.
#[test]
fn sealed_envelope_bytes() {
    let signer = Signer::new(
        "therapist1",
        Room::new("room1").unwrap(),
        &SecretKey::from_bytes([7; 32]),
        0x0102_0304_0506_0708,
    );
    let sealed = signer.seal(
        "eyegate/room1/command",
        3,
        1_700_000_002_000_000_000,
        &encode(&samples::command()),
    );
    let file = format!("{}/tests/pins/sealed.hex", env!("CARGO_MANIFEST_DIR"));
    if std::env::var_os("EYEGATE_REPIN").is_some() {
        std::fs::write(&file, format!("{}\n", hex(&sealed))).unwrap();
        return;
    }
    assert_eq!(hex(&sealed), include_str!("pins/sealed.hex").trim());
}

#[test]
fn preview_bytes() {
    pin(samples::preview(), include_str!("pins/preview.hex").trim());
}

#[test]
fn frame_header_layout_is_pinned() {
    assert_eq!(size_of::<FrameHeader>(), 72);
    assert_eq!(offset_of!(FrameHeader, frame_id), 0);
    assert_eq!(offset_of!(FrameHeader, capture_ns), 8);
    assert_eq!(offset_of!(FrameHeader, published_ns), 16);
    assert_eq!(offset_of!(FrameHeader, calibration_id), 24);
    assert_eq!(offset_of!(FrameHeader, exposure_us), 32);
    assert_eq!(offset_of!(FrameHeader, gain_cdb), 36);
    assert_eq!(offset_of!(FrameHeader, width_px), 40);
    assert_eq!(offset_of!(FrameHeader, height_px), 44);
    assert_eq!(offset_of!(FrameHeader, stride_bytes), 48);
    assert_eq!(offset_of!(FrameHeader, pixel_format), 52);
    assert_eq!(offset_of!(FrameHeader, flags), 56);
    assert_eq!(offset_of!(FrameHeader, camera), 60);
    assert_eq!(offset_of!(FrameHeader, offset_x_px), 64);
    assert_eq!(offset_of!(FrameHeader, offset_y_px), 68);
}

#[test]
fn wrong_version_trailing_bytes_and_truncation_are_errors() {
    let mut bytes = encode(&samples::gate());
    bytes.push(0);
    assert!(matches!(
        decode::<Gate>(&bytes),
        Err(WireError::TrailingBytes { extra: 1, .. })
    ));
    bytes.pop();
    bytes[0] = 1;
    assert!(matches!(
        decode::<Gate>(&bytes),
        Err(WireError::WrongVersion { found: 1 })
    ));
    assert!(matches!(
        decode::<Gate>(&[1]),
        Err(WireError::Truncated { len: 1 })
    ));
    let truncated = &encode(&samples::gate())[..10];
    assert!(matches!(
        decode::<Gate>(truncated),
        Err(WireError::Malformed { .. })
    ));
}

#[test]
fn a_message_of_another_type_does_not_pass_for_a_gate() {
    // Types are not tagged on the wire, but the key expression binds one type per topic;
    // this only shows that garbage of the wrong shape is refused rather than misread.
    let bytes = encode(&samples::health());
    assert!(decode::<Gate>(&bytes).is_err());
}
