//! `eyegate calibrate cameras|leds|subject|check|led-emission|eye-safety`: the physicist's calibration at the rig,
//! with the numbers that say whether to trust it. The verbs' shared helpers live here.

mod cameras;
pub(crate) mod check;
pub(crate) mod eye_safety;
mod leds;
pub(crate) mod subject;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};

use calibration::Calibration;
use calibrator::image::{Gray, PairPaths};

#[derive(Subcommand, Debug)]
pub enum CalibrateCommand {
    /// Both cameras from stereo pairs of checkerboard images (Zhang, then stereo): writes a
    /// calibration file with the cameras (LEDs kept from --leds-from, or left for `leds`).
    Cameras(cameras::CamerasArgs),
    /// The LED positions, by the mirror method from stereo images of the rig in a flat
    /// mirror, or typed in (--led) for machined holders; completes a calibration file.
    Leds(leds::LedsArgs),
    /// The subject's visual axis (alpha, beta) from fixations on known targets, and with
    /// --optics the corneal radius R and pupil distance K; for the point of gaze, never
    /// needed for gating.
    Subject(subject::SubjectArgs),
    /// Whether a calibration still fits the rig: epipolar error of the pupil and glints
    /// matched in stereo frames and the LED planes' agreement. Exits 1 when it does not fit.
    Check(check::CheckArgs),
    /// Each LED's emission from its data sheet and drive (radiant intensity, peak
    /// wavelength, source size, strobe duty cycle), kept in the calibration for the
    /// eye-safety check.
    LedEmission(eye_safety::LedEmissionArgs),
    /// The LEDs against IEC 62471's eye-safety limits (cornea/lens irradiance, retinal
    /// thermal radiance) at the eye, with the margins. Exits 1 above a limit.
    EyeSafety(eye_safety::EyeSafetyArgs),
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

pub fn run(command: &CalibrateCommand) -> anyhow::Result<ExitCode> {
    match command {
        CalibrateCommand::Cameras(args) => cameras::run(args).map(|_| ExitCode::SUCCESS),
        CalibrateCommand::Leds(args) => leds::run(args).map(|_| ExitCode::SUCCESS),
        CalibrateCommand::Subject(args) => subject::run(args).map(|_| ExitCode::SUCCESS),
        CalibrateCommand::Check(args) => check::run(args),
        CalibrateCommand::LedEmission(args) => {
            eye_safety::run_emission(args).map(|_| ExitCode::SUCCESS)
        }
        CalibrateCommand::EyeSafety(args) => eye_safety::run_check(args),
    }
}

pub use crate::progress::line as progress;

/// X,Y,Z in mm: three finite numbers.
pub fn parse_xyz(text: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{text:?}: X,Y,Z must be three numbers (mm)"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(format!(
            "{text:?}: expected X,Y,Z, three finite numbers (mm)"
        )),
    }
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

/// A stereo pair of images, both of the resolution of the first pair read.
pub fn read_pair(pair: &PairPaths, resolution: &mut Option<[u32; 2]>) -> anyhow::Result<[Gray; 2]> {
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
