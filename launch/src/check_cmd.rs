//! `eyegate calibrate check`: the calibration against a few stereo frames of the eye, before
//! treatment, so a bumped camera or a moved LED is caught.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use clap::Args;

use calibration::Calibration;
use calibrator::check::{self, EyeFeatures, Limits};
use calibrator::image::{Gray, pair_folders};

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// The calibration file to check.
    #[arg(long)]
    pub calibration: PathBuf,
    #[command(flatten)]
    pub folders: crate::calibrate_cmd::StereoFolders,
    /// Frames to use, spread evenly over the folder's pairs.
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Largest median epipolar error of pupil centres and glints, px.
    #[arg(long, default_value_t = Limits::default().epipolar_px)]
    pub max_epipolar_px: f64,
    /// Largest median gap between the two cameras' cornea-centre lines, mm.
    #[arg(long, default_value_t = Limits::default().gap_mm)]
    pub max_gap_mm: f64,
}

fn features(d: &detector::Detection) -> EyeFeatures {
    EyeFeatures {
        pupil_px: d.pupil.found().map(|p| p.ellipse.centre_px),
        glints: d
            .glints
            .iter()
            .map(|g| (usize::from(g.led), g.centre_px))
            .collect(),
    }
}

pub fn run(args: &CheckArgs) -> anyhow::Result<ExitCode> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let calibration = Calibration::load(&args.calibration)?;
    let (left, right) = args.folders.dirs()?;
    let pairs = pair_folders(&left, &right)?;
    let step = (pairs.len() as f64 / args.frames as f64).max(1.0);
    let chosen: Vec<_> = (0..args.frames.min(pairs.len()))
        .map(|i| &pairs[((i as f64 * step) as usize).min(pairs.len() - 1)])
        .collect();
    let mut detectors = [0, 1].map(|camera| {
        detector::Detector::new(detector::Settings::default(), Some(&calibration), camera)
    });
    let mut frames = Vec::with_capacity(chosen.len());
    for (i, pair) in chosen.iter().enumerate() {
        crate::calibrate_cmd::progress(i, chosen.len(), &pair.name);
        let mut both = [EyeFeatures::default(), EyeFeatures::default()];
        for (camera, path) in [&pair.left, &pair.right].iter().enumerate() {
            let image = Gray::read(path)?;
            let view = detector::Image::new(&image.pixels, image.width, image.height)
                .ok_or_else(|| anyhow::anyhow!("{}: image too small", path.display()))?;
            // Each frame on its own: the pairs are spread out, nothing to track between them.
            detectors[camera].lose_track();
            both[camera] = features(&detectors[camera].detect(&view, [0.0, 0.0]));
        }
        frames.push(both);
    }
    crate::calibrate_cmd::progress(chosen.len(), chosen.len(), "frames detected");
    let limits = Limits {
        epipolar_px: args.max_epipolar_px,
        gap_mm: args.max_gap_mm,
    };
    let report = check::check(&calibration, &frames, limits);
    println!(
        "calibration {} (id {}) against {} stereo frames:",
        args.calibration.display(),
        calibration.id(),
        report.frames
    );
    let line = |what: &str, s: &check::Stat, unit: &str, limit: f64| {
        println!(
            "  {what:<28} {:>4} samples  median {:.3} {unit}  p95 {:.3} {unit}  (limit {limit} {unit})",
            s.count, s.median, s.p95
        );
    };
    line(
        "pupil centre epipolar error",
        &report.pupil_epipolar_px,
        "px",
        limits.epipolar_px,
    );
    line(
        "glint epipolar error",
        &report.glint_epipolar_px,
        "px",
        limits.epipolar_px,
    );
    line(
        "LED planes: centre-line gap",
        &report.line_gap_mm,
        "mm",
        limits.gap_mm,
    );
    if report.fits() {
        println!("FITS: the calibration agrees with the rig");
        Ok(ExitCode::SUCCESS)
    } else {
        for f in &report.failures {
            println!("DOES NOT FIT: {f}");
        }
        Ok(ExitCode::from(1))
    }
}
