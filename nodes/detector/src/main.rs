//! `detector`: one camera's frames in (iceoryx2), pupil, glints and torsion out (Zenoh).
//! `eyegate detect` runs the same method over image files.

mod node;
mod pace;

use clap::Parser;

use messages::CameraId;
use nodekit::{NodeArgs, NodeContext, Shutdown};
use transport::Aoi;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate detector node: pupil, glints and iris torsion of one camera's frames"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Which camera's frames to process.
    #[arg(long)]
    camera: CameraId,
    /// The camera's area of interest (must match the camera node's `--aoi`).
    #[arg(long, default_value = "1280x1024")]
    aoi: Aoi,
    /// Previews for the control room on `preview/<cam>` per second (0: none).
    #[arg(long, default_value_t = 10.0)]
    preview_hz: f64,
    /// Full-frame pixels per preview pixel (each side).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=32))]
    preview_scale: u32,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, &format!("detector-{}", cli.camera))?;
    let config = node::Config {
        camera: cli.camera,
        aoi: cli.aoi,
        preview_hz: cli.preview_hz,
        preview_scale: cli.preview_scale as usize,
    };
    node::run(&context, &config, shutdown)
}
