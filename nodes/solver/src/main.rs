//! `solver`: pairs both cameras' features by frame_id and publishes the eye pose.
//! `eyegate solve` runs the same method over `eyegate detect` output.

mod node;

use anyhow::Context;
use clap::Parser;

use calibration::plan::Plan;
use gaze::solve::{Settings, Solver};
use nodekit::{NodeArgs, NodeContext, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate gaze solver node: stereo eye pose from both detectors"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let settings = match &cli.node.plan {
        Some(path) => Settings::for_plan(&Plan::load(path)?),
        None => Settings::default(),
    };
    if cli.node.check_args {
        if cli.node.calibration.is_none() {
            anyhow::bail!("the solver needs --calibration (the launch file's `calibration`)");
        }
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "solver")?;
    let calibration = context
        .calibration
        .as_ref()
        .context("the solver needs --calibration (the launch file's `calibration`)")?;
    let solver = Solver::new(calibration, settings);
    node::run(&context, solver, shutdown)
}
