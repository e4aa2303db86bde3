//! `camera`: publishes one camera's frames to iceoryx2 shared memory and its state to Zenoh.

mod pacing;
mod sim;

use anyhow::Context;
use clap::Parser;

use messages::CameraId;
use nodekit::{NodeArgs, NodeContext, Shutdown};

#[derive(Parser, Debug)]
#[command(version, about = "eyegate camera node: frames into shared memory at the trigger rate")]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Which camera of the stereo pair.
    #[arg(long)]
    camera: CameraId,
    /// Frame source.
    #[arg(long, value_enum, default_value_t = Backend::Sim)]
    backend: Backend,
    /// Scripted scenario of the synthetic rig.
    #[arg(long, default_value = "treatment")]
    scenario: String,
    /// Trigger rate, frames per second (1 to 1000).
    #[arg(long, default_value_t = 224.0, value_parser = parse_fps)]
    fps: f64,
    /// Exposure time in microseconds.
    #[arg(long, default_value_t = 2000)]
    exposure_us: u32,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Backend {
    /// The synthetic stereo eye rig (no hardware needed).
    Sim,
}

fn parse_fps(text: &str) -> Result<f64, String> {
    let fps: f64 = text.parse().map_err(|_| format!("{text:?} is not a number"))?;
    if (1.0..=1000.0).contains(&fps) {
        Ok(fps)
    } else {
        Err(format!("{fps} is outside 1..=1000 frames per second"))
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let default_name = format!("camera-{}", cli.camera);
    let context = NodeContext::open(&cli.node, &default_name)?;
    let source = sim::SimEye::new(cli.camera, &cli.scenario)
        .with_context(|| format!("camera {}: scenario {:?}", cli.camera, cli.scenario))?;
    pacing::run(
        &context,
        pacing::Settings {
            camera: cli.camera,
            fps: cli.fps,
            exposure_us: cli.exposure_us,
        },
        source,
        shutdown,
    )
}
