//! `beamsim`: stands in for the beam delivery system. It consumes `gate` and applies the
//! dead-man rule (no unexpired, authentic ENABLE = beam off), logging every switch with its
//! latency.

use clap::Parser;

use nodekit::{NodeArgs, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate beam simulator: the dead-man consumer of the gate (needs --key and --trust)"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.key.is_none() || cli.node.trust.is_none() {
        anyhow::bail!("beamsim needs --key and --trust (the launch file's `keys`)");
    }
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context =
        nodekit::NodeContext::open_trusting(&cli.node, "beamsim", beam::node::arbiter_only)?;
    beam::node::serve(&context, &shutdown, None, |_, _| Ok(()), String::new)
}
