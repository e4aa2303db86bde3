//! `eyegate watch`: the watchdog's method over a sequence of frames, a JSON line per event.

use std::path::PathBuf;

use calibration::Calibration;
use eyewatch::{EyeWatch, Settings};
use messages::CameraId;

#[derive(clap::Args, Debug)]
pub struct WatchArgs {
    /// The rig's calibration file (for the eye's magnification; nominal without it).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Which camera took the frames.
    #[arg(long, default_value = "left")]
    camera: CameraId,
    /// The frames' rate.
    #[arg(long, default_value_t = 224.0)]
    fps: f64,
    /// A line for every frame, not only for events and changes of eye state.
    #[arg(long)]
    all: bool,
    /// Images or folders of images (8-bit PGM; folders are expanded to their .pgm files in
    /// name order), consecutive frames.
    #[arg(required = true)]
    images: Vec<PathBuf>,
}

pub fn run(args: WatchArgs) -> anyhow::Result<()> {
    if !(args.fps > 0.0) {
        anyhow::bail!("--fps must be positive");
    }
    let calibration = args
        .calibration
        .as_deref()
        .map(Calibration::load)
        .transpose()?;
    let images = imaging::expand(&args.images)?;
    let first = imaging::read_pgm(&images[0])?;
    let settings = Settings {
        frame_period_s: 1.0 / args.fps,
        px_per_mm: calibration
            .as_ref()
            .and_then(|c| eyewatch::px_per_mm(c, args.camera.index()))
            .unwrap_or(Settings::default().px_per_mm),
        ..Settings::default()
    };
    let mut watch = EyeWatch::new(settings, first.width, first.height);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let lines = eyewatch::offline::run(&mut watch, &images, args.all, &mut out)?;
    eprintln!("watched {} frames, {lines} lines", images.len());
    Ok(())
}
