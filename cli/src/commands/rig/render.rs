//! `eyegate rig render`: frames of a scenario for both cameras, their ground truth and the
//! rig's calibration, written to a folder for tests, benchmarks and detector evaluation.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use imaging::write_pgm;
use rig::{Rig, SensorSettings};

use super::{prepare_out, sensor_settings};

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

pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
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
