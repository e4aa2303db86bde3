#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed step is a failed test.
//! The recorder in a running sim graph: what it writes reads back with the project's reader
//! and with the standard `mcap` package, a killed recorder's file recovers, and re-processing
//! a recording through today's nodes gives no difference, twice the same.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use recording::Recording;
use tests::{
    DEMO_LOOP, FUNCTIONAL_FPS, Launch, at_rate, eyegate, free_port, one_graph_at_a_time,
    recording_launch_file, scratch_dir, text, unique_room,
};

/// A short loop of steady fixation (pre-rendering the demo's loop takes too long for a test).
fn short_loop(text: String) -> String {
    at_rate(text, FUNCTIONAL_FPS).replace(DEMO_LOOP, "loop_s = 0.3, loop_start_s = [13.5]")
}

/// The demo's recorder crops the pupil alone.
const PUPIL_ALONE: &str = ", crop_px = \"pupil\", crop_without_watchdog = true";

/// The recorder's default crops instead: each holds the watchdog's window too.
fn holding_the_watchdog(text: String) -> String {
    assert!(
        text.contains(PUPIL_ALONE),
        "launch/sim.toml changed its recorder"
    );
    text.replace(PUPIL_ALONE, "")
}

fn recordings_in(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    files.retain(|p| p.extension().is_some_and(|e| e == "mcap"));
    files.sort();
    files
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The standard `mcap` reader (PyPI) on a file: `cargo xtask test` installs it and names its
/// folder in EYEGATE_PYTHONPATH.
fn python_read(file: &Path) -> serde_json::Value {
    let script = tests::workspace().join("tests/python/read_mcap.py");
    let mut command = Command::new("python3");
    command.arg(&script).arg(file);
    if let Ok(path) = std::env::var("EYEGATE_PYTHONPATH") {
        command.env("PYTHONPATH", path);
    }
    let output = command.output().expect("python3");
    assert!(
        output.status.success(),
        "the mcap package could not read {} (run through `cargo xtask test`, which installs \
         it):\n{}",
        file.display(),
        text(&output)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

/// Per camera, for the frames the detector did not answer: the frames it had skipped by its
/// last health report (a detector that cannot keep up processes every 2^k-th frame, and one
/// a frame behind takes the newest), and the crops recorded after that report.
fn unanswered_frames(recording: &Recording, room: &str, camera: &str) -> (u64, u64) {
    let health = format!("eyegate/{room}/health/detector-{camera}");
    let crop = format!("eyegate/{room}/frames/{camera}/crop");
    let mut last: Option<(i64, u64)> = None;
    let mut crops = Vec::new();
    for entry in recording.entries() {
        let Ok(recording::Entry::Message {
            channel,
            log_ns,
            data,
            ..
        }) = entry
        else {
            continue;
        };
        if channel.topic == health {
            let report: serde_json::Value = serde_json::from_slice(&data).unwrap();
            last = Some((
                report["produced_ns"].as_i64().unwrap(),
                report["skipped_frames"].as_u64().unwrap(),
            ));
        } else if channel.topic == crop {
            crops.push(log_ns);
        }
    }
    let (reported_at, skipped) = last.unwrap_or((i64::MIN, 0));
    let after = crops.iter().filter(|&&t| t > reported_at).count() as u64;
    (skipped, after)
}

/// The beam interface's switches in a recording's events.
fn beam_switches(recording: &Recording, room: &str) -> u64 {
    let events = format!("eyegate/{room}/events");
    recording
        .entries()
        .filter_map(Result::ok)
        .filter(|entry| match entry {
            recording::Entry::Message { channel, data, .. } if channel.topic == events => {
                let event: serde_json::Value = serde_json::from_slice(data).unwrap();
                event["kind"].get("BeamTransition").is_some()
            }
            _ => false,
        })
        .count() as u64
}

fn topic_count(info: &recording::Info, topic: &str) -> u64 {
    info.topics.get(topic).map_or(0, |t| t.messages)
}

/// A thread spinning on one core until dropped.
struct Hog {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Hog {
    fn start() -> Hog {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let spinning = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut x = 0u64;
            while !spinning.load(std::sync::atomic::Ordering::Relaxed) {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        });
        Hog {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Hog {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Re-processes `file` and returns the report and the re-made results.
fn reprocess(file: &Path, outputs: &Path) -> (String, Vec<u8>) {
    let output = eyegate(&[
        "recording",
        "reprocess",
        file.to_str().unwrap(),
        "--outputs",
        outputs.to_str().unwrap(),
    ]);
    let report = text(&output);
    assert!(
        output.status.success(),
        "re-processing found differences:\n{report}"
    );
    assert!(
        report.contains("no differences beyond tolerance"),
        "{report}"
    );
    (report, std::fs::read(outputs).unwrap())
}

/// What headless Chromium shows of a report (tests/browser/report.cjs).
fn report_shown(page: &Path) -> serde_json::Value {
    let mut browser = tests::browser::Lines::spawn(
        std::process::Command::new("node")
            .arg(tests::workspace().join("tests/browser/report.cjs"))
            .arg(page)
            .env("EYEGATE_NODE_MODULES", tests::browser::node_modules()),
    );
    browser.phase("shown", Duration::from_secs(60))
}

/// An attachment's bytes.
fn attachment(recording: &Recording, name: &str) -> Vec<u8> {
    recording
        .entries()
        .flatten()
        .find_map(|e| match e {
            recording::Entry::Attachment { name: n, data, .. } if n == name => Some(data.to_vec()),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no attachment {name}"))
}

#[test]
fn a_sim_run_is_recorded_read_back_and_reprocessed_without_differences() {
    let _graph = one_graph_at_a_time();
    let room = unique_room("record");
    let dir = scratch_dir(&room).join("recordings");
    let file = recording_launch_file(&room, free_port(), Some(&dir), |text| {
        holding_the_watchdog(short_loop(text))
    });
    let mut launch = Launch::start(&file, &[]);
    // 3 s of both cameras at 112 fps once the arbiter has its reference (an event), which
    // it takes from the first 50 steady samples after the loops are pre-rendered.
    let reference_set = |l: &str| l.contains("arbiter: reference set from");
    let status = launch.stream_until(
        Some(("the arbiter's reference", &reference_set)),
        Duration::from_secs(3),
    );
    assert!(status.success(), "{}", launch.seen.join("\n"));
    // What the recorder said of its frames (its drops, and why), shown with a failure.
    for line in launch
        .seen
        .iter()
        .filter(|l| l.contains("recorder: closed"))
    {
        eprintln!("{line}");
    }
    let files = recordings_in(&dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let path = &files[0];

    // The project's reader and `eyegate recording info`.
    let recording = Recording::open(path).unwrap();
    let info = recording::info(&recording);
    assert!(info.finished && info.damage.is_empty(), "{:?}", info.damage);
    let key = |topic: &str| format!("eyegate/{room}/{topic}");
    for camera in ["left", "right"] {
        let crops = topic_count(&info, &key(&format!("frames/{camera}/crop")));
        assert!(crops >= 200, "{camera}: {crops} crops");
        assert!(topic_count(&info, &key(&format!("frames/{camera}/full"))) >= 2);
        // Every frame is answered by features, or was skipped by its detector (counted in its
        // health), or came after the detector's last report: under load the detectors shed
        // frames by design, and the recording must still hold every answer they gave.
        let features = topic_count(&info, &key(&format!("features/{camera}")));
        let (skipped, after) = unanswered_frames(&recording, &room, camera);
        assert!(
            features + skipped + after + 5 >= crops,
            "{camera}: {features} features, {skipped} skipped, {after} after the last health, {crops} crops"
        );
    }
    assert!(topic_count(&info, &key("gaze")) >= 200);
    assert!(topic_count(&info, &key("gate")) >= 200);
    assert!(topic_count(&info, &key("events")) >= 1);
    let stats = info.stats.clone().expect("the recorder's counts");
    assert_eq!(stats.results_dropped, 0);
    let names: Vec<&str> = info.attachments.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["calibration.toml", "plan.toml", "launch.toml"]);
    let shown = eyegate(&["recording", "info", path.to_str().unwrap()]);
    let shown_text = text(&shown);
    assert!(shown.status.success(), "{shown_text}");
    for needle in [
        "closed cleanly",
        "foxglove.CompressedImage",
        "eyegate.Gaze",
        "results 0",
        "launch.toml",
    ] {
        assert!(shown_text.contains(needle), "{needle}:\n{shown_text}");
    }

    // The standard reader decodes the same messages: JSON by its schema, frames as
    // foxglove.CompressedImage holding PNGs that a decoder written from the PNG
    // specification makes into the very pixels ours does.
    let python = python_read(path);
    for (topic, t) in &info.topics {
        assert_eq!(python["counts"][topic], t.messages, "{topic}");
    }
    assert_eq!(
        python["schemas"][key("frames/left/crop")],
        "foxglove.CompressedImage"
    );
    assert_eq!(python["image"]["encoding"], "png");
    let first_crop = python["image"]["topic"].as_str().unwrap();
    let ours = recording
        .entries()
        .flatten()
        .find_map(|entry| match entry {
            recording::Entry::Message { channel, data, .. } if channel.topic == first_crop => Some(
                recording::image::Pixels::decode(&data)
                    .unwrap()
                    .data
                    .into_owned(),
            ),
            _ => None,
        })
        .unwrap();
    assert_eq!(
        python["image"]["sha256"].as_str().unwrap(),
        sha256_hex(&ours),
        "{first_crop}: the standard decoder's pixels differ from ours"
    );
    let (w, h) = (
        python["image"]["width"].as_u64().unwrap(),
        python["image"]["height"].as_u64().unwrap(),
    );
    // 512x448 around the pupil, grown to hold the watchdog's window.
    assert!(w >= 512 && h >= 448, "{w}x{h}");
    assert_eq!(python["image"]["bytes"], w * h);
    assert_eq!(python["metadata"]["eyegate.session"]["room"], room.as_str());

    // The calibration check reads a recording's whole frames.
    let rig = tests::workspace().join("launch/rig/default.calibration.toml");
    let checked = eyegate(&[
        "calibrate",
        "check",
        "--calibration",
        rig.to_str().unwrap(),
        "--recording",
        path.to_str().unwrap(),
    ]);
    let checked_text = text(&checked);
    assert!(checked.status.success(), "{checked_text}");
    assert!(checked_text.contains("FITS"), "{checked_text}");

    // The path's latency by stage, from the recorded stamps: every features message is a
    // sample of its camera's stage, every beam switch one of the last stage or counted apart.
    let scratch = scratch_dir(&room);
    let svg = scratch.join("latency.svg");
    let measured = eyegate(&[
        "recording",
        "latency",
        path.to_str().unwrap(),
        "--json",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(measured.status.success(), "{}", text(&measured));
    let latency: serde_json::Value = serde_json::from_slice(&measured.stdout).unwrap();
    for camera in ["left", "right"] {
        assert_eq!(
            latency["frame_to_features"][camera]["samples"],
            topic_count(&info, &key(&format!("features/{camera}"))),
            "{latency}"
        );
    }
    for stage in ["features_to_gaze", "gaze_to_gate", "frame_to_gate"] {
        assert!(
            latency[stage]["samples"].as_u64().unwrap() >= 100,
            "{latency}"
        );
    }
    let switches = beam_switches(&recording, &room);
    assert_eq!(
        latency["gate_to_beam"]["samples"].as_u64().unwrap()
            + latency["beam_switches_without_gate"].as_u64().unwrap(),
        switches,
        "{latency}"
    );
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(
        picture.starts_with("<svg") && picture.contains("p99.9"),
        "{picture}"
    );
    let table = eyegate(&["recording", "latency", path.to_str().unwrap()]);
    let table_text = text(&table);
    assert!(table.status.success(), "{table_text}");
    for row in [
        "frame -> features (left)",
        "frame -> features (right)",
        "features -> gaze",
        "gaze -> gate",
        "gate -> beam interface",
        "frame -> gate (whole path)",
    ] {
        assert!(table_text.contains(row), "{row}:\n{table_text}");
    }

    // The fraction's report from the recording alone, opened in headless Chromium.
    let page_path = scratch.join("report.html");
    let made = eyegate(&[
        "report",
        path.to_str().unwrap(),
        "-o",
        page_path.to_str().unwrap(),
    ]);
    assert!(made.status.success(), "{}", text(&made));
    let shown = report_shown(&page_path);
    assert_eq!(
        shown["sections"],
        serde_json::json!([
            "setup",
            "qa",
            "reference",
            "beam",
            "motion",
            "breaches",
            "latency",
            "faults",
            "operators",
            "files"
        ]),
        "{shown}"
    );
    assert_eq!(shown["errors"], serde_json::json!([]), "{shown}");
    // Two time plots and the latency histogram.
    assert_eq!(shown["plots"], 3, "{shown}");
    let page_text = shown["text"].as_str().unwrap();
    assert!(
        shown["beamOn"]
            .as_str()
            .unwrap()
            .starts_with("Beam enabled"),
        "{shown}"
    );
    assert!(
        page_text.contains(&sha256_hex(&std::fs::read(path).unwrap())),
        "{page_text}"
    );
    assert!(page_text.contains("closed cleanly"), "{page_text}");
    // The reference the arbiter took, and the plan's and calibration's ids as attached.
    assert!(page_text.contains("tumour (mm, world)"), "{page_text}");
    let plan = calibration::plan::Plan::parse(
        &String::from_utf8(attachment(&recording, "plan.toml")).unwrap(),
        "plan.toml",
    )
    .unwrap();
    assert!(
        page_text.contains(&format!("id {}", plan.id())),
        "{page_text}"
    );
    assert!(
        page_text.contains("frame -> gate (whole path)"),
        "{page_text}"
    );

    // Re-processing through today's nodes: no difference, and the same outputs twice.
    let (report, first) = reprocess(path, &scratch.join("outputs-1.jsonl"));
    // Its speed, for the log (BENCHMARKS.md has the figures; no test asserts a time).
    // and what it compared, with the frames the recording lacks (none when the recorder lost
    // none).
    for line in report
        .lines()
        .filter(|l| l.starts_with("re-processed") || l.contains("recorded "))
    {
        eprintln!("{line}");
    }
    for topic in [
        "features/left",
        "features/right",
        "motion/left",
        "gaze",
        "gate",
    ] {
        assert!(report.contains(topic), "{topic}:\n{report}");
    }
    // Again with a CPU hog beside it: the re-processing runs on the recorded times, so a
    // busy machine changes nothing.
    let hog = Hog::start();
    let (_, second) = reprocess(path, &scratch.join("outputs-2.jsonl"));
    drop(hog);
    assert!(!first.is_empty());
    assert!(first == second, "two re-processings of one file differ");

    // Bad input: a cut file says where it ends and plays what it holds; another wire version
    // is refused.
    let bytes = std::fs::read(path).unwrap();
    let cut = scratch.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let shown = eyegate(&["recording", "info", cut.to_str().unwrap()]);
    let shown_text = text(&shown);
    assert_eq!(shown.status.code(), Some(1), "{shown_text}");
    assert!(shown_text.contains("NOT closed cleanly"), "{shown_text}");
    assert!(
        shown_text.contains("offset ") && shown_text.contains("truncated"),
        "{shown_text}"
    );
    // A cut file's report says it is damaged and still shows what it holds.
    let cut_page = scratch.join("cut.html");
    let made = eyegate(&[
        "report",
        cut.to_str().unwrap(),
        "-o",
        cut_page.to_str().unwrap(),
    ]);
    assert_eq!(made.status.code(), Some(1), "{}", text(&made));
    let shown = report_shown(&cut_page);
    assert_eq!(shown["damaged"], true, "{shown}");
    assert!(
        shown["text"].as_str().unwrap().contains("truncated"),
        "{shown}"
    );
    assert_eq!(shown["plots"], 3, "{shown}");
    // A cut file's latency is of what it holds, and says it is damaged.
    let measured = eyegate(&["recording", "latency", cut.to_str().unwrap(), "--json"]);
    assert_eq!(measured.status.code(), Some(1), "{}", text(&measured));
    let latency: serde_json::Value = serde_json::from_slice(&measured.stdout).unwrap();
    assert!(
        latency["frame_to_gate"]["samples"].as_u64().unwrap() > 0,
        "{latency}"
    );
    assert!(text(&measured).contains("offset "), "{}", text(&measured));
    let empty_port = free_port().to_string();
    let played = eyegate(&[
        "recording",
        "play",
        cut.to_str().unwrap(),
        "--speed",
        "50",
        "--room",
        &unique_room("play"),
        "--connect",
        &format!("tcp/127.0.0.1:{empty_port}"),
    ]);
    let played_text = text(&played);
    assert_eq!(played.status.code(), Some(1), "{played_text}");
    assert!(played_text.contains("offset "), "{played_text}");
    let messages: u64 = played_text
        .split("played ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(messages > 100, "what is valid still plays:\n{played_text}");

    let mut other = bytes.clone();
    let needle = b"wire_version";
    let at = other
        .windows(needle.len())
        .position(|w| w == needle)
        .unwrap()
        + needle.len()
        + 4;
    other[at] = b'1';
    let old = scratch.join("old-wire.mcap");
    std::fs::write(&old, &other).unwrap();
    let refused = eyegate(&["recording", "reprocess", old.to_str().unwrap()]);
    let refused_text = text(&refused);
    assert_eq!(refused.status.code(), Some(2), "{refused_text}");
    assert!(refused_text.contains("wire version 1"), "{refused_text}");
    let _ = std::fs::remove_dir_all(&scratch);
}

#[test]
fn a_rotating_recorder_killed_mid_file_leaves_files_that_recover_and_reprocess() {
    let _graph = one_graph_at_a_time();
    let room = unique_room("killed");
    let dir = scratch_dir(&room).join("recordings");
    let file = recording_launch_file(&room, free_port(), Some(&dir), |text| {
        // The recorder is last: never restart it, so its file stays as the kill left it; and
        // a new file every 60 MB of payload (about half a second of frames).
        let mut text =
            short_loop(text).replace("args = { dir = ", "args = { rotate_mb = 60, dir = ");
        let last = text.rfind("restart = \"on-failure\"").unwrap();
        text.replace_range(
            last..last + "restart = \"on-failure\"".len(),
            "restart = \"never\"",
        );
        text
    });
    let mut launch = Launch::start(&file, &[]);
    let recorder = launch.pid_of("recorder");
    // Two closed files and a third with chunks in it before the kill.
    let deadline = Instant::now() + Duration::from_secs(60);
    let third_written = || {
        recordings_in(&dir)
            .get(2)
            .and_then(|p| std::fs::metadata(p).ok())
            .is_some_and(|m| m.len() > 16 << 20)
    };
    while !third_written() {
        assert!(
            Instant::now() < deadline,
            "the recorder made {:?}\n{}",
            recordings_in(&dir),
            launch.seen.join("\n")
        );
        launch.drain();
        std::thread::sleep(Duration::from_millis(50));
    }
    let killed_ns = nodekit::realtime_ns();
    tests::kill(recorder, libc::SIGKILL);
    launch.wait_for("the recorder's death", Duration::from_secs(10), |l| {
        l.contains("recorder") && (l.contains("signal") || l.contains("killed"))
    });
    launch.signal(libc::SIGTERM);
    launch.wait_exit(Duration::from_secs(30));

    let files = recordings_in(&dir);
    assert!(files.len() >= 3, "{files:?}");
    // The kill may also land between opening a new file and closing the old one: then two
    // files are open.
    let (closed, open): (Vec<&PathBuf>, Vec<&PathBuf>) = files
        .iter()
        .partition(|f| recording::info(&Recording::open(f).unwrap()).finished);
    assert!(
        closed.len() >= 2 && (1..=2).contains(&open.len()),
        "{files:?}"
    );
    assert_eq!(closed[0], &files[0]);
    for file in &closed {
        let shown = eyegate(&["recording", "info", file.to_str().unwrap()]);
        assert!(shown.status.success(), "{}", text(&shown));
        let info = recording::info(&Recording::open(file).unwrap());
        assert_eq!(info.attachments.len(), 3, "every file is whole by itself");
    }
    let killed = open
        .iter()
        .max_by_key(|f| recording::info(&Recording::open(f).unwrap()).messages())
        .unwrap();
    let shown = eyegate(&["recording", "info", killed.to_str().unwrap()]);
    let shown_text = text(&shown);
    assert_eq!(shown.status.code(), Some(1), "{shown_text}");
    assert!(shown_text.contains("NOT closed cleanly"), "{shown_text}");
    let readable = recording::info(&Recording::open(killed).unwrap());
    assert!(!readable.finished);
    assert!(readable.messages() > 100, "{}", readable.messages());
    // What the kill lost: the time from the newest message the file kept to the kill. The
    // writer closes a chunk every 4 MB and at least every second (--flush-ms), and each
    // closed chunk is the kernel's at once: at most the last second (design §8).
    let newest_ns = Recording::open(killed)
        .unwrap()
        .entries()
        .filter_map(|e| match e {
            Ok(recording::Entry::Message { log_ns, .. }) => Some(log_ns),
            _ => None,
        })
        .max()
        .unwrap();
    let lost_ms = (killed_ns - newest_ns) as f64 / 1e6;
    eprintln!("the SIGKILL lost the last {lost_ms:.1} ms of the recording");
    assert!(
        lost_ms <= 1000.0,
        "the kill lost {lost_ms:.1} ms of the recording, more than the last second"
    );

    let fixed = scratch_dir(&room).join("recovered.mcap");
    let recovered = eyegate(&[
        "recording",
        "recover",
        killed.to_str().unwrap(),
        "-o",
        fixed.to_str().unwrap(),
    ]);
    assert!(recovered.status.success(), "{}", text(&recovered));
    let shown = eyegate(&["recording", "info", fixed.to_str().unwrap()]);
    assert!(shown.status.success(), "{}", text(&shown));
    let again = recording::info(&Recording::open(&fixed).unwrap());
    assert!(again.finished && again.damage.is_empty());
    assert_eq!(again.messages(), readable.messages());
    assert_eq!(again.attachments.len(), 3);
    let python = python_read(&fixed);
    let total: u64 = python["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total, readable.messages());

    // The demo's crops are the pupil's, squares sized from it (the rig's: 288 or 320 px; 128
    // before the detector's first pupil).
    let (w, h) = (&python["image"]["width"], &python["image"]["height"]);
    assert_eq!(w, h, "{}", python["image"]);
    assert!(
        (128..=352).contains(&w.as_u64().unwrap()),
        "{}",
        python["image"]
    );

    // The first file holds the graph's start: re-processed, it differs in nothing it can
    // compare, and says what it cannot (the crops leave out the watchdog's window).
    let (report, _) = reprocess(closed[0], &scratch_dir(&room).join("outputs.jsonl"));
    assert!(
        report.contains("motion/left, motion/right, gate not compared"),
        "{report}"
    );
    let _ = std::fs::remove_dir_all(scratch_dir(&room));
}

#[test]
fn a_recorder_with_retention_keeps_its_folder_within_the_bound_and_records_each_deletion() {
    let _graph = one_graph_at_a_time();
    let room = unique_room("retain");
    let dir = scratch_dir(&room).join("recordings");
    // A new file every 20 MiB (the recorder rotates at its flush, every 250 ms here: about a
    // quarter second of frames), the room's files within 60 MB.
    let (rotate_mb, keep_gb) = (20u64, 0.06);
    let file = recording_launch_file(&room, free_port(), Some(&dir), |text| {
        assert!(
            text.contains("keep_gb = 20,"),
            "launch/sim.toml changed its recorder"
        );
        short_loop(text)
            .replace("keep_gb = 20,", &format!("keep_gb = {keep_gb},"))
            .replace(
                "args = { dir = ",
                &format!("args = {{ rotate_mb = {rotate_mb}, flush_ms = 250, dir = "),
            )
    });
    // A person's file in the folder is not the recorder's to delete.
    std::fs::create_dir_all(&dir).unwrap();
    let theirs = dir.join(format!("{room}-notes.mcap"));
    std::fs::write(&theirs, vec![0u8; 1 << 20]).unwrap();
    let folder_bytes = || -> u64 {
        recordings_in(&dir)
            .iter()
            .filter(|p| **p != theirs)
            .filter_map(|p| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum()
    };
    let mut launch = Launch::start(&file, &[]);
    let deleted = |l: &str| l.contains("recorder: retention deleted");
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut largest = 0u64;
    while launch.seen.iter().filter(|l| deleted(l)).count() < 4 {
        assert!(
            Instant::now() < deadline && launch.child.try_wait().unwrap().is_none(),
            "fewer than 4 deletions within 120 s, or the launcher stopped:\n{}",
            launch.seen.join("\n")
        );
        largest = largest.max(folder_bytes());
        launch.drain();
        std::thread::sleep(Duration::from_millis(20));
    }
    launch.signal(libc::SIGINT);
    let status = launch.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{}", launch.seen.join("\n"));
    // The bound holds at every rotation (closed files within it); between two, the open file
    // grows to a rotation's size and past it by up to one flush period of frames.
    let bound = (keep_gb * 1e9) as u64 + 2 * (rotate_mb << 20);
    assert!(
        largest <= bound,
        "the folder reached {largest} bytes, bound {bound}"
    );
    assert!(
        theirs.is_file(),
        "a file that is not the recorder's was deleted"
    );
    // Each deletion is written into the file open at the time: the last file holds the one
    // made when it was opened, and names files that are gone.
    let files: Vec<PathBuf> = recordings_in(&dir)
        .into_iter()
        .filter(|p| *p != theirs)
        .collect();
    let last = files.last().unwrap();
    let recording = Recording::open(last).unwrap();
    let topic = format!("eyegate/{room}/recorder/retention");
    let deletions: Vec<serde_json::Value> = recording
        .entries()
        .filter_map(Result::ok)
        .filter_map(|entry| match entry {
            recording::Entry::Message { channel, data, .. } if channel.topic == topic => {
                Some(serde_json::from_slice(&data).unwrap())
            }
            _ => None,
        })
        .collect();
    assert!(!deletions.is_empty(), "no deletion recorded in {last:?}");
    for d in &deletions {
        let name = d["file"].as_str().unwrap();
        assert!(name.starts_with(&format!("{room}-")), "{d}");
        assert!(!dir.join(name).exists(), "{name} was recorded as deleted");
        assert!(d["bytes"].as_u64().unwrap() > 0, "{d}");
        assert!(d["why"].as_str().unwrap().contains("over 0.06 GB"), "{d}");
    }
    let _ = std::fs::remove_dir_all(scratch_dir(&room));
}
