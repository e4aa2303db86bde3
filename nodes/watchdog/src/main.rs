//! `watchdog`: blinks, fast eye motion and camera stalls from the frames themselves, by a
//! method independent of the detector (docs/design.md §2: a detector bug must not blind it too).

mod node;

use clap::Parser;

use nodekit::{NodeArgs, NodeContext, Shutdown};
use transport::Aoi;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate watchdog node: blinks, saccades and stalls from both cameras"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Nominal frame period in ms: a camera silent for two periods is reported stalled.
    #[arg(long, default_value_t = 1000.0 / 224.0)]
    frame_period_ms: f64,
    /// The cameras' area of interest (must match the camera nodes' `--aoi`).
    #[arg(long, default_value = "1280x1024")]
    aoi: Aoi,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "watchdog")?;
    node::run(&context, cli.frame_period_ms, cli.aoi, shutdown)
}
