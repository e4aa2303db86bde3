#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed setup is a failure.
//! The offline tools of the `eyegate` command, as docs/detector.md and docs/solver.md show
//! them: `rig render`, then `detect` per camera, `solve` on the pair, `watch` and
//! `sensitivity`; checked against the rig's truth, and their refusals of bad input. The
//! methods' accuracy is asserted in the algorithm crates' own tests; here the commands.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;
use tests::*;

fn ok(args: &[&str]) -> Output {
    let o = eyegate(args);
    assert!(o.status.success(), "eyegate {args:?}: {}", text(&o));
    o
}

fn lines(o: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn angle_deg(a: &Value, b: &Value) -> f64 {
    let v = |x: &Value| -> Vec<f64> {
        x.as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_f64().unwrap())
            .collect()
    };
    let (a, b) = (v(a), v(b));
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let norm = |x: &[f64]| x.iter().map(|c| c * c).sum::<f64>().sqrt();
    (dot / (norm(&a) * norm(&b)))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

fn distance_mm(a: &Value, b: &Value) -> f64 {
    (0..3)
        .map(|i| (a[i].as_f64().unwrap() - b[i].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt()
}

struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn render_detect_solve_and_watch_as_the_docs_show_them() {
    let dir = Scratch(scratch_dir(&unique_room("offline")));
    let frames = dir.0.join("e51");
    ok(&[
        "rig",
        "render",
        "--scenario",
        "treatment",
        "--start-s",
        "51.0",
        "--frames",
        "20",
        "--seed",
        "5",
        "--out",
        s(&frames),
    ]);
    let calibration = frames.join("calibration.toml");
    let mut detected = Vec::new();
    for camera in ["left", "right"] {
        let out = ok(&[
            "detect",
            "--calibration",
            s(&calibration),
            "--camera",
            camera,
            s(&frames.join(camera)),
        ]);
        let records = lines(&out);
        assert_eq!(records.len(), 20, "{camera}: one line per image");
        for r in &records {
            assert!(r["pupil"].get("Found").is_some(), "{camera}: {r}");
        }
        let file = dir.0.join(format!("{camera}.jsonl"));
        std::fs::write(&file, &out.stdout).unwrap();
        detected.push(file);
    }

    let plan = workspace().join("launch/plans/demo.plan.toml");
    let solved = lines(&ok(&[
        "solve",
        "--calibration",
        s(&calibration),
        "--plan",
        s(&plan),
        "--left",
        s(&detected[0]),
        "--right",
        s(&detected[1]),
    ]));
    assert_eq!(solved.len(), 20, "one line per frame");
    let truth: Vec<Value> = std::fs::read_to_string(frames.join("truth.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut poses = 0;
    for (line, truth) in solved.iter().zip(&truth) {
        let Some(pose) = line.get("pose") else {
            continue;
        };
        poses += 1;
        let cornea = distance_mm(&pose["cornea_centre_mm"], &truth["cornea_centre_mm"]);
        let axis = angle_deg(&pose["optic_axis"], &truth["optic_axis"]);
        // The solver's own rig tests hold it to far less; a wrong chain misses by millimetres.
        assert!(cornea < 0.5, "cornea centre {cornea:.3} mm off: {line}");
        assert!(axis < 1.0, "optic axis {axis:.3}° off: {line}");
    }
    // The detectors take the torsion reference on their first 8 steady frames.
    assert!(poses >= 11, "{poses} of 20 frames with a pose");

    let watched = ok(&[
        "watch",
        "--calibration",
        s(&calibration),
        "--camera",
        "left",
        "--all",
        s(&frames.join("left")),
    ]);
    let records = lines(&watched);
    assert_eq!(records.len(), 20, "--all: a line per frame");
    assert!(text(&watched).contains("watched 20 frames"));
}

#[test]
fn the_sensitivity_report_writes_its_curves() {
    let dir = Scratch(scratch_dir(&unique_room("sensitivity")));
    std::fs::create_dir_all(&dir.0).unwrap();
    let svg = dir.0.join("thesis.svg");
    let out = ok(&[
        "sensitivity",
        "--layout",
        "thesis",
        "--trials",
        "20",
        "--out",
        s(&svg),
    ]);
    assert!(text(&out).contains("curves written to"), "{}", text(&out));
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(picture.starts_with("<svg") || picture.starts_with("<?xml"));
}

#[test]
fn bad_input_is_refused_with_the_file_named() {
    let dir = Scratch(scratch_dir(&unique_room("offline-bad")));
    std::fs::create_dir_all(&dir.0).unwrap();
    let calibration = dir.0.join("calibration.toml");
    let written = ok(&["rig", "calibration", "--layout", "default"]);
    std::fs::write(&calibration, &written.stdout).unwrap();

    let not_an_image = dir.0.join("notes.pgm");
    std::fs::write(&not_an_image, b"P2\n2 2\n255\n1 2 3 4\n").unwrap();
    let o = eyegate(&[
        "detect",
        "--calibration",
        s(&calibration),
        "--camera",
        "left",
        s(&not_an_image),
    ]);
    assert!(!o.status.success());
    let said = text(&o);
    assert!(
        said.contains("notes.pgm") && said.contains("magic is not P5"),
        "{said}"
    );

    let empty = dir.0.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = eyegate(&["watch", s(&empty)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no .pgm images in the folder"),
        "{}",
        text(&o)
    );

    let left = dir.0.join("left.jsonl");
    let right = dir.0.join("right.jsonl");
    std::fs::write(&left, "{\"pupil\":\"oops\"}\n").unwrap();
    std::fs::write(&right, "").unwrap();
    let o = eyegate(&[
        "solve",
        "--calibration",
        s(&calibration),
        "--left",
        s(&left),
        "--right",
        s(&right),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("different numbers of lines"),
        "{}",
        text(&o)
    );

    // The node binaries run nodes only: the tools live in `eyegate`.
    let o = Command::new(bin_dir().join("detector"))
        .args(["detect", "--help"])
        .output()
        .unwrap();
    assert!(!o.status.success(), "detector detect is gone");
}
