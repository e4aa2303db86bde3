//! `eyegate rig subject`: the 9-point fixation scene for the subject calibration.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use imaging::write_pgm;

use super::{prepare_out, sensor_settings};

#[derive(Args, Debug)]
pub struct SubjectArgs {
    /// Rig layout: default or thesis.
    #[arg(long, default_value = "default")]
    pub layout: String,
    /// The subject's visual-axis offset from the optic axis, degrees (alpha toward world +x).
    #[arg(long, default_value_t = 5.0, allow_hyphen_values = true)]
    pub alpha_deg: f64,
    #[arg(long, default_value_t = 1.5, allow_hyphen_values = true)]
    pub beta_deg: f64,
    /// The subject's corneal radius R and pupil-to-cornea-centre distance K, mm.
    #[arg(long, default_value_t = 7.8)]
    pub cornea_radius_mm: f64,
    #[arg(long, default_value_t = 4.2)]
    pub pupil_to_cornea_centre_mm: f64,
    /// Stereo images per target.
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (created): left/, right/ (PGM), targets.toml, truth.json, calibration.toml.
    #[arg(long)]
    pub out: PathBuf,
}

/// The 9-point fixation scene for `eyegate calibrate subject`.
pub fn run(args: &SubjectArgs) -> anyhow::Result<()> {
    use calibration::subject::VisualAxis;
    if args.frames == 0 {
        anyhow::bail!("--frames must be at least 1");
    }
    let axis = VisualAxis {
        offset_deg: [args.alpha_deg, args.beta_deg],
    };
    let eye = rig::scenario::EyeOptions {
        cornea_radius_mm: Some(args.cornea_radius_mm),
        pupil_to_cornea_centre_mm: Some(args.pupil_to_cornea_centre_mm),
        ..Default::default()
    };
    let scene = rig::subject::nine_point(&args.layout, axis, eye, args.frames)?;
    prepare_out(&args.out, &scene.rig.layout)?;
    let sensor = sensor_settings(false);
    let mut renderers = [
        scene.rig.renderer(0, sensor, args.seed),
        scene.rig.renderer(1, sensor, args.seed),
    ];
    let mut pixels = vec![0u8; 1280 * 1024];
    let total = scene.targets.targets.len() * args.frames;
    let mut done = 0;
    for (target, times) in scene.targets.targets.iter().zip(&scene.times_s) {
        for (image, &t) in target.images.iter().zip(times) {
            let states = scene.rig.exposure_states(t, 0.002);
            for (camera, renderer) in renderers.iter_mut().enumerate() {
                renderer.render(&states, done as u64, &mut pixels);
                let name = if camera == 0 { "left" } else { "right" };
                write_pgm(&args.out.join(name).join(image), 1280, 1024, &pixels)?;
            }
            done += 1;
            eprint!("\rrendered {done}/{total} stereo frames");
        }
    }
    let targets_path = args.out.join("targets.toml");
    std::fs::write(
        &targets_path,
        format!(
            "# The fixation targets of `eyegate calibrate subject` (world = left camera frame, mm)\n\
             # and the stereo images of the eye fixating each.\n{}",
            toml::to_string(&scene.targets)?
        ),
    )
    .with_context(|| format!("writing {}", targets_path.display()))?;
    let truth = serde_json::json!({
        "visual_axis_offset_deg": axis.offset_deg,
        "cornea_radius_mm": scene.rig.model.cornea_radius_mm,
        "pupil_to_cornea_centre_mm": scene.rig.model.pupil_to_cornea_centre_mm,
    });
    std::fs::write(
        args.out.join("truth.json"),
        serde_json::to_string_pretty(&truth)?,
    )?;
    eprintln!(
        "\nwrote {} targets x {} stereo frames, targets.toml, truth.json and calibration.toml to {}",
        scene.targets.targets.len(),
        args.frames,
        args.out.display()
    );
    Ok(())
}
