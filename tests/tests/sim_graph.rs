#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! `launch/sim.toml` end to end: frames from both cameras reach the gate, the summary says so,
//! and the launcher leaves no process or shared memory behind.

use std::time::Duration;

use tests::*;

#[test]
fn frames_from_both_cameras_reach_the_gate() {
    let _one = one_graph_at_a_time();
    let room = unique_room("sim");
    let file = sim_launch_file(&room, free_port(), |t| at_rate(t, FUNCTIONAL_FPS));
    let summary = scratch_dir(&room).join("summary.json");
    let mut launch = Launch::start(&file, &["--summary", summary.to_str().unwrap()]);
    // 5 s from the first switch on (the reference and the settle first, longer on a busy
    // machine, never shorter): a fixed run from the cameras' start left too little of them.
    let beam_on = |l: &str| l.contains("BEAM ON");
    let status = launch.stream_until(Some(("beam on", &beam_on)), Duration::from_secs(5));
    assert!(
        status.success(),
        "eyegate failed: {status}\n{}",
        launch.seen.join("\n")
    );

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    for camera in ["left", "right"] {
        let c = &s["cameras"][camera];
        // At least 5 s at 112 fps.
        assert!(
            c["frames_published"].as_u64().unwrap() > 500,
            "{camera}: {c}"
        );
        assert!(
            c["features_with_pupil"].as_u64().unwrap() > 500,
            "{camera}: {c}"
        );
    }
    let gate_samples = s["gate_samples"].as_u64().unwrap();
    assert!(gate_samples > 500, "{s}");
    // Gates issued on gaze samples carry the frame they derive from: frames reached the gate,
    // and every stage of the path on the way was measured.
    let latency = &s["latency"];
    for stage in [
        &latency["frame_to_features"]["left"],
        &latency["frame_to_features"]["right"],
        &latency["features_to_gaze"],
        &latency["gaze_to_gate"],
        &latency["frame_to_gate"],
    ] {
        assert!(stage["samples"].as_u64().unwrap() > 500, "{latency}");
        let ms = |k: &str| stage[k].as_f64().unwrap();
        assert!(
            0.0 < ms("p50_ms")
                && ms("p50_ms") <= ms("p99_ms")
                && ms("p99_ms") <= ms("p999_ms")
                && ms("p999_ms") <= ms("max_ms"),
            "{stage}"
        );
    }
    assert!(
        s["enable_samples"].as_u64().unwrap() > 0,
        "the demo gate never enabled: {s}"
    );
    // The beam interface switched on an ENABLE: the last stage was measured too.
    assert!(
        s["latency"]["gate_to_beam"]["samples"].as_u64().unwrap() >= 1,
        "{s}"
    );
    assert!(s["node_exits"].as_array().unwrap().is_empty(), "{s}");
    // Gaze samples from both cameras reached Zenoh with their uncertainty filled in.
    let gaze = &s["gaze"];
    assert!(gaze["solved"].as_u64().unwrap() > 500, "{gaze}");
    for sigma in [
        "optic_axis_sigma_deg_p50",
        "tumour_displacement_sigma_mm_p50",
    ] {
        let value = gaze[sigma].as_f64().unwrap();
        assert!(value > 0.0 && value < 0.5, "{sigma}: {gaze}");
    }

    assert_nothing_left(&room);
}

#[test]
fn sigterm_stops_the_graph_cleanly() {
    let _one = one_graph_at_a_time();
    let room = unique_room("term");
    let file = sim_launch_file(&room, free_port(), |t| at_rate(t, FUNCTIONAL_FPS));
    let mut launch = Launch::start(&file, &[]);
    launch.wait_for("beam on", Duration::from_secs(30), |l| {
        l.contains("BEAM ON")
    });
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(20));
    assert!(status.success(), "{status}\n{}", launch.seen.join("\n"));
    assert!(launch.seen.iter().any(|l| l.contains("stopping (signal)")));
    assert_nothing_left(&room);
}

#[test]
fn an_area_of_interest_streams_at_1000_fps() {
    let _one = one_graph_at_a_time();
    let room = unique_room("aoi");
    let aoi = "aoi = \"640x480+320+272\"";
    let file = sim_launch_file(&room, free_port(), |t| {
        // 0.1 s of loop at 1000 fps: 100 frames to pre-render.
        t.replace("fps = 224,", &format!("fps = 1000, {aoi},"))
            .replace("loop_s = 0.3", "loop_s = 0.1")
            .replace(
                "args = { camera = \"left\" }",
                &format!("args = {{ camera = \"left\", {aoi} }}"),
            )
            .replace(
                "args = { camera = \"right\" }",
                &format!("args = {{ camera = \"right\", {aoi} }}"),
            )
            .replace(
                "run = \"watchdog\"\n",
                &format!("run = \"watchdog\"\nargs = {{ frame_period_ms = 1.0, {aoi} }}\n"),
            )
            .replace(
                "args = { auto_arm = true }",
                "args = { frame_period_ms = 1.0, auto_arm = true }",
            )
    });
    let summary = scratch_dir(&room).join("summary.json");
    let mut launch = Launch::start(&file, &["--summary", summary.to_str().unwrap()]);
    let status = launch.stream_for(Duration::from_secs(10));
    assert!(
        status.success(),
        "eyegate failed: {status}\n{}",
        launch.seen.join("\n")
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    for camera in ["left", "right"] {
        let c = &s["cameras"][camera];
        // Triggered at 1000 fps. How many triggers a loaded 2-core machine lets the loop make
        // is the latency bench's to say (this VM reaches 900-960 a second, a busier CI machine
        // 886 with 15 % missed); here, that it runs in the area of interest's mode, far above
        // the 224 fps a full frame allows, and counts what it misses instead of hiding it.
        println!("{camera}: {c}");
        assert!(c["measured_fps"].as_f64().unwrap() > 500.0, "{camera}: {c}");
        assert!(c["frames_dropped"].is_u64(), "{camera}: {c}");
        // The detectors keep up by processing every 2^k-th frame (both cameras the same
        // ones), k from their processing time against the load of the whole graph on two
        // cores: 1/8 to 1/64 of 1000 fps here, from run to run (18 to 1193 frames with a
        // pupil in 10 s seen on this VM). How fast they are is the benchmarks' to say; here,
        // that they process frames of the area of interest and find the pupil in them.
        let features = c["features"].as_u64().unwrap();
        let with_pupil = c["features_with_pupil"].as_u64().unwrap();
        assert!(with_pupil >= 10, "{camera}: {c}");
        assert!(with_pupil * 100 >= features * 95, "{camera}: {c}");
    }
    // Gates issued on gaze samples carry their frame: area-of-interest frames reached the gate.
    assert!(
        s["latency"]["frame_to_gate"]["samples"].as_u64().unwrap() >= 10,
        "{s}"
    );
    assert_nothing_left(&room);
}
