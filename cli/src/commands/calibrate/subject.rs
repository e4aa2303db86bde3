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

pub fn run(args: &SubjectArgs) -> anyhow::Result<()> {
    let mut calibration = Calibration::load(&args.calibration)?;
    let targets_path = args
        .targets
        .clone()
        .unwrap_or_else(|| args.images.join("targets.toml"));
    let targets = Targets::load(&targets_path)?;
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
                let path = args.images.join(side).join(image);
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
    let result = subject::estimate(&fixations)?;
    println!("target  samples  own alpha, beta (deg)   point of gaze error");
    for t in &result.targets {
        println!(
            "{:<7} {:>7}  {:>+8.3} {:>+8.3}        {:.2} mm ({:.3} deg)",
            t.target, t.samples, t.offset_deg[0], t.offset_deg[1], t.error_mm, t.error_deg
        );
    }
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
