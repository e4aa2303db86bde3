//! `eyegate calibrate cameras`: both cameras from stereo pairs of checkerboard images.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;

use calibration::{Calibration, FORMAT};
use calibrator::board::{BoardSpec, Seen, find_corners};
use calibrator::cameras::{self, Distortion, ViewCorners};
use calibrator::image::pair_folders;

use super::{DistortionArg, StereoFolders, progress, read_pair, write_calibration};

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

pub fn run(args: &CamerasArgs) -> anyhow::Result<()> {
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
