//! `eyegate sensitivity`: the sensitivity report of a rig (thesis ch. 5).

mod report;

use std::path::PathBuf;

use anyhow::Context;

use calibration::Calibration;
use gaze::stereo::Vec3;

/// The sensitivity report of a rig (thesis ch. 5): κ(M2), θ and the amplification factors,
/// Monte-Carlo σ(‖c‖) and optic-axis error against perturbations of each LED and camera
/// coordinate, and the optic-axis error (linear and refined) against the gaze's elevation out
/// of the cameras' baseline plane. Prints the figures and writes the curves as SVG.
#[derive(clap::Args, Debug)]
pub struct SensitivityArgs {
    /// A rig layout of the synthetic rig (default, thesis): its calibration, eye and
    /// fixation light.
    #[arg(long, conflicts_with = "calibration")]
    layout: Option<String>,
    /// A calibration file; the eye where the cameras' axes meet.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Where the patient looks (the fixation light), world mm, e.g. 50,80,0; default: the
    /// layout's light, or midway between the cameras with --calibration (in their baseline
    /// plane: the linear method's worst case).
    #[arg(long, value_delimiter = ',')]
    fixation_mm: Option<Vec<f64>>,
    /// Pixel noise of the image points for the elevation curve.
    #[arg(long, default_value_t = 0.05)]
    noise_px: f64,
    /// Monte-Carlo trials per point.
    #[arg(long, default_value_t = 500)]
    trials: usize,
    /// Where to write the curves.
    #[arg(long, default_value = "sensitivity.svg")]
    out: PathBuf,
}

pub fn run(args: SensitivityArgs) -> anyhow::Result<()> {
    let (calibration, eye, fixation, title) = match (args.layout, args.calibration) {
        (Some(name), None) => {
            let layout = rig::Layout::named(&name).with_context(|| {
                format!("--layout {name:?}: the layouts are default and thesis")
            })?;
            (
                layout.calibration(),
                layout.eye_centre.coords,
                layout.fixation.coords,
                format!("eyegate sensitivity: rig layout {name}"),
            )
        }
        (None, Some(path)) => {
            let calibration = Calibration::load(&path)?;
            let eye = calibration
                .axes_meet_mm(0)
                .context("the cameras' axes do not meet in front of them: no eye position")?;
            let midway = (Vec3::from(calibration.cameras.left.centre_mm())
                + Vec3::from(calibration.cameras.right.centre_mm()))
                / 2.0;
            (
                calibration,
                Vec3::from(eye),
                midway,
                format!("eyegate sensitivity: {}", path.display()),
            )
        }
        _ => anyhow::bail!("give --layout NAME or --calibration FILE"),
    };
    let fixation = match args.fixation_mm.as_deref() {
        None => fixation,
        Some([x, y, z]) => Vec3::new(*x, *y, *z),
        Some(other) => anyhow::bail!("--fixation-mm takes x,y,z in mm, not {other:?}"),
    };
    let setup = report::Setup {
        eye_mm: eye,
        gaze: fixation - eye,
        pupil_radius_mm: 2.0,
        pixel_noise_px: args.noise_px,
        trials: args.trials.max(10),
        seed: 1,
    };
    eprintln!(
        "sensitivity: {} Monte-Carlo trials per point ...",
        setup.trials
    );
    let report = report::report(&calibration, &setup)?;
    print!("{}", report.text);
    std::fs::write(&args.out, report::svg(&report, &title))
        .with_context(|| format!("{}", args.out.display()))?;
    eprintln!("curves written to {}", args.out.display());
    Ok(())
}
