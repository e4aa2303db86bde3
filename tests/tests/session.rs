#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed step is a failed test.
//! `eyegate session` against a running sim graph: a whole fraction (QA, the subject
//! calibration on the rig's nine targets, the reference, 20 s of gated treatment, close),
//! every step a signed event in the recording and its report opened in headless Chromium;
//! and a failed QA step (a camera turned 0.02°, LEDs above the eye-safety limit) stops the
//! session with its reason.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use calibration::Calibration;
use tests::{
    DEMO_LOOP, FUNCTIONAL_FPS, Launch, SESSION_STEPS, at_rate, bin_dir, eyegate, free_port,
    one_graph_at_a_time, recording_launch_file, scratch_dir, text, unique_room, workspace,
};

/// The sim graph at the functional rate on a short loop of steady fixation, its recorder in
/// `recordings`, `edit` applied to its launch file; once the arbiter has its reference if
/// `steady`, else once both cameras stream.
fn graph(
    room: &str,
    recordings: &Path,
    steady: bool,
    edit: impl FnOnce(String) -> String,
) -> (Launch, PathBuf) {
    let file = recording_launch_file(room, free_port(), Some(recordings), |text| {
        edit(
            at_rate(text, FUNCTIONAL_FPS).replace(DEMO_LOOP, "loop_s = 0.3, loop_start_s = [13.5]"),
        )
    });
    let mut launch = Launch::start(&file, &[]);
    if steady {
        launch.wait_for("the arbiter's reference", Duration::from_secs(120), |l| {
            l.contains("arbiter: reference set from")
        });
    } else {
        // A room that does not fit may never give the arbiter a steady reference: both
        // cameras streaming is what the session's QA needs to begin.
        for camera in ["left", "right"] {
            let streaming = format!("camera {camera}: sim backend");
            launch.wait_for_since(0, "the cameras streaming", Duration::from_secs(120), |l| {
                l.contains(&streaming)
            });
        }
    }
    (launch, file)
}

/// `text` with its calibration `path` instead of the rig's true one.
fn with_calibration(text: String, path: &Path) -> String {
    let rig = format!(
        "calibration = \"{}/launch/rig/default.calibration.toml\"",
        workspace().display()
    );
    assert!(
        text.contains(&rig),
        "launch/sim.toml changed its calibration"
    );
    text.replace(&rig, &format!("calibration = \"{}\"", path.display()))
}

/// `eyegate session FILE --yes ...` to its end (bounded), its output and exit status.
fn session(file: &Path, work: &Path, extra: &[&str]) -> (bool, String) {
    let mut command = Command::new(bin_dir().join("eyegate"));
    command
        .arg("session")
        .arg(file)
        .args(["--yes", "--work"])
        .arg(work)
        .args(extra);
    let mut run = Launch::spawn(command);
    let status = run.wait_exit(Duration::from_secs(300));
    (status.success(), run.seen.join("\n"))
}

fn recordings_in(dir: &Path) -> Vec<String> {
    let mut files: Vec<String> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .map(|p| p.display().to_string())
        .collect();
    files.sort();
    files
}

#[test]
fn a_whole_session_runs_from_qa_to_close_and_its_report_shows_every_step() {
    let _graph = one_graph_at_a_time();
    let room = unique_room("session");
    let scratch = scratch_dir(&room);
    let dir = scratch.join("recordings");
    let (mut launch, file) = graph(&room, &dir, true, |t| t);

    // Ten images per target: the nine-point table's 40 are docs/calibration.md's.
    let (ok, out) = session(
        &file,
        &scratch.join("work"),
        &[
            "--treatment-s",
            "20",
            "--subject-frames",
            "10",
            "--check-frames",
            "10",
        ],
    );
    eprintln!("{out}");
    assert!(ok, "the session failed:\n{out}");
    let mut at = 0;
    for step in SESSION_STEPS {
        let found = out[at..]
            .find(&format!("\n{step:<22} "))
            .or_else(|| (at == 0 && out.starts_with(step)).then_some(0))
            .unwrap_or_else(|| panic!("no step {step:?} after byte {at}:\n{out}"));
        at += found + 1;
    }
    assert!(!out.contains("FAILED"), "{out}");
    // The subject's visual axis as the rig made it (alpha 5, beta 1.5 degrees).
    let axis = out
        .lines()
        .find(|l| l.contains("visual axis alpha"))
        .unwrap_or_else(|| panic!("{out}"));
    let number = |key: &str| -> f64 {
        axis.split(key)
            .nth(1)
            .unwrap()
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!((number("alpha ") - 5.0).abs() < 0.05, "{axis}");
    assert!((number("beta ") - 1.5).abs() < 0.05, "{axis}");
    let treated = out
        .lines()
        .find(|l| l.starts_with("treatment") && l.contains("s gated"))
        .unwrap_or_else(|| panic!("{out}"));
    eprintln!("{treated}");

    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status}");

    // The report from the recordings alone: every step of the session, by its operator.
    let files = recordings_in(&dir);
    assert!(!files.is_empty(), "no recording in {}", dir.display());
    let page = scratch.join("report.html");
    let mut args = vec!["report"];
    args.extend(files.iter().map(String::as_str));
    args.extend(["-o", page.to_str().unwrap()]);
    let made = eyegate(&args);
    assert!(made.status.success(), "{}", text(&made));
    let screenshot = scratch.join("report.png");
    let mut browser = tests::browser::Lines::spawn(
        Command::new("node")
            .arg(workspace().join("tests/browser/report.cjs"))
            .arg(&page)
            .arg(&screenshot)
            .env("EYEGATE_NODE_MODULES", tests::browser::node_modules()),
    );
    let shown = browser.phase("shown", Duration::from_secs(60));
    assert_eq!(shown["errors"], serde_json::json!([]), "{shown}");
    let steps: Vec<String> = shown["sessionSteps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s[0].as_str().unwrap().to_owned())
        .collect();
    let mut deduped = steps.clone();
    deduped.dedup();
    assert_eq!(deduped, SESSION_STEPS, "{shown}");
    for (step, result) in shown["sessionSteps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (&s[0], &s[1]))
    {
        if step.as_str().unwrap().starts_with("QA") {
            assert_eq!(result, "PASSED", "{shown}");
        }
    }
    let page_text = shown["text"].as_str().unwrap();
    // The nine-point table, a row per target, and the treatment's figures.
    for target in 1..=9 {
        assert!(
            page_text.contains(&format!("target t{target} (10 samples): mean error h ")),
            "t{target}: {page_text}"
        );
    }
    // Beside the thesis's Table 5-2.
    assert!(
        page_text.contains("(thesis 0.4186, 0.5287, 0.5735)"),
        "{page_text}"
    );
    assert!(page_text.contains("mean std y-z "), "{page_text}");
    assert!(page_text.contains("s gated: "), "{page_text}");
    assert!(shown["plots"].as_u64().unwrap() >= 3, "{shown}");
    assert!(std::fs::metadata(&screenshot).unwrap().len() > 10_000);
    eprintln!(
        "the report: {} (screenshot {})",
        page.display(),
        screenshot.display()
    );
}

/// The rig's true calibration with `edit` applied, written into `dir`.
fn calibration_copy(dir: &Path, name: &str, edit: impl FnOnce(&mut Calibration)) -> PathBuf {
    let mut calibration =
        Calibration::load(&workspace().join("launch/rig/default.calibration.toml")).unwrap();
    edit(&mut calibration);
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, calibration.to_toml()).unwrap();
    path
}

/// A failed QA step: the session's last steps are the failure and its close, it exits 1
/// naming the step, what failed and what to do, and no treatment step ran.
fn stopped_at(out: &str, step: &str, what: &str) {
    assert!(
        out.contains(&format!("eyegate: the session stopped at {step}: ")),
        "{out}"
    );
    assert!(out.contains(what), "{out}");
    assert!(out.contains("what to do: "), "{out}");
    assert!(!out.contains("\ntreatment "), "{out}");
    assert!(out.contains("\nclose "), "{out}");
}

#[test]
fn a_failed_qa_step_stops_the_session_with_its_reason() {
    let _graph = one_graph_at_a_time();

    // LEDs a hundred times the rig's: the corneal irradiance over its limit.
    let room = unique_room("session-led");
    let scratch = scratch_dir(&room);
    let hot = calibration_copy(&scratch, "hot.calibration.toml", |c| {
        for led in &mut c.leds {
            let emission = led.emission.as_mut().unwrap();
            emission.radiant_intensity_mw_sr *= 100.0;
        }
    });
    let (mut launch, file) = graph(&room, &scratch.join("recordings"), false, |t| {
        with_calibration(t, &hot)
    });
    let (ok, out) = session(&file, &scratch.join("work"), &["--no-subject"]);
    eprintln!("{out}");
    assert!(!ok, "{out}");
    stopped_at(&out, "QA eye safety", "above an eye-safety limit");
    launch.signal(libc::SIGTERM);
    assert!(launch.wait_exit(Duration::from_secs(30)).success());
    drop(launch);

    // The right camera turned by 0.02 degrees about its own vertical axis since the rig's
    // calibration (the synthetic camera's `sim_turned_deg`): the live frames no longer fit.
    let room = unique_room("session-bumped");
    let scratch = scratch_dir(&room);
    let (mut launch, file) = graph(&room, &scratch.join("recordings"), false, |t| {
        let right = "args = { camera = \"right\", ";
        assert!(
            t.contains(right),
            "launch/sim.toml changed its right camera"
        );
        t.replace(
            right,
            "args = { camera = \"right\", sim_turned_deg = 0.02, ",
        )
    });
    let (ok, out) = session(
        &file,
        &scratch.join("work"),
        &["--no-subject", "--check-frames", "10"],
    );
    eprintln!("{out}");
    assert!(!ok, "{out}");
    stopped_at(&out, "QA calibration check", "does not fit the rig");
    launch.signal(libc::SIGTERM);
    assert!(launch.wait_exit(Duration::from_secs(30)).success());
}
