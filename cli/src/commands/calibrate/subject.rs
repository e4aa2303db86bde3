//! `eyegate calibrate subject`: the subject's visual axis (and optionally R, K) from
//! fixations on known targets, so point of gaze can be reported beside the optic axis.
//! Never required for gating.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;

use calibration::subject::Targets;
use calibration::{Calibration, EyeParameters};
use calibrator::image::Gray;
use calibrator::subject::{self, Fixation};
use gaze::solve::{OpticsSource, OpticsWindow, Settings, Solver};
use messages::CameraId;

#[derive(Args, Debug)]
pub struct SubjectArgs {
    /// The rig's calibration file (cameras and LEDs).
    #[arg(long)]
    pub calibration: PathBuf,
    /// A folder with left/ and right/ images of the eye on the targets.
    #[arg(long)]
    pub images: PathBuf,
    /// The targets file: each target's position (mm, world) and its images (default:
    /// targets.toml in --images).
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Also measure the subject's corneal radius R and pupil distance K and write them
    /// (the solver otherwise learns them during treatment).
    #[arg(long)]
    pub optics: bool,
    /// The calibration file to write (default: update --calibration in place).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The thesis's Table 5-2 (40 measurements per gaze direction of a real subject): the
/// standard deviation of the gaze's angle to the y-z, z-x and x-y planes, degrees.
pub const THESIS_TABLE_5_2: [[f64; 3]; 9] = [
    [0.4186, 0.5287, 0.5735],
    [0.3149, 0.2722, 0.3150],
    [0.3587, 0.2652, 0.2070],
    [0.6917, 0.5557, 0.4224],
    [0.7885, 0.7489, 0.6279],
    [0.5348, 0.5015, 0.2680],
    [0.8499, 0.5433, 0.6087],
    [0.8038, 0.4280, 0.4057],
    [0.3532, 0.3447, 0.3936],
];
pub const THESIS_MEAN: [f64; 3] = [0.5682, 0.4653, 0.4247];

/// The targets' standard deviations to the y-z, z-x and x-y planes, averaged over the
/// targets (the row the thesis gives as [`THESIS_MEAN`]).
pub fn mean_std_planes(targets: &[subject::TargetFit]) -> [f64; 3] {
    let n = targets.len().max(1) as f64;
    [0, 1, 2].map(|plane| targets.iter().map(|t| t.std_plane_deg[plane]).sum::<f64>() / n)
}

/// Per target, the visual axis's mean error and its spread to the three planes, with the
/// thesis's figures for the same target number beside them.
pub fn accuracy_table(targets: &[subject::TargetFit]) -> String {
    let mut out = String::from(
        "nine-point accuracy (the thesis's Table 5-2 beside: std of the angle to the y-z, z-x, x-y planes)\n\
         target  samples  mean error h, v (deg)   std y-z, z-x, x-y (deg)       thesis y-z, z-x, x-y\n",
    );
    for (i, t) in targets.iter().enumerate() {
        let thesis = THESIS_TABLE_5_2
            .get(i)
            .map(|r| format!("{:.4} {:.4} {:.4}", r[0], r[1], r[2]))
            .unwrap_or_default();
        out.push_str(&format!(
            "{:<7} {:>7}  {:>+9.4} {:>+9.4}     {:.4} {:.4} {:.4}        {thesis}\n",
            t.target,
            t.samples,
            t.mean_error_deg[0],
            t.mean_error_deg[1],
            t.std_plane_deg[0],
            t.std_plane_deg[1],
            t.std_plane_deg[2],
        ));
    }
    let mean = mean_std_planes(targets);
    out.push_str(&format!(
        "mean                                       {:.4} {:.4} {:.4}        {:.4} {:.4} {:.4}\n",
        mean[0], mean[1], mean[2], THESIS_MEAN[0], THESIS_MEAN[1], THESIS_MEAN[2],
    ));
    out
}

/// The subject measured from fixations on the targets: the visual axis per target and over
/// all, and the solver that learnt their optics on the way.
pub struct Measured {
    pub result: subject::SubjectResult,
    pub solver: Solver,
}

/// Detects and solves every image of `targets` (in `images`/left and /right) with the rig's
/// `calibration`, and fits the subject's visual axis to the fixations.
pub fn measure(
    calibration: &Calibration,
    images: &std::path::Path,
    targets: &Targets,
) -> anyhow::Result<Measured> {
    // Measuring the subject: the rig's calibration without an earlier subject's optics.
    let mut rig_only = calibration.clone();
    rig_only.eye = None;
    let settings = Settings {
        estimate_optics: Some(OpticsWindow {
            every: 1,
            min: 8,
            ..OpticsWindow::default()
        }),
        ..Settings::default()
    };
    let mut solver = Solver::new(&rig_only, settings);
    let mut detectors = [0, 1]
        .map(|camera| pupil::Detector::new(pupil::Settings::default(), Some(&rig_only), camera));
    // The solver wants the eye's torsion, which wants an iris reference: the first frame.
    for d in detectors.iter_mut() {
        d.set_reference();
    }
    let total: usize = targets.targets.iter().map(|t| t.images.len()).sum();
    let mut done = 0;
    let mut frame_id = 0u64;
    let mut fixations = Vec::new();
    let mut refused = Vec::new();
    for target in &targets.targets {
        for d in detectors.iter_mut() {
            d.lose_track();
        }
        let mut samples = Vec::new();
        for image in &target.images {
            super::progress(done, total, image);
            let mut both = Vec::with_capacity(2);
            for (camera, side) in [(CameraId::Left, "left"), (CameraId::Right, "right")] {
                let path = images.join(side).join(image);
                let gray = Gray::read(&path)?;
                let view = pupil::Image::new(&gray.pixels, gray.width, gray.height)
                    .ok_or_else(|| anyhow::anyhow!("{}: image too small", path.display()))?;
                let index = usize::from(camera == CameraId::Right);
                both.push(
                    detectors[index]
                        .detect(&view, [0.0, 0.0])
                        .offline_features(camera, frame_id),
                );
            }
            match solver.solve(&both[0], &both[1]) {
                Ok((s, _)) => samples.push((
                    s.pose.cornea_centre.into(),
                    s.pose.optic_axis.into_inner().into(),
                )),
                Err(reason) => refused.push(format!("{image}: {reason:?}")),
            }
            solver.learn();
            frame_id += 1;
            done += 1;
        }
        fixations.push(Fixation {
            target: target.name.clone(),
            target_mm: target.position_mm,
            samples,
        });
    }
    super::progress(total, total, "frames solved");
    for r in &refused {
        eprintln!("not solved: {r}");
    }
    Ok(Measured {
        result: subject::estimate(&fixations)?,
        solver,
    })
}

pub fn run(args: &SubjectArgs) -> anyhow::Result<()> {
    let mut calibration = Calibration::load(&args.calibration)?;
    let targets_path = args
        .targets
        .clone()
        .unwrap_or_else(|| args.images.join("targets.toml"));
    let targets = Targets::load(&targets_path)?;
    let Measured { result, solver } = measure(&calibration, &args.images, &targets)?;
    println!("target  samples  own alpha, beta (deg)   point of gaze error");
    for t in &result.targets {
        println!(
            "{:<7} {:>7}  {:>+8.3} {:>+8.3}        {:.2} mm ({:.3} deg)",
            t.target, t.samples, t.offset_deg[0], t.offset_deg[1], t.error_mm, t.error_deg
        );
    }
    print!("{}", accuracy_table(&result.targets));
    let [a, b] = result.axis.offset_deg;
    println!(
        "visual axis: alpha {a:+.3} ± {:.3} deg, beta {b:+.3} ± {:.3} deg (± = standard error over {} targets)",
        result.sigma_deg[0],
        result.sigma_deg[1],
        result.targets.len()
    );
    let mut header = format!(
        "# eyegate calibrate subject: alpha {a:+.3} ± {:.3}, beta {b:+.3} ± {:.3} deg from {} targets.\n",
        result.sigma_deg[0],
        result.sigma_deg[1],
        result.targets.len()
    );
    calibration.subject = Some(result.axis);
    if args.optics {
        let (optics, source) = solver.optics();
        let OpticsSource::Window(estimates) = source else {
            bail!(
                "R and K could not be measured: too few fixations where the cameras' planes \
                 meet at 20 degrees or more (the visual axis was; run without --optics)"
            );
        };
        println!(
            "subject optics: R {:.3} mm, K {:.3} mm (median of {estimates} estimates)",
            optics.cornea_radius_mm, optics.pupil_to_cornea_mm
        );
        header.push_str(&format!(
            "# subject optics: R {:.3} mm, K {:.3} mm from {estimates} estimates.\n",
            optics.cornea_radius_mm, optics.pupil_to_cornea_mm
        ));
        calibration.eye = Some(EyeParameters {
            cornea_radius_mm: optics.cornea_radius_mm,
            pupil_to_cornea_centre_mm: optics.pupil_to_cornea_mm,
            refractive_index: optics.refractive_index,
        });
    }
    let kept = super::earlier_notes(
        &args.calibration,
        &["# eyegate calibrate subject", "# subject optics"],
    );
    let out = args.out.clone().unwrap_or_else(|| args.calibration.clone());
    super::write_calibration(&out, &format!("{kept}{header}"), &calibration)
}
