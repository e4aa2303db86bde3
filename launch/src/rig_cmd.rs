//! `eyegate rig render`: frames of a scenario for both cameras, their ground truth and the
//! rig's calibration, written to a folder for tests, benchmarks and detector evaluation.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use rig::{Rig, SensorSettings};

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Built-in scenario name (treatment, fixation, saccades, blinks, pursuit, half_closed,
    /// head_shift, torsion, dilation) or a scenario .toml file.
    #[arg(long, default_value = "treatment")]
    pub scenario: String,
    /// Number of frames to write for each camera.
    #[arg(long, default_value_t = 100)]
    pub frames: u64,
    /// Scenario time of the first frame, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub start_s: f64,
    /// Frame rate: frame i is at start + i / fps.
    #[arg(long, default_value_t = 224.0)]
    pub fps: f64,
    #[arg(long, default_value_t = 2000)]
    pub exposure_us: u32,
    /// Sensor noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No shot or read noise (exact pictures for physics checks).
    #[arg(long)]
    pub noiseless: bool,
    /// Output folder (created): left/, right/ (PGM), truth.jsonl, calibration.toml.
    #[arg(long)]
    pub out: PathBuf,
}

use imaging::write_pgm;

pub fn render(args: &RenderArgs) -> anyhow::Result<()> {
    if !(args.fps > 0.0) {
        anyhow::bail!("--fps must be positive");
    }
    let rig = Rig::load(&args.scenario)?;
    let calibration = prepare_out(&args.out, &rig.layout)?;
    let sensor = sensor_settings(args.noiseless);
    // Brightness scales with the exposure time (2 ms is the rig's nominal exposure).
    let sensor = SensorSettings {
        gain: f64::from(args.exposure_us) / 2000.0,
        ..sensor
    };
    let mut renderers = [
        rig.renderer(0, sensor, args.seed),
        rig.renderer(1, sensor, args.seed),
    ];
    let (w, h) = (1280usize, 1024usize);
    let mut pixels = vec![0u8; w * h];
    let truth_path = args.out.join("truth.jsonl");
    let mut truth = std::io::BufWriter::new(
        std::fs::File::create(&truth_path)
            .with_context(|| format!("creating {}", truth_path.display()))?,
    );
    let exposure_s = f64::from(args.exposure_us) * 1e-6;
    let started = std::time::Instant::now();
    for i in 0..args.frames {
        let t = args.start_s + i as f64 / args.fps;
        let states = rig.exposure_states(t, exposure_s);
        for (camera, renderer) in renderers.iter_mut().enumerate() {
            renderer.render(&states, i, &mut pixels);
            let name = if camera == 0 { "left" } else { "right" };
            write_pgm(
                &args.out.join(name).join(format!("{i:06}.pgm")),
                w,
                h,
                &pixels,
            )?;
        }
        serde_json::to_writer(&mut truth, &rig.truth(i, t))?;
        truth.write_all(b"\n")?;
        if (i + 1) % 50 == 0 || i + 1 == args.frames {
            eprint!(
                "\rrendered {}/{} stereo frames ({:.0} per second)",
                i + 1,
                args.frames,
                (i + 1) as f64 / started.elapsed().as_secs_f64()
            );
        }
    }
    truth.flush()?;
    eprintln!(
        "\nwrote {} frames per camera, truth.jsonl and calibration.toml (id {}) to {}",
        args.frames,
        calibration.id(),
        args.out.display()
    );
    Ok(())
}

pub fn calibration(layout: &str) -> anyhow::Result<()> {
    let layout = rig::Layout::named(layout).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown layout {layout:?}; known: {}",
            rig::Layout::NAMES.join(", ")
        )
    })?;
    let calibration = layout.calibration();
    print!(
        "# True calibration of the synthetic rig's {:?} layout (id {}).\n{}",
        layout.name,
        calibration.id(),
        calibration.to_toml()
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct SceneArgs {
    /// Rig layout: default or thesis.
    #[arg(long, default_value = "default")]
    pub layout: String,
    /// Number of checkerboard poses (checkerboard scene only).
    #[arg(long, default_value_t = 18)]
    pub views: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub noiseless: bool,
    /// Output folder (created): left/, right/ (PGM), truth.json, calibration.toml.
    #[arg(long)]
    pub out: PathBuf,
}

fn scene_setup(args: &SceneArgs) -> anyhow::Result<(rig::Layout, SensorSettings)> {
    let layout = rig::Layout::named(&args.layout).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown layout {:?}; known: {}",
            args.layout,
            rig::Layout::NAMES.join(", ")
        )
    })?;
    prepare_out(&args.out, &layout)?;
    Ok((layout, sensor_settings(args.noiseless)))
}

/// Creates `out/left`, `out/right` and writes the layout's true calibration beside them.
fn prepare_out(out: &Path, layout: &rig::Layout) -> anyhow::Result<calibration::Calibration> {
    for camera in ["left", "right"] {
        std::fs::create_dir_all(out.join(camera))
            .with_context(|| format!("creating {}", out.join(camera).display()))?;
    }
    let calibration = layout.calibration();
    let path = out.join("calibration.toml");
    std::fs::write(&path, calibration.to_toml())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(calibration)
}

fn sensor_settings(noiseless: bool) -> SensorSettings {
    if noiseless {
        SensorSettings::noiseless()
    } else {
        SensorSettings::default()
    }
}

/// Checkerboard views for camera calibration (Zhang + stereo).
pub fn checkerboard(args: &SceneArgs) -> anyhow::Result<()> {
    let (layout, sensor) = scene_setup(args)?;
    let board = rig::scenes::Board::THESIS;
    let views = rig::scenes::checkerboard_views(&layout, &board, args.views, args.seed);
    if views.len() < args.views {
        anyhow::bail!(
            "found only {} board poses that both cameras see whole",
            views.len()
        );
    }
    for (i, view) in views.iter().enumerate() {
        for (camera, name) in ["left", "right"].iter().enumerate() {
            let pixels = rig::scenes::render_board_view(
                &layout,
                &board,
                view,
                camera,
                sensor,
                noise_stream(args.seed, i, camera),
            );
            write_pgm(
                &args.out.join(name).join(format!("view_{i:02}.pgm")),
                1280,
                1024,
                &pixels,
            )?;
        }
        eprint!("\rrendered {}/{} checkerboard views", i + 1, views.len());
    }
    let truth = serde_json::json!({ "board": board, "views": views });
    std::fs::write(
        args.out.join("truth.json"),
        serde_json::to_string_pretty(&truth)?,
    )?;
    eprintln!(
        "\nwrote {} views, truth.json and calibration.toml to {}",
        views.len(),
        args.out.display()
    );
    Ok(())
}

/// The mirror scene for the LED positions: one view per LED.
pub fn mirror(args: &SceneArgs) -> anyhow::Result<()> {
    let (layout, sensor) = scene_setup(args)?;
    let views = rig::scenes::mirror_views(&layout);
    for (i, view) in views.iter().enumerate() {
        for (camera, name) in ["left", "right"].iter().enumerate() {
            let pixels = rig::scenes::render_mirror_view(
                &layout,
                view,
                camera,
                sensor,
                noise_stream(args.seed, i, camera),
            );
            write_pgm(
                &args.out.join(name).join(format!("led{}.pgm", view.led + 1)),
                1280,
                1024,
                &pixels,
            )?;
        }
    }
    let truth = serde_json::json!({ "views": views });
    std::fs::write(
        args.out.join("truth.json"),
        serde_json::to_string_pretty(&truth)?,
    )?;
    // What a physicist knows without the images: which image shows which LED, and the housing
    // board's size and pose from the rig's drawing.
    let scene = calibrator::leds::MirrorScene {
        views: views
            .iter()
            .map(|v| calibrator::leds::MirrorViewSpec {
                led: format!("led{}", v.led + 1),
                image: format!("led{}.pgm", v.led + 1),
                board: calibrator::board::BoardSpec {
                    inner_corners: v.board.inner_corners,
                    square_mm: v.board.square_mm,
                },
                board_pose: calibrator::leds::BoardPose {
                    rotation: v.board_pose.rotation,
                    origin_mm: v.board_pose.origin_mm,
                },
            })
            .collect(),
    };
    let scene_path = args.out.join("mirror.toml");
    std::fs::write(
        &scene_path,
        format!(
            "# The mirror scene of `eyegate calibrate leds`: per view, the LED it shows, the image\n\
             # name (in left/ and right/) and the housing board's known pose (world = left camera).\n{}",
            scene.to_toml()
        ),
    )
    .with_context(|| format!("writing {}", scene_path.display()))?;
    eprintln!(
        "wrote {} mirror views, mirror.toml, truth.json and calibration.toml to {}",
        views.len(),
        args.out.display()
    );
    Ok(())
}

fn noise_stream(seed: u64, view: usize, camera: usize) -> u64 {
    seed.wrapping_mul(1_000_003) ^ ((view as u64) << 8) ^ camera as u64
}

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
pub fn subject(args: &SubjectArgs) -> anyhow::Result<()> {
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
