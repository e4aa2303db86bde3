//! `beamsim`: stands in for the beam delivery system. It consumes `gate` and applies the
//! dead-man rule (no unexpired, authentic ENABLE = beam off), logging every switch with its
//! latency.

use clap::Parser;

use nodekit::{NodeArgs, NodeContext, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate beam simulator: the dead-man consumer of the gate (needs --keys DIR with gate.key)"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.keys.is_none() {
        anyhow::bail!("beamsim needs --keys DIR (the launch file's `keys`) for gate.key");
    }
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "beamsim")?;
    beamsim::node::serve(&context, &shutdown, |_, _| Ok(()), String::new)
}
