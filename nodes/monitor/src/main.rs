//! `monitor`: the control room's live web page of the room (docs/design.md §2, §6). Reads the room
//! over Zenoh only, so it runs on a control-room PC as well as beside the cameras.

mod feed;
mod node;
mod review;
mod web;

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;

use nodekit::{NodeArgs, NodeContext, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate monitor: the control room's live web page of the gate, the eye images, \
             the plots and the nodes' health, and the review of recordings",
    long_about = "eyegate monitor: the control room's live web page of the gate, the eye \
                  images, the plots and the nodes' health, and the review of recordings.\n\n\
                  The page is read-only. An operator of the room's trust file signs in with \
                  their name and their own key (keys/operators/<name>.key), held for the \
                  session only, and can then arm, disarm, set the reference and reset a \
                  latched fault; each command is signed as that operator and every action \
                  is published as an event."
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Address of the web page: loopback by default; a clinic's launch file names the
    /// control-room address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// The folder of recordings the page can review.
    #[arg(long, default_value = "recordings")]
    recordings: PathBuf,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "monitor")?;
    node::run(&context, cli.http, cli.recordings, shutdown)
}
