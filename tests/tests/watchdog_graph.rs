#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! The watchdog in the running graph: the demo's blink and saccade reach Zenoh as motion
//! events, and a camera that stops is reported stalled within two frame periods.

use std::time::Duration;

use tests::*;

/// "blinks 1/2, saccades 3/4" of a status line: (left, right) onsets of both.
fn onsets(line: &str) -> Option<([u64; 2], [u64; 2])> {
    let pair = |key: &str| -> Option<[u64; 2]> {
        let rest = &line[line.find(key)? + key.len()..];
        let (l, r) = rest.split_once('/')?;
        let r: String = r.chars().take_while(char::is_ascii_digit).collect();
        Some([l.trim().parse().ok()?, r.parse().ok()?])
    };
    Some((pair("blinks ")?, pair("saccades ")?))
}

fn read_summary(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn the_demos_blink_and_saccade_are_motion_events_on_zenoh() {
    let _one = one_graph_at_a_time();
    let room = unique_room("demo-motion");
    // The demo's own loop: the treatment scenario's first blink and its saccade.
    let file = demo_launch_file(&room, free_port(), |t| at_rate(t, FUNCTIONAL_FPS));
    let summary = scratch_dir(&room).join("summary.json");
    let mut launch = Launch::start(&file, &["--status", "--summary", summary.to_str().unwrap()]);
    // Pre-rendering 3 x 179 frames (the saccade's motion-blurred ones cost most) comes first.
    launch.wait_for(
        "a status line with blinks and saccades of both cameras",
        Duration::from_secs(180),
        |l| onsets(l).is_some_and(|(b, s)| b.iter().chain(&s).all(|n| *n > 0)),
    );
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status}\n{}", launch.seen.join("\n"));

    // The launcher's collector counted them from the `motion` topic, as any subscriber would.
    let s = read_summary(&summary);
    for camera in ["left", "right"] {
        let m = &s["motion"][camera];
        assert!(m["events"]["blink"].as_u64().unwrap() >= 1, "{camera}: {m}");
        assert!(
            m["events"]["saccade"].as_u64().unwrap() >= 1,
            "{camera}: {m}"
        );
        // A stall is reported only where frames were in fact missed: a camera loop held up
        // on a busy machine is a real stall, and the watchdog saw it as one.
        let count = |event: &str| m["events"].get(event).map_or(0, |n| n.as_u64().unwrap());
        assert!(
            count("camera_stalled") <= count("frames_dropped"),
            "{camera}: {m}"
        );
    }
    assert_nothing_left(&room);
}

fn stall_and_watch(side: &str) {
    let _one = one_graph_at_a_time();
    let room = unique_room(&format!("stall-{side}"));
    // The functional rate: at 224 fps beside two CPU hogs the graph's chain missed its
    // deadlines so often that the beam never came on (2026-12-24). The watchdog's limit is
    // two of the rate's periods whatever the rate.
    let file = sim_launch_file(&room, free_port(), |t| at_rate(t, FUNCTIONAL_FPS));
    let summary = scratch_dir(&room).join("summary.json");
    let mut launch = Launch::start(&file, &["--summary", summary.to_str().unwrap()]);
    let camera = launch.pid_of(&format!("camera-{side}"));
    // Both cameras' features through the solver to the arbiter: the chain streams. (Not the
    // beam on: a beam that a loaded machine's late samples keep off is no part of this test.)
    launch.wait_for("the arbiter's reference", Duration::from_secs(60), |l| {
        l.contains("arbiter: reference set from")
    });

    let mark = launch.mark();
    kill(camera, libc::SIGSTOP);
    // "camera left stalled: no frame for 9.1 ms since frame N (limit ...)"
    let stalled = format!("camera {side} stalled: no frame for ");
    let (line, _) = launch.wait_for_since(mark, "the stall", Duration::from_secs(10), |l| {
        l.contains(&stalled)
    });
    kill(camera, libc::SIGCONT);
    let again = format!("camera {side} streams again");
    launch.wait_for_since(mark, "frames again", Duration::from_secs(10), |l| {
        l.contains(&again)
    });
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status}\n{}", launch.seen.join("\n"));

    let silent_ms: f64 = line
        .split("no frame for ")
        .nth(1)
        .and_then(|rest| rest.split(" ms").next())
        .and_then(|ms| ms.parse().ok())
        .expect("the stall's duration");
    let period_ms = 1000.0 / f64::from(FUNCTIONAL_FPS);
    println!(
        "{side}: stall reported {silent_ms} ms after the last frame's publication (period {period_ms:.2} ms)"
    );
    // Not before two periods of silence (a false alarm), and as soon as the watchdog's
    // thread wakes after them.
    assert!(silent_ms >= 2.0 * period_ms, "{line}");
    assert!(silent_ms <= 3.0 * period_ms, "{line}");

    // The same report reached Zenoh: the launcher's collector saw the stall's onset. (The
    // other camera may have stalled too: on two loaded cores a camera can miss its triggers
    // for tens of ms, and the watchdog says so.)
    let s = read_summary(&summary);
    let reported: Vec<f64> = s["motion"][side]["stall_reported_after_ms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        reported.iter().any(|ms| (ms - silent_ms).abs() < 0.05),
        "{silent_ms} ms not among {reported:?}"
    );
    assert_nothing_left(&room);
}

#[test]
fn a_stalled_left_camera_is_reported_within_two_periods() {
    stall_and_watch("left");
}

#[test]
fn a_stalled_right_camera_is_reported_within_two_periods() {
    stall_and_watch("right");
}
