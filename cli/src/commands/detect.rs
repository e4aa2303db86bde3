//! `eyegate detect`: the detector's method over image files, one JSON line per image.

use std::io::IsTerminal;
use std::path::PathBuf;

use calibration::Calibration;
use messages::CameraId;
use pupil::{Detector, Settings, offline};

#[derive(clap::Args, Debug)]
pub struct DetectArgs {
    /// The rig's calibration file: for undistorted positions and LED identities.
    #[arg(long)]
    calibration: PathBuf,
    /// Which camera took the images.
    #[arg(long)]
    camera: CameraId,
    /// An image to take the torsion reference from (default: the first steady frames).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Sensor position of the images' top-left pixel, when they are an area of interest.
    #[arg(long, default_value = "0,0", value_parser = parse_offset)]
    offset: [f64; 2],
    /// Images or folders of images (8-bit PGM; folders are expanded to their .pgm files in
    /// name order). They are a sequence: tracking and the torsion reference carry over.
    #[arg(required = true)]
    images: Vec<PathBuf>,
}

fn parse_offset(s: &str) -> Result<[f64; 2], String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected X,Y in pixels"))?;
    let n = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|_| format!("{v:?} is not a number"))
    };
    Ok([n(x)?, n(y)?])
}

pub fn run(args: DetectArgs) -> anyhow::Result<()> {
    let calibration = Calibration::load(&args.calibration)?;
    let mut detector = Detector::new(Settings::default(), Some(&calibration), args.camera.index());
    if let Some(reference) = &args.reference {
        offline::take_reference(&mut detector, reference, args.offset)?;
    }
    let images = imaging::expand(&args.images)?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let shown = std::io::stderr().is_terminal();
    offline::run(
        &mut detector,
        &images,
        args.offset,
        &mut out,
        &mut |done, total| {
            if shown && (done % 100 == 0 || done == total) {
                crate::progress::line(done, total, "images detected");
            }
        },
    )?;
    Ok(())
}
