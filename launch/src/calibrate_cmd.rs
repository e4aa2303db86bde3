//! `eyegate calibrate cameras|leds|check`: the physicist's calibration at the rig, with the
//! numbers that say whether to trust it.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};

use calibration::{Calibration, FORMAT, Led};
use calibrator::board::{BoardSpec, Seen, find_corners};
use calibrator::cameras::{self, Distortion, ViewCorners};
use calibrator::image::{Gray, PairPaths, pair_folders};
use calibrator::leds::{self, MirrorMeasurement, MirrorScene};

#[derive(Subcommand, Debug)]
pub enum CalibrateCommand {
    /// Both cameras from stereo pairs of checkerboard images (Zhang, then stereo): writes a
    /// calibration file with the cameras (LEDs kept from --leds-from, or left for `leds`).
    Cameras(CamerasArgs),
    /// The LED positions, by the mirror method from stereo images of the rig in a flat
    /// mirror, or typed in (--led) for machined holders; completes a calibration file.
    Leds(LedsArgs),
    /// The subject's visual axis (alpha, beta) from fixations on known targets, and with
    /// --optics the corneal radius R and pupil distance K; for the point of gaze, never
    /// needed for gating.
    Subject(crate::subject_cmd::SubjectArgs),
    /// Whether a calibration still fits the rig: epipolar error of the pupil and glints
    /// matched in stereo frames and the LED planes' agreement. Exits 1 when it does not fit.
    Check(crate::check_cmd::CheckArgs),
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum DistortionArg {
    /// k1 only.
    K1,
    /// k1 k2.
    K1k2,
    /// k1 k2 p1 p2 (default).
    K1k2p,
    /// k1 k2 p1 p2 k3, for wide lenses.
    Full,
}

#[derive(Args, Debug)]
pub struct StereoFolders {
    /// A folder with left/ and right/ subfolders of 8-bit PGM images paired by file name (as
    /// `eyegate rig checkerboard|mirror|render|subject` write them).
    #[arg(long, conflicts_with_all = ["left", "right"])]
    pub images: Option<PathBuf>,
    /// The left camera's images (with --right).
    #[arg(long, requires = "right")]
    pub left: Option<PathBuf>,
    /// The right camera's images (with --left).
    #[arg(long, requires = "left")]
    pub right: Option<PathBuf>,
}

impl StereoFolders {
    pub fn dirs(&self) -> anyhow::Result<(PathBuf, PathBuf)> {
        match (&self.images, &self.left, &self.right) {
            (Some(dir), _, _) => Ok((dir.join("left"), dir.join("right"))),
            (None, Some(l), Some(r)) => Ok((l.clone(), r.clone())),
            _ => {
                bail!("give the images: --images DIR (with left/ and right/) or --left L --right R")
            }
        }
    }
}

#[derive(Args, Debug)]
pub struct CamerasArgs {
    #[command(flatten)]
    pub folders: StereoFolders,
    /// The board's inner corners, columns x rows (not squares).
    #[arg(long, default_value = "9x6", value_parser = BoardSpec::parse_corners)]
    pub board: [usize; 2],
    /// The side of one square, mm (measure the print).
    #[arg(long, default_value_t = 3.5)]
    pub square_mm: f64,
    /// Which distortion coefficients to fit (the others stay 0).
    #[arg(long, value_enum, default_value = "k1k2p")]
    pub distortion: DistortionArg,
    /// The sensor's pixel pitch, mm (0.0048 for the thesis's camera); images cannot tell it.
    #[arg(long, default_value_t = 0.0048)]
    pub pixel_size_mm: f64,
    /// Keep the LED positions of this calibration file.
    #[arg(long)]
    pub leds_from: Option<PathBuf>,
    /// The calibration file to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct LedsArgs {
    /// The calibration file with the cameras (from `eyegate calibrate cameras`).
    #[arg(long)]
    pub calibration: PathBuf,
    #[command(flatten)]
    pub folders: StereoFolders,
    /// The mirror scene: which image shows which LED, and the housing board's known pose
    /// (default: mirror.toml in --images).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// An LED typed in instead, NAME=X,Y,Z in mm (world = left camera frame); repeat.
    #[arg(long = "led", value_parser = parse_led, conflicts_with_all = ["images", "left", "right", "scene"])]
    pub typed: Vec<(String, [f64; 3])>,
    /// The machining tolerance of typed LED positions (1 sigma, mm), reported with them.
    #[arg(long, default_value_t = 0.05)]
    pub typed_sigma_mm: f64,
    /// Monte-Carlo trials for each LED's uncertainty.
    #[arg(long, default_value_t = 500)]
    pub trials: usize,
    /// The calibration file to write (default: update --calibration in place).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_led(text: &str) -> Result<(String, [f64; 3]), String> {
    let (name, xyz) = text
        .split_once('=')
        .ok_or_else(|| format!("{text:?}: expected NAME=X,Y,Z (mm)"))?;
    let v: Vec<f64> = xyz
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{text:?}: X,Y,Z must be three numbers (mm)"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) && !name.trim().is_empty() => {
            Ok((name.trim().to_owned(), [*x, *y, *z]))
        }
        _ => Err(format!(
            "{text:?}: expected NAME=X,Y,Z with three finite numbers (mm)"
        )),
    }
}

pub fn run(command: &CalibrateCommand) -> anyhow::Result<ExitCode> {
    match command {
        CalibrateCommand::Cameras(args) => cameras(args).map(|_| ExitCode::SUCCESS),
        CalibrateCommand::Leds(args) => leds(args).map(|_| ExitCode::SUCCESS),
        CalibrateCommand::Subject(args) => crate::subject_cmd::run(args).map(|_| ExitCode::SUCCESS),
        CalibrateCommand::Check(args) => crate::check_cmd::run(args),
    }
}

/// A one-line progress bar on stderr.
pub fn progress(done: usize, total: usize, what: &str) {
    let width = 30;
    let filled = (done * width).checked_div(total).unwrap_or(width);
    eprint!(
        "\r[{}{}] {done}/{total} {what:<24}",
        "=".repeat(filled),
        " ".repeat(width - filled)
    );
    if done == total {
        eprintln!();
    }
    let _ = std::io::stderr().flush();
}

fn cameras(args: &CamerasArgs) -> anyhow::Result<()> {
    if !(args.square_mm > 0.0) || !(args.pixel_size_mm > 0.0) {
        bail!("--square-mm and --pixel-size-mm must be positive");
    }
    let board = BoardSpec {
        inner_corners: args.board,
        square_mm: args.square_mm,
    };
    let (left, right) = args.folders.dirs()?;
    let pairs = pair_folders(&left, &right)?;
    let leds = match &args.leds_from {
        Some(path) => Calibration::load_cameras(path)?.leds,
        None => Vec::new(),
    };
    let mut views = Vec::new();
    let mut skipped = Vec::new();
    let mut resolution: Option<[u32; 2]> = None;
    for (i, pair) in pairs.iter().enumerate() {
        progress(i, pairs.len(), &pair.name);
        let images = read_pair(pair, &mut resolution)?;
        let found = [0, 1].map(|c| find_corners(&images[c], &board, Seen::Direct));
        match found {
            [Some(l), Some(r)] => views.push(ViewCorners {
                name: pair.name.clone(),
                corners: [l, r],
            }),
            [l, r] => {
                let missing: Vec<&str> = [("left", l.is_none()), ("right", r.is_none())]
                    .iter()
                    .filter(|(_, m)| *m)
                    .map(|(n, _)| *n)
                    .collect();
                skipped.push(format!(
                    "{} (not found in the {} image)",
                    pair.name,
                    missing.join(" and ")
                ));
            }
        }
    }
    progress(pairs.len(), pairs.len(), "corners found");
    for s in &skipped {
        eprintln!("skipped view {s}");
    }
    if views.is_empty() {
        bail!(
            "the board ({}x{} inner corners) was found in none of the {} views: check --board \
             (inner corners, not squares) and that the whole board is in both images",
            board.inner_corners[0],
            board.inner_corners[1],
            pairs.len()
        );
    }
    let resolution = resolution.unwrap_or([0, 0]);
    eprintln!(
        "calibrating from {} views, then {} leave-one-out refits for the uncertainty ...",
        views.len(),
        views.len()
    );
    let options = cameras::Options {
        distortion: match args.distortion {
            DistortionArg::K1 => Distortion::K1,
            DistortionArg::K1k2 => Distortion::K1K2,
            DistortionArg::K1k2p => Distortion::K1K2P,
            DistortionArg::Full => Distortion::Full,
        },
        pixel_size_mm: args.pixel_size_mm,
    };
    let result = cameras::calibrate(&board, &views, resolution, options)?;

    println!("view            RMS left  RMS right  tilt");
    for v in &result.views {
        println!(
            "{:<14}  {:>6.3} px {:>7.3} px  {:>4.1} deg",
            v.name, v.rms_px[0], v.rms_px[1], v.tilt_deg
        );
    }
    let s = &result.spread;
    println!(
        "overall RMS reprojection error {:.3} px over {} views",
        result.rms_px,
        views.len()
    );
    for (i, (name, cam)) in [
        ("left", &result.cameras.left),
        ("right", &result.cameras.right),
    ]
    .iter()
    .enumerate()
    {
        let k = cam.camera_matrix;
        println!(
            "{name:<5} fx {:.1} ± {:.1}  fy {:.1} ± {:.1}  cx {:.1} ± {:.1}  cy {:.1} ± {:.1} px  \
             k1 {:.4} k2 {:.3} p1 {:.5} p2 {:.5}",
            k[0][0],
            s.focal_px[i][0],
            k[1][1],
            s.focal_px[i][1],
            k[0][2],
            s.principal_px[i][0],
            k[1][2],
            s.principal_px[i][1],
            cam.distortion[0],
            cam.distortion[1],
            cam.distortion[2],
            cam.distortion[3]
        );
    }
    println!(
        "baseline {:.3} ± {:.3} mm, rotation ± {:.3} deg (± = leave-one-view-out spread)",
        result.baseline_mm, s.baseline_mm, s.rotation_deg
    );
    for w in &result.warnings {
        println!("warning: {w}");
    }
    let calibration = Calibration {
        format: FORMAT,
        cameras: result.cameras.clone(),
        leds,
        eye: None,
        subject: None,
    };
    let header = format!(
        "# eyegate calibrate cameras: {} views of a {}x{} board ({} mm squares), RMS {:.3} px,\n\
         # baseline {:.3} ± {:.3} mm.\n{}",
        views.len(),
        board.inner_corners[0],
        board.inner_corners[1],
        board.square_mm,
        result.rms_px,
        result.baseline_mm,
        s.baseline_mm,
        if calibration.leds.is_empty() {
            "# No LEDs yet: run `eyegate calibrate leds`.\n"
        } else {
            ""
        }
    );
    write_calibration(&args.out, &header, &calibration)
}

fn read_pair(pair: &PairPaths, resolution: &mut Option<[u32; 2]>) -> anyhow::Result<[Gray; 2]> {
    let images = [Gray::read(&pair.left)?, Gray::read(&pair.right)?];
    for (image, path) in images.iter().zip([&pair.left, &pair.right]) {
        let size = [image.width as u32, image.height as u32];
        match resolution {
            None => *resolution = Some(size),
            Some(r) if *r != size => bail!(
                "{}: {}x{} px, but the first image is {}x{}: one resolution for both cameras",
                path.display(),
                size[0],
                size[1],
                r[0],
                r[1]
            ),
            _ => {}
        }
    }
    Ok(images)
}

/// The comment lines above a calibration file's data that a new step keeps: all but the id
/// and the lines starting with one of `replaced` (that step's own earlier notes).
pub fn earlier_notes(path: &Path, replaced: &[&str]) -> String {
    let previous = std::fs::read_to_string(path).unwrap_or_default();
    previous
        .lines()
        .take_while(|l| l.starts_with('#'))
        .filter(|l| {
            !l.starts_with("# id ")
                && !l.starts_with("# No LEDs yet")
                && !replaced.iter().any(|r| l.starts_with(r))
        })
        .map(|l| format!("{l}\n"))
        .collect()
}

pub fn write_calibration(
    path: &Path,
    header: &str,
    calibration: &Calibration,
) -> anyhow::Result<()> {
    let text = format!(
        "{header}# id {}\n{}",
        calibration.id(),
        calibration.to_toml()
    );
    // Written whole, then renamed: a node never reads half a calibration.
    let tmp = path.with_extension("toml.partial");
    std::fs::write(&tmp, &text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    println!(
        "wrote {} (calibration id {})",
        path.display(),
        calibration.id()
    );
    Ok(())
}

fn leds(args: &LedsArgs) -> anyhow::Result<()> {
    let mut calibration = Calibration::load_cameras(&args.calibration)?;
    let mut lines = Vec::new();
    let found: Vec<(String, [f64; 3], [f64; 3])> = if !args.typed.is_empty() {
        if !(args.typed_sigma_mm >= 0.0) {
            bail!("--typed-sigma-mm must not be negative");
        }
        args.typed
            .iter()
            .map(|(name, p)| (name.clone(), *p, [args.typed_sigma_mm; 3]))
            .collect()
    } else {
        let (left, right) = args.folders.dirs()?;
        let scene_path = match (&args.scene, &args.folders.images) {
            (Some(s), _) => s.clone(),
            (None, Some(dir)) => dir.join("mirror.toml"),
            (None, None) => bail!("--scene FILE is needed with --left/--right"),
        };
        let scene = MirrorScene::load(&scene_path)?;
        let mut out = Vec::new();
        for (i, spec) in scene.views.iter().enumerate() {
            progress(i, scene.views.len(), &spec.led);
            let pair = PairPaths {
                name: spec.image.clone(),
                left: left.join(&spec.image),
                right: right.join(&spec.image),
            };
            let mut resolution = None;
            let images = read_pair(&pair, &mut resolution)?;
            let mut corners = Vec::new();
            let mut spots = Vec::new();
            for (camera, name) in ["left", "right"].iter().enumerate() {
                corners.push(find_corners(&images[camera], &spec.board, Seen::InMirror).ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: the housing board ({}x{} inner corners) is not found in the {name} \
                         image; is it whole in the mirror and in focus?",
                        spec.image,
                        spec.board.inner_corners[0],
                        spec.board.inner_corners[1]
                    )
                })?);
                spots.push(leds::find_led(&images[camera]).ok_or_else(|| {
                    anyhow::anyhow!("{}: no lit LED in the {name} image", spec.image)
                })?);
            }
            let m = MirrorMeasurement {
                spec: spec.clone(),
                corners: [corners[0].clone(), corners[1].clone()],
                led_px: [spots[0], spots[1]],
            };
            let r = leds::locate(&calibration.cameras, &m, args.trials)?;
            lines.push(format!(
                "{}: mirror fit {:.4} mm RMS, held-out corners {:.4} mm RMS, pixel noise {:.3} px",
                r.led, r.fit_rms_mm, r.held_out_rms_mm, r.pixel_sigma_px
            ));
            out.push((r.led, r.position_mm, r.sigma_mm));
        }
        progress(scene.views.len(), scene.views.len(), "LEDs located");
        out
    };
    for l in &lines {
        println!("{l}");
    }
    // The cameras' step's notes stay; an earlier LED step's are replaced.
    let mut header = earlier_notes(&args.calibration, &["# eyegate calibrate leds", "#   "]);
    header.push_str("# eyegate calibrate leds (1 sigma per axis, mm):\n");
    for (name, p, s) in &found {
        let line = format!(
            "{name}: ({:.4}, {:.4}, {:.4}) mm ± ({:.4}, {:.4}, {:.4})",
            p[0], p[1], p[2], s[0], s[1], s[2]
        );
        println!("{line}");
        header.push_str(&format!("#   {line}\n"));
        match calibration.leds.iter_mut().find(|l| &l.name == name) {
            Some(led) => led.position_mm = *p,
            None => calibration.leds.push(Led {
                name: name.clone(),
                position_mm: *p,
            }),
        }
    }
    if calibration.leds.len() < 2 {
        bail!(
            "the calibration has {} LED(s) after this step; the gaze model needs 2 or more",
            calibration.leds.len()
        );
    }
    let out = args.out.clone().unwrap_or_else(|| args.calibration.clone());
    write_calibration(&out, &header, &calibration)
}
