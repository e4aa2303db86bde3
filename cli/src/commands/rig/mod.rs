//! `eyegate rig render|checkerboard|mirror|subject|calibration`: the synthetic rig's scenes,
//! with their ground truth, for tests, benchmarks and a physicist trying the procedures.

mod calibration;
mod checkerboard;
mod mirror;
mod render;
pub(crate) mod subject;

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};

use rig::SensorSettings;

#[derive(Subcommand, Debug)]
pub enum RigCommand {
    /// Write N frames of a scenario for both cameras (PGM), the ground truth (JSON lines)
    /// and the rig's calibration file to a folder.
    Render(render::RenderArgs),
    /// Checkerboard views (9x6 inner corners, 3.5 mm) for camera calibration, with the
    /// exact corner positions.
    Checkerboard(SceneArgs),
    /// The mirror scene for LED calibration, one view per LED, with its ground truth.
    Mirror(SceneArgs),
    /// The 9-point fixation scene for the subject calibration: images of the eye fixating
    /// nine known targets, the targets file and the subject's truth.
    Subject(subject::SubjectArgs),
    /// Print the true calibration file of a rig layout (default, thesis).
    Calibration {
        #[arg(long, default_value = "default")]
        layout: String,
    },
}

pub fn run(command: &RigCommand) -> anyhow::Result<()> {
    match command {
        RigCommand::Render(args) => render::run(args),
        RigCommand::Checkerboard(args) => checkerboard::run(args),
        RigCommand::Mirror(args) => mirror::run(args),
        RigCommand::Subject(args) => subject::run(args),
        RigCommand::Calibration { layout } => calibration::run(layout),
    }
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
fn prepare_out(out: &Path, layout: &rig::Layout) -> anyhow::Result<::calibration::Calibration> {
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

fn noise_stream(seed: u64, view: usize, camera: usize) -> u64 {
    seed.wrapping_mul(1_000_003) ^ ((view as u64) << 8) ^ camera as u64
}
