//! `eyegate calibrate leds`: the LED positions by the mirror method, or typed in.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;

use calibration::{Calibration, Led};
use calibrator::board::{Seen, find_corners};
use calibrator::image::PairPaths;
use calibrator::leds::{self, MirrorMeasurement, MirrorScene};

use super::{StereoFolders, earlier_notes, progress, read_pair, write_calibration};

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
    if name.trim().is_empty() {
        return Err(format!("{text:?}: expected NAME=X,Y,Z (mm)"));
    }
    Ok((name.trim().to_owned(), super::parse_xyz(xyz)?))
}

pub fn run(args: &LedsArgs) -> anyhow::Result<()> {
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
                emission: None,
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
