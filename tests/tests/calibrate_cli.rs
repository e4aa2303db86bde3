#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed setup is a failure.
//! `eyegate calibrate` end to end, as a physicist runs it on the rig's images: cameras, then
//! LEDs, then the check, and the clear refusals of bad input (issue 5). Accuracy against the
//! rig's truth is asserted in `crates/calibrator/tests/rig.rs`; here the commands.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use calibration::Calibration;
use tests::*;

fn ok(args: &[&str]) -> String {
    let o = eyegate(args);
    assert!(o.status.success(), "eyegate {args:?}: {}", text(&o));
    text(&o)
}

static DIR: OnceLock<PathBuf> = OnceLock::new();

/// The rendered images are a few hundred MB: removed when the test process exits.
extern "C" fn remove_scenes() {
    if let Some(dir) = DIR.get() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// Rendered once for the whole file: 8 checkerboard views, the mirror scene, 40 eye frames.
fn scenes() -> &'static PathBuf {
    DIR.get_or_init(|| {
        let dir = scratch_dir(&unique_room("calibrate"));
        // SAFETY: registers a plain function with no arguments, run once at exit.
        unsafe {
            libc::atexit(remove_scenes);
        }
        let s = |p: &str| dir.join(p).to_str().unwrap().to_owned();
        ok(&["rig", "checkerboard", "--views", "8", "--out", &s("board")]);
        ok(&["rig", "mirror", "--out", &s("mirror")]);
        ok(&[
            "rig",
            "render",
            "--frames",
            "40",
            "--fps",
            "2",
            "--out",
            &s("eye"),
        ]);
        dir
    })
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn cameras_then_leds_then_check_make_a_calibration_that_fits() {
    let dir = scenes();
    let out = dir.join("made.calibration.toml");
    let report = ok(&[
        "calibrate",
        "cameras",
        "--images",
        p(&dir.join("board")),
        "--out",
        p(&out),
    ]);
    eprintln!("{report}");
    assert!(
        report.contains("8/8"),
        "a progress bar over the views: {report}"
    );
    assert!(
        report.contains("overall RMS reprojection error"),
        "{report}"
    );
    assert!(report.contains("view_07.pgm"), "RMS per view: {report}");
    // Not yet a calibration the nodes accept: no LEDs.
    let e = Calibration::load(&out).unwrap_err().to_string();
    assert!(e.contains("eyegate calibrate leds"), "{e}");

    let report = ok(&[
        "calibrate",
        "leds",
        "--calibration",
        p(&out),
        "--images",
        p(&dir.join("mirror")),
    ]);
    eprintln!("{report}");
    assert!(report.contains("held-out corners"), "{report}");
    let made = Calibration::load(&out).unwrap();
    let truth = Calibration::load(&dir.join("mirror/calibration.toml")).unwrap();
    for (m, t) in made.leds.iter().zip(&truth.leds) {
        assert_eq!(m.name, t.name);
        let e: f64 = (0..3)
            .map(|i| (m.position_mm[i] - t.position_mm[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(e < 0.05, "{} off by {e} mm", m.name);
    }
    // The file names its id, and the id is the content's.
    let written = std::fs::read_to_string(&out).unwrap();
    assert!(
        written.contains(&format!("# id {}", made.id())),
        "{written}"
    );

    let report = ok(&[
        "calibrate",
        "check",
        "--calibration",
        p(&out),
        "--images",
        p(&dir.join("eye")),
    ]);
    eprintln!("{report}");
    assert!(report.contains("FITS"), "{report}");
}

#[test]
fn a_bumped_camera_fails_the_check() {
    let dir = scenes();
    let truth = Calibration::load(&dir.join("eye/calibration.toml")).unwrap();
    // The right camera turned by 0.02 degrees about its own vertical axis.
    let mut bumped = truth.clone();
    let a = 0.02f64.to_radians();
    let r = bumped.cameras.right.world_from_camera.rotation;
    let turn = [
        [a.cos(), 0.0, a.sin()],
        [0.0, 1.0, 0.0],
        [-a.sin(), 0.0, a.cos()],
    ];
    bumped.cameras.right.world_from_camera.rotation =
        [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| r[i][k] * turn[k][j]).sum()));
    let path = dir.join("bumped.calibration.toml");
    std::fs::write(&path, bumped.to_toml()).unwrap();
    let o = eyegate(&[
        "calibrate",
        "check",
        "--calibration",
        p(&path),
        "--images",
        p(&dir.join("eye")),
    ]);
    let report = text(&o);
    eprintln!("{report}");
    assert_eq!(o.status.code(), Some(1), "{report}");
    assert!(
        report.contains("DOES NOT FIT") && report.contains("epipolar"),
        "{report}"
    );
    // And the true calibration passes on the same frames.
    let report = ok(&[
        "calibrate",
        "check",
        "--calibration",
        p(&dir.join("eye/calibration.toml")),
        "--images",
        p(&dir.join("eye")),
    ]);
    assert!(report.contains("FITS"), "{report}");
}

/// A copy of the board views with `edit` applied, for the refusals.
fn board_copy(name: &str, edit: impl Fn(&Path)) -> PathBuf {
    let src = scenes().join("board");
    let dst = scenes().join(name);
    for camera in ["left", "right"] {
        std::fs::create_dir_all(dst.join(camera)).unwrap();
        for e in std::fs::read_dir(src.join(camera)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), dst.join(camera).join(e.file_name())).unwrap();
        }
    }
    edit(&dst);
    dst
}

fn refused(args: &[&str]) -> String {
    let o = eyegate(args);
    assert_eq!(
        o.status.code(),
        Some(2),
        "eyegate {args:?} should refuse: {}",
        text(&o)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_input_is_refused_with_what_and_where() {
    let out = scenes().join("refused.toml");
    let o = p(&out).to_owned();
    // An unreadable image: which file.
    let dir = board_copy("unreadable", |d| {
        std::fs::write(d.join("left/view_03.pgm"), b"P5 nonsense").unwrap()
    });
    let e = refused(&["calibrate", "cameras", "--images", p(&dir), "--out", &o]);
    assert!(
        e.contains("left/view_03.pgm") && e.contains("not an 8-bit binary PGM"),
        "{e}"
    );
    // An image without its partner.
    let dir = board_copy("unpaired", |d| {
        std::fs::remove_file(d.join("right/view_05.pgm")).unwrap()
    });
    let e = refused(&["calibrate", "cameras", "--images", p(&dir), "--out", &o]);
    assert!(
        e.contains("left/view_05.pgm") && e.contains("without a partner"),
        "{e}"
    );
    // The board found in no view (the wrong board given).
    let e = refused(&[
        "calibrate",
        "cameras",
        "--images",
        p(&scenes().join("board")),
        "--board",
        "7x6",
        "--out",
        &o,
    ]);
    assert!(e.contains("found in none of the 8 views"), "{e}");
    // A board whose numbering would be ambiguous.
    let e = refused(&[
        "calibrate",
        "cameras",
        "--images",
        p(&scenes().join("board")),
        "--board",
        "8x6",
        "--out",
        &o,
    ]);
    assert!(e.contains("one odd and one even"), "{e}");
    // Too few views.
    let dir = board_copy("few", |d| {
        for i in 3..8 {
            for c in ["left", "right"] {
                std::fs::remove_file(d.join(c).join(format!("view_{i:02}.pgm"))).unwrap();
            }
        }
    });
    let e = refused(&["calibrate", "cameras", "--images", p(&dir), "--out", &o]);
    assert!(
        e.contains("3 usable views") && e.contains("at least 6"),
        "{e}"
    );
    // Degenerate poses: the same view over and over.
    let dir = board_copy("same", |d| {
        for i in 1..8 {
            for c in ["left", "right"] {
                std::fs::copy(
                    d.join(c).join("view_00.pgm"),
                    d.join(c).join(format!("view_{i:02}.pgm")),
                )
                .unwrap();
            }
        }
    });
    let e = refused(&["calibrate", "cameras", "--images", p(&dir), "--out", &o]);
    assert!(e.contains("degenerate poses"), "{e}");
    assert!(!out.exists(), "nothing is written on a refusal");
    // A calibration file with a missing field: which field, which line.
    let text = std::fs::read_to_string(scenes().join("eye/calibration.toml")).unwrap();
    let broken = scenes().join("broken.toml");
    std::fs::write(&broken, text.replacen("pixel_size_mm = 0.0048\n", "", 1)).unwrap();
    let e = refused(&[
        "calibrate",
        "check",
        "--calibration",
        p(&broken),
        "--images",
        p(&scenes().join("eye")),
    ]);
    assert!(
        e.contains("broken.toml:") && e.contains("missing field `pixel_size_mm`"),
        "{e}"
    );
    // A mirror view without its LED lit.
    let dir = scenes().join("dark-mirror");
    for c in ["left", "right"] {
        std::fs::create_dir_all(dir.join(c)).unwrap();
        for led in ["led1", "led2"] {
            std::fs::copy(
                scenes().join("board").join(c).join("view_00.pgm"),
                dir.join(c).join(format!("{led}.pgm")),
            )
            .unwrap();
        }
    }
    std::fs::copy(scenes().join("mirror/mirror.toml"), dir.join("mirror.toml")).unwrap();
    let e = refused(&[
        "calibrate",
        "leds",
        "--calibration",
        p(&scenes().join("eye/calibration.toml")),
        "--images",
        p(&dir),
        "--out",
        &o,
    ]);
    assert!(
        e.contains("led1.pgm") && (e.contains("no lit LED") || e.contains("no flat mirror")),
        "{e}"
    );
}

#[test]
fn leds_typed_in_complete_a_calibration() {
    let dir = scenes();
    let out = dir.join("typed.calibration.toml");
    let cameras = Calibration::load(&dir.join("eye/calibration.toml")).unwrap();
    let mut no_leds = cameras.clone();
    no_leds.leds.clear();
    let cams_only = dir.join("cameras-only.toml");
    std::fs::write(&cams_only, no_leds.to_toml()).unwrap();
    let report = ok(&[
        "calibrate",
        "leds",
        "--calibration",
        p(&cams_only),
        "--led",
        "led1=-5.737,28.442,0",
        "--led",
        "led2=105.737,-38.442,0",
        "--typed-sigma-mm",
        "0.02",
        "--out",
        p(&out),
    ]);
    assert!(report.contains("± (0.0200, 0.0200, 0.0200)"), "{report}");
    let typed = Calibration::load(&out).unwrap();
    assert_eq!(typed.leds.len(), 2);
    assert_eq!(typed.leds[1].position_mm, [105.737, -38.442, 0.0]);
    let e = refused(&[
        "calibrate",
        "leds",
        "--calibration",
        p(&cams_only),
        "--led",
        "led1=1,2",
        "--out",
        p(&out),
    ]);
    assert!(e.contains("three"), "{e}");
}

#[test]
fn the_nine_point_fixations_give_the_subject_visual_axis_and_optics() {
    let dir = scenes().join("subject");
    ok(&[
        "rig",
        "subject",
        "--alpha-deg",
        "5",
        "--beta-deg",
        "-1.5",
        "--cornea-radius-mm",
        "7.5",
        "--pupil-to-cornea-centre-mm",
        "4.0",
        "--out",
        p(&dir),
    ]);
    let made = scenes().join("subject.calibration.toml");
    std::fs::copy(dir.join("calibration.toml"), &made).unwrap();
    let report = ok(&[
        "calibrate",
        "subject",
        "--calibration",
        p(&made),
        "--images",
        p(&dir),
        "--optics",
    ]);
    eprintln!("{report}");
    // The thesis's Table 5-2 beside ours: per target the visual axis's spread to the three
    // planes. The rig's eye holds still on each target (no fixational movement, sensor noise
    // alone): 0.004-0.010 deg per target over 40 frames on 2026-12-24, the thesis's subject
    // 0.21-0.85 deg.
    assert!(report.contains("nine-point accuracy"), "{report}");
    let mean: Vec<f64> = report
        .lines()
        .find(|l| l.starts_with("mean "))
        .unwrap_or_else(|| panic!("no mean row:\n{report}"))
        .split_whitespace()
        .skip(1)
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(mean.len(), 6, "{report}");
    assert!(mean[..3].iter().all(|s| *s < 0.05), "{report}");
    assert_eq!(&mean[3..], [0.5682, 0.4653, 0.4247], "{report}");
    let c = Calibration::load(&made).unwrap();
    let [alpha, beta] = c.subject.unwrap().offset_deg;
    let eye = c.eye.unwrap();
    assert!(
        (alpha - 5.0).abs() < 0.02 && (beta + 1.5).abs() < 0.02,
        "alpha {alpha}, beta {beta}"
    );
    assert!(
        (eye.cornea_radius_mm - 7.5).abs() < 0.02,
        "R {}",
        eye.cornea_radius_mm
    );
    assert!(
        (eye.pupil_to_cornea_centre_mm - 4.0).abs() < 0.02,
        "K {}",
        eye.pupil_to_cornea_centre_mm
    );
    // A broken targets file: which line, which field.
    let text = std::fs::read_to_string(dir.join("targets.toml")).unwrap();
    let broken = scenes().join("broken-targets.toml");
    std::fs::write(&broken, text.replacen("position_mm", "positon_mm", 1)).unwrap();
    let e = refused(&[
        "calibrate",
        "subject",
        "--calibration",
        p(&made),
        "--images",
        p(&dir),
        "--targets",
        p(&broken),
    ]);
    assert!(
        e.contains("broken-targets.toml:") && e.contains("positon_mm"),
        "{e}"
    );
}

/// `from` with its led1 at 20 W/sr and `duty`, written to `to`.
fn drive_led1_at_20_w_per_sr(from: &Path, to: &Path, duty: &str) {
    ok(&[
        "calibrate",
        "led-emission",
        "--calibration",
        p(from),
        "--out",
        p(to),
        "--led",
        "led1",
        "--intensity-mw-sr",
        "20000",
        "--wavelength-nm",
        "860",
        "--source-mm",
        "0.3x0.3",
        "--duty-cycle",
        duty,
    ]);
}

#[test]
fn the_leds_eye_safety_check_keeps_the_thesis_figures_and_refuses_an_led_above_a_limit() {
    let dir = scratch_dir(&unique_room("eye-safety"));
    let rig = workspace().join("launch/rig/thesis.calibration.toml");
    // The thesis's worked example (its equation 4-1): two SFH4554 at 200 mm.
    let shown = ok(&[
        "calibrate",
        "eye-safety",
        "--calibration",
        p(&rig),
        "--distance-mm",
        "200",
    ]);
    assert!(shown.contains("cornea/lens: 27.50 W/m2"), "{shown}");
    assert!(shown.contains("SAFE"), "{shown}");
    // The rig's own cornea, as JSON.
    let json = ok(&[
        "calibrate",
        "eye-safety",
        "--calibration",
        p(&rig),
        "--eye-mm",
        "0,0,400",
        "--json",
    ]);
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(value["safe"], true, "{value}");
    assert!(value["cornea_margin"].as_f64().unwrap() > 10.0, "{value}");

    // One LED driven to 20 W/sr: 500 W/m² at 200 mm, above the cornea's 100.
    let hot = dir.join("hot.calibration.toml");
    drive_led1_at_20_w_per_sr(&rig, &hot, "1");
    let o = eyegate(&[
        "calibrate",
        "eye-safety",
        "--calibration",
        p(&hot),
        "--distance-mm",
        "200",
    ]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("ABOVE THE LIMIT") && t.contains("REFUSED"),
        "{t}"
    );
    // The same LED strobed at 10 %: its time average keeps the limits.
    let strobed = dir.join("strobed.calibration.toml");
    drive_led1_at_20_w_per_sr(&hot, &strobed, "0.1");
    ok(&[
        "calibrate",
        "eye-safety",
        "--calibration",
        p(&strobed),
        "--distance-mm",
        "200",
    ]);

    // Bad figures and names are refused with what was wrong.
    let base = [
        "calibrate",
        "led-emission",
        "--calibration",
        p(&rig),
        "--out",
        p(&hot),
        "--intensity-mw-sr",
        "550",
        "--source-mm",
        "0.3x0.3",
    ];
    fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        [base, extra].concat()
    }
    let e = refused(&with(
        &base,
        &["--wavelength-nm", "860", "--duty-cycle", "0"],
    ));
    assert!(e.contains("duty_cycle"), "{e}");
    let e = refused(&with(
        &base,
        &["--wavelength-nm", "550", "--duty-cycle", "1"],
    ));
    assert!(e.contains("780"), "{e}");
    let e = refused(&with(
        &base,
        &[
            "--wavelength-nm",
            "860",
            "--duty-cycle",
            "1",
            "--led",
            "led9",
        ],
    ));
    assert!(e.contains("no such LED"), "{e}");
    // A calibration without the LEDs' figures: the check says which command gives them.
    let text_of_rig = std::fs::read_to_string(&rig).unwrap();
    let bare_text: Vec<&str> = text_of_rig
        .split("\n\n")
        .filter(|block| !block.trim_start().starts_with("[leds.emission]"))
        .collect();
    let bare = dir.join("bare.calibration.toml");
    std::fs::write(&bare, bare_text.join("\n\n")).unwrap();
    let e = refused(&[
        "calibrate",
        "eye-safety",
        "--calibration",
        p(&bare),
        "--distance-mm",
        "200",
    ]);
    assert!(e.contains("calibrate led-emission"), "{e}");
    let e = refused(&["calibrate", "eye-safety", "--calibration", p(&rig)]);
    assert!(e.contains("where is the eye"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
