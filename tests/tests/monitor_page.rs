#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed setup is a failure.
//! The monitor's page in a real browser: headless Chromium (Debian's package) driven by
//! playwright-core (`tests/browser/monitor.cjs`; `cargo xtask test` installs both) against a
//! monitor that runs apart from the graph, as on a control-room PC, and reaches the room only
//! through its Zenoh router.
//! Live: the gate, both cameras' images and the plots update; the page is read-only until an
//! operator signs in with the room's operator key, and every action is an event. A hung
//! arbiter turns the page to NO DATA on silence, a stopped graph within a second. Then the page reviews the recording
//! the graph made.

use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

use tests::browser::{Lines, node_modules};
use tests::{
    DEMO_LOOP, FUNCTIONAL_FPS, Launch, RoomKeys, at_rate, bin_dir, free_port, one_graph_at_a_time,
    recording_launch_file, scratch_dir, unique_room, workspace,
};

#[test]
fn the_page_shows_the_live_room_turns_to_no_data_and_reviews_the_recording() {
    let modules = node_modules();
    let _graph = one_graph_at_a_time();
    let room = unique_room("monitor");
    let port = free_port();
    let dir = scratch_dir(&room).join("recordings");
    // The demo's recorder (pupil crops, a whole frame a second): the review needs frames.
    let file = recording_launch_file(&room, port, Some(&dir), |text| {
        at_rate(text, FUNCTIONAL_FPS).replace(DEMO_LOOP, "loop_s = 0.3, loop_start_s = [13.5]")
    });
    let mut launch = Launch::start(&file, &[]);
    // Printed once the keys exist (generate_keys) and the router listens.
    launch.wait_for("the launcher's start", Duration::from_secs(30), |l| {
        l.starts_with(&format!("[eyegate] room {room}:"))
    });

    // The monitor on its own, as on another PC: the router's endpoint, the keys, a port.
    let keys = RoomKeys(scratch_dir(&room).join("keys"));
    // Port 0: the monitor binds a free port itself and prints it (a port picked here could be
    // taken meanwhile by one of the graph's connections).
    let mut monitor = Lines::spawn(
        Command::new(bin_dir().join("monitor"))
            .args(["--room", &room, "--connect"])
            .arg(format!("tcp/127.0.0.1:{port}"))
            .args(["--name", "monitor"])
            .args(keys.node_args("monitor"))
            // The launched router admits the file's users only: the monitor as itself.
            .arg("--bus-auth")
            .args(["--http", "127.0.0.1:0"])
            .arg("--recordings")
            .arg(&dir)
            // A signed-in operator runs a treatment session from the page.
            .arg("--session-launch")
            .arg(&file)
            .arg("--eyegate")
            .arg(bin_dir().join("eyegate")),
    );
    let line = monitor.wait_for("the monitor's address", Duration::from_secs(20), |l| {
        l.starts_with("monitor: http://")
    });
    // "monitor: http://127.0.0.1:PORT/ (room ...)"
    let url = line
        .trim_start_matches("monitor: ")
        .split_whitespace()
        .next()
        .unwrap()
        .to_owned();
    assert!(url.starts_with("http://127.0.0.1:"), "{line}");

    let key = std::fs::read_to_string(keys.0.join("operators/operator.key")).unwrap();
    let screenshot = scratch_dir(&room).join("monitor.png");
    let mut browser = Lines::spawn(
        Command::new("node")
            .arg(workspace().join("tests/browser/monitor.cjs"))
            .arg(&url)
            .arg(key.trim())
            .arg(&screenshot)
            .env("EYEGATE_NODE_MODULES", &modules),
    );

    // The script's own waits: 90 s for a first verdict, 30 s for the images, at most 20 s of
    // sampling.
    let live = browser.phase("live", Duration::from_secs(200));
    let (first, later) = (&live["first"], &live["later"]);
    // The page showed the live verdict; where it showed NO DATA meanwhile, it was for silence
    // (its newest verdict over 0.5 s old), never a lost connection or a departed arbiter.
    // The target is no NO DATA at all while the graph runs; beside two CPU hogs the graph's
    // real-time threads, the hogs and Chromium share two cores, and the page (its timers, its
    // socket) is starved for over 0.5 s at times: NO DATA is then the truth (2026-12-24:
    // idle, none; beside two hogs 1 of 30 samples in one run, 17 of 30 in another).
    let states = live["states"].as_array().unwrap();
    assert!(
        states.iter().any(|s| s == "enable" || s == "inhibit"),
        "the page never showed the live verdict: {live}"
    );
    for state in states {
        assert!(
            ["enable", "inhibit", "nodata"].contains(&state.as_str().unwrap()),
            "{live}"
        );
    }
    let no_data = live["noData"].as_array().unwrap();
    for why in no_data {
        assert!(
            why.as_str()
                .unwrap()
                .starts_with("no verdict from the arbiter for "),
            "the page showed NO DATA while the graph ran, not for silence: {live}"
        );
    }
    eprintln!(
        "the live page: NO DATA (silence) in {} of {} samples",
        no_data.len(),
        live["samples"]
    );
    assert!(
        live["distinctSeqs"].as_u64().unwrap() >= 10,
        "the gate did not update: {live}"
    );
    for camera in ["left", "right"] {
        assert!(
            later[camera].as_u64() > first[camera].as_u64(),
            "the {camera} image did not update: {live}"
        );
        let frame = format!("{camera}Frame");
        assert_ne!(later[&frame], first[&frame], "{live}");
    }
    for plot in ["displacementEnd", "rotationEnd"] {
        assert_ne!(
            later[plot], first[plot],
            "the {plot} plot did not move: {live}"
        );
    }
    assert!(
        later["displacementSamples"].as_u64().unwrap() > 20,
        "{live}"
    );
    assert!(later["healthRows"].as_u64().unwrap() >= 9, "{live}");

    // The script bounds its waits and actions itself (20 s an action) and names the step
    // that runs out; this bound is the backstop. Beside two CPU hogs the phase took over
    // 60 s with no step over its own bound.
    let operator = browser.phase("operator", Duration::from_secs(240));
    assert_eq!(
        operator["readOnly"]["controls"], 0,
        "controls without sign-in: {operator}"
    );
    assert_eq!(operator["readOnly"]["signIn"], true, "{operator}");
    assert_eq!(operator["readOnly"]["commandStatus"], 403, "{operator}");
    assert_eq!(
        operator["refused"]["controls"], 0,
        "a wrong key signed in: {operator}"
    );
    assert!(
        operator["refused"]["note"]
            .as_str()
            .unwrap()
            .contains("not the key of an operator"),
        "{operator}"
    );
    assert!(
        operator["signedIn"]["controls"].as_u64().unwrap() >= 4,
        "{operator}"
    );
    assert_eq!(
        operator["logged"], true,
        "the command is not in the event log: {operator}"
    );
    assert_eq!(
        operator["answered"], true,
        "no answer from the arbiter: {operator}"
    );
    assert_eq!(operator["signedOut"]["controls"], 0, "{operator}");
    assert_eq!(
        operator["readOnly"]["sessionStatus"], 403,
        "a session started without sign-in: {operator}"
    );
    assert_eq!(operator["readOnly"]["sessionShown"], false, "{operator}");

    // The fraction from the page: `eyegate session`'s steps, as the signed-in operator.
    let session = browser.phase("session", Duration::from_secs(240));
    let lines = session["lines"].as_str().unwrap();
    eprintln!("the page's session ({} ms):\n{lines}", session["sessionMs"]);
    assert_eq!(session["state"], "passed", "{session}");
    for step in tests::SESSION_STEPS {
        assert!(
            lines.lines().any(|l| l.starts_with(step)
                && [" PASSED ", " DONE ", " SKIPPED "]
                    .iter()
                    .any(|w| l.contains(w))),
            "no step {step:?} in the page's session: {session}"
        );
    }
    assert!(!lines.contains("FAILED"), "{session}");
    let questions = session["questions"].as_array().unwrap();
    assert!(
        questions
            .iter()
            .any(|q| q.as_str().unwrap().contains("take the reference"))
            && questions
                .iter()
                .any(|q| q.as_str().unwrap().starts_with("Arm the gate")),
        "the page did not ask the session's questions: {session}"
    );
    assert_eq!(
        session["closed"], true,
        "the session's signed close is not among the page's events: {session}"
    );
    assert_eq!(session["startedEvent"], true, "{session}");

    // A hung arbiter keeps its liveliness token: the page turns to NO DATA on silence alone
    // (STALE_MS, 500 ms, in app.js; the bound leaves room for a loaded browser), and back
    // when the verdicts come again.
    browser.phase("ready-for-hang", Duration::from_secs(10));
    let arbiter = launch.pid_of("arbiter");
    tests::kill(arbiter, libc::SIGSTOP);
    writeln!(browser.stdin(), "hang").unwrap();
    let hung = browser.phase("hung", Duration::from_secs(20));
    tests::kill(arbiter, libc::SIGCONT);
    writeln!(browser.stdin(), "resume").unwrap();
    let hung_ms = hung["noDataMs"]
        .as_u64()
        .unwrap_or_else(|| panic!("a hung arbiter never turned the page to NO DATA: {hung}"));
    eprintln!("the page showed NO DATA {hung_ms} ms after the arbiter hung");
    assert!(
        hung_ms < 3000,
        "NO DATA after {hung_ms} ms of silence: {hung}"
    );
    assert!(
        hung["shown"]["why"]
            .as_str()
            .unwrap()
            .contains("no verdict from the arbiter"),
        "{hung}"
    );
    let resumed = browser.phase("resumed", Duration::from_secs(30));
    assert!(
        resumed["resumedMs"].as_u64().is_some(),
        "the page stayed NO DATA after the arbiter resumed: {resumed}"
    );

    // A stopped graph: the arbiter's link closes, and the page says so at once.
    browser.phase("ready-for-stop", Duration::from_secs(10));
    launch.signal(libc::SIGTERM);
    writeln!(browser.stdin(), "stop").unwrap();
    let stopped = browser.phase("stopped", Duration::from_secs(20));
    let no_data_ms = stopped["noDataMs"]
        .as_u64()
        .unwrap_or_else(|| panic!("the page never showed NO DATA: {stopped}"));
    eprintln!("the page showed NO DATA {no_data_ms} ms after the graph was told to stop");
    assert!(
        no_data_ms < 1000,
        "NO DATA after {no_data_ms} ms: {stopped}"
    );
    assert_eq!(stopped["shown"]["title"], "NO DATA", "{stopped}");
    assert!(
        stopped["shown"]["why"]
            .as_str()
            .unwrap()
            .contains("has left the room"),
        "{stopped}"
    );
    let status = launch.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{}", launch.seen.join("\n"));

    let recordings: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".mcap"))
        .collect();
    assert_eq!(recordings.len(), 1, "{recordings:?}");
    writeln!(browser.stdin(), "{}", recordings[0]).unwrap();
    let review = browser.phase("review", Duration::from_secs(200));
    let reviewed = &review["reviewed"];
    assert!(
        reviewed["gate"]
            .as_str()
            .unwrap()
            .starts_with("RECORDED: BEAM"),
        "{review}"
    );
    assert!(reviewed["left"].as_u64().unwrap() >= 1, "{review}");
    assert!(reviewed["right"].as_u64().unwrap() >= 1, "{review}");
    assert!(reviewed["segments"].as_u64().unwrap() >= 1, "{review}");
    assert!(reviewed["samples"].as_u64().unwrap() > 0, "{review}");
    assert_eq!(
        review["errors"],
        serde_json::json!([]),
        "errors in the page: {review}"
    );
    let shot = std::fs::metadata(&screenshot).map(|m| m.len()).unwrap_or(0);
    assert!(shot > 10_000, "no screenshot at {}", screenshot.display());

    // The monitor stops cleanly on SIGTERM.
    tests::kill(monitor.child.id(), libc::SIGTERM);
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(status) = monitor.child.try_wait().unwrap() {
            break status;
        }
        assert!(
            Instant::now() < deadline,
            "the monitor did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "monitor: {status}");
}
