#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed step is a failed test.
//! A recording written, read back, cut short and damaged, in one process.

use std::path::{Path, PathBuf};

use messages::{CameraId, Health, HealthState, Names, Room, encode};
use recording::{
    Entry, FrameKind, FrameRecord, RecorderStats, Recording, RecordingWriter, Session,
    WriterOptions,
};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("eyegate-recording-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn health(n: i64) -> Vec<u8> {
    encode(&Health {
        node: "solver".into(),
        produced_ns: 1_000 + n,
        state: HealthState::Ok,
        rate_hz: 224.0,
        skipped_frames: 0,
        latency_p50_ns: 1,
        latency_max_ns: 2,
        detail: String::new(),
    })
}

/// Writes `messages` health messages and as many 64x48 crops, in small chunks.
fn write(path: &Path, messages: i64) -> Names {
    let names = Names::new(Room::new("room1").unwrap());
    let session = Session {
        software_version: "test".into(),
        started_ns: 5,
        calibration: Some(b"format = 1".to_vec()),
        plan: None,
        launch: Some(b"room = \"room1\"".to_vec()),
        extra: vec![],
    };
    let options = WriterOptions {
        chunk_bytes: 16 << 10,
        ..WriterOptions::default()
    };
    let mut writer = RecordingWriter::create(path, &names, &options, &session).unwrap();
    let key = names
        .health(&messages::NodeName::new("solver").unwrap())
        .key()
        .to_owned();
    for n in 0..messages {
        assert!(writer.write_bus(&key, &health(n), 2_000 + n).unwrap());
        let record = FrameRecord {
            camera: CameraId::Left,
            kind: FrameKind::Crop,
            frame_id: n as u64,
            capture_ns: 3_000 + n,
            published_ns: 3_500 + n,
            calibration_id: 7,
            exposure_us: 2000,
            gain_cdb: 0,
            flags: 0,
            frame_width_px: 1280,
            frame_height_px: 1024,
            offset_x_px: 0,
            offset_y_px: 0,
            window_px: [10, 20, 64, 48],
        };
        let pixels: Vec<u8> = (0..64 * 48)
            .map(|i| ((i as i64 * 7 + n) % 251) as u8)
            .collect();
        writer.write_frame(&record, &pixels, 4_000 + n).unwrap();
    }
    // Garbage on a bus key is kept, not lost.
    assert!(!writer.write_bus(&key, b"\x02\x00garbage", 9_999).unwrap());
    writer.finish(&RecorderStats::default()).unwrap();
    names
}

fn count(recording: &Recording) -> (u64, u64, u64, usize) {
    let (mut bus, mut images, mut undecodable, mut damage) = (0, 0, 0, 0);
    for entry in recording.entries() {
        match entry {
            Ok(Entry::Message { channel, data, .. }) => {
                if let Some(kind) = &channel.kind {
                    let wire = recording::layout::json_to_wire(kind, &data).unwrap();
                    let health: Health = messages::decode(&wire).unwrap();
                    assert_eq!(health.node, "solver");
                    bus += 1;
                } else if channel.topic.ends_with("/crop") {
                    let image = recording::image::Pixels::decode(&data).unwrap();
                    assert_eq!((image.width, image.height), (64, 48));
                    images += 1;
                } else if channel.topic.ends_with("/undecodable") {
                    undecodable += 1;
                }
            }
            Ok(_) => {}
            Err(_) => damage += 1,
        }
    }
    (bus, images, undecodable, damage)
}

#[test]
fn what_is_written_reads_back_whole() {
    let path = scratch("whole").join("a.mcap");
    write(&path, 300);
    let recording = Recording::open(&path).unwrap();
    assert_eq!(
        recording.session().get("room").map(String::as_str),
        Some("room1")
    );
    assert_eq!(count(&recording), (300, 300, 1, 0));
    let info = recording::info(&recording);
    assert!(info.finished);
    assert_eq!(info.attachments.len(), 2);
    assert_eq!(info.topics["eyegate/room1/health/solver"].messages, 300);
}

#[test]
fn a_cut_file_reads_up_to_its_last_whole_chunk_and_recovers() {
    let dir = scratch("cut");
    let path = dir.join("a.mcap");
    write(&path, 300);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let recording = Recording::open(&cut).unwrap();
    let (bus, images, _, damage) = count(&recording);
    assert!(bus > 50 && bus < 300, "{bus}");
    assert!(images > 50 && images < 300, "{images}");
    assert_eq!(damage, 1);
    let info = recording::info(&recording);
    assert!(!info.finished);
    let what = &info.damage[0].what;
    assert!(what.contains("truncated"), "{what}");
    assert!(info.damage[0].offset > 0 && info.damage[0].offset < bytes.len() as u64);

    let fixed = dir.join("fixed.mcap");
    let recovered = recording::recover(&recording, &fixed).unwrap();
    assert_eq!(recovered.messages, bus + images + count_headers(&recording));
    let again = Recording::open(&fixed).unwrap();
    let (bus2, images2, _, damage2) = count(&again);
    assert_eq!((bus2, images2, damage2), (bus, images, 0));
    assert!(recording::info(&again).finished);
    assert!(
        recording::recover(&again, &fixed).is_err(),
        "never over its own input"
    );
}

fn count_headers(recording: &Recording) -> u64 {
    recording
        .entries()
        .filter(|e| matches!(e, Ok(Entry::Message { channel, .. }) if channel.topic.ends_with("/header")))
        .count() as u64
}

#[test]
fn a_damaged_chunk_is_reported_with_its_offset_and_the_rest_still_reads() {
    let dir = scratch("damaged");
    let path = dir.join("a.mcap");
    write(&path, 300);
    let mut bytes = std::fs::read(&path).unwrap();
    let middle = bytes.len() / 2;
    for b in &mut bytes[middle..middle + 64] {
        *b ^= 0x5a;
    }
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let recording = Recording::open(&bad).unwrap();
    let (bus, images, _, damage) = count(&recording);
    assert!(damage >= 1);
    assert!(
        bus > 200 && images > 200,
        "the other chunks still read: {bus} {images}"
    );
    let info = recording::info(&recording);
    let first = &info.damage[0];
    assert!(
        first.offset as usize <= middle && first.offset > 0,
        "{first}"
    );
}

#[test]
fn other_files_and_other_wire_versions_are_refused() {
    let dir = scratch("refused");
    let text = dir.join("notes.mcap");
    std::fs::write(&text, "not a recording").unwrap();
    let error = Recording::open(&text).err().unwrap().to_string();
    assert!(error.contains("not an MCAP file"), "{error}");

    let path = dir.join("a.mcap");
    write(&path, 10);
    let mut bytes = std::fs::read(&path).unwrap();
    // The session metadata record is outside any chunk: patch its wire version's value.
    let key = b"wire_version";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len();
    let len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    assert_eq!(len, 1);
    bytes[at + 4] = b'9';
    let other = dir.join("other.mcap");
    std::fs::write(&other, &bytes).unwrap();
    let error = Recording::open(&other).err().unwrap().to_string();
    assert!(error.contains("wire version 9"), "{error}");
}
