//! `monitor`: the control room's live web page of the room (docs/design.md §2, §6). Reads the room
//! over Zenoh only, so it runs on a control-room PC as well as beside the cameras.

mod feed;
mod flow;
mod node;
mod review;
mod session;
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
                  their name and their own key (keys/operators/<name>.key), or, with \
                  --accounts, their password, which unseals their key; the key is held for \
                  the session only. They can then arm, disarm, set the reference and reset \
                  a latched fault, and run a treatment session from QA to close (the steps \
                  of `eyegate session`, with --session-launch); each command is signed as \
                  that operator and every action is published as an event.\n\n\
                  Off loopback the page is served over HTTPS only (--tls-cert, --tls-key) and \
                  shows nothing of the room until an operator signs in; a sign-in lasts 8 \
                  hours, 5 failed sign-ins of one name pause its sign-in for a minute, and \
                  the feed and the commands answer only the monitor's own page (Origin)."
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Address of the web page: loopback by default; a clinic's launch file names the
    /// control-room address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Serve the page over HTTPS with this certificate (PEM, e.g. the host's from `eyegate
    /// pki issue`): required for an address off loopback.
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM, mode 600).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Operators sign in with their passwords: each one's key sealed under it in this file
    /// (`eyegate keys account`, mode 600; the launcher passes the room's keys/accounts.toml
    /// when there is one). Without it they sign in with their keys.
    #[arg(long, value_name = "FILE")]
    accounts: Option<PathBuf>,
    /// The folder of recordings the page can review.
    #[arg(long, default_value = "recordings")]
    recordings: PathBuf,
    /// The room's launch file: a signed-in operator runs a treatment session from the page
    /// (`eyegate session FILE`, as them). The launcher passes its own.
    #[arg(long, value_name = "FILE")]
    session_launch: Option<PathBuf>,
    /// The `eyegate` command the page's sessions run (default: the one beside this monitor).
    #[arg(long, value_name = "FILE")]
    eyegate: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let tls = cli.tls_cert.zip(cli.tls_key);
    anyhow::ensure!(
        cli.http.ip().is_loopback() || tls.is_some(),
        "--http {}: off loopback the page is served over HTTPS only (--tls-cert, --tls-key)",
        cli.http
    );
    // Read before joining the room: a bad file stops the monitor at once, saying which.
    let accounts = cli
        .accounts
        .as_deref()
        .map(accounts::Accounts::load)
        .transpose()?;
    let shutdown = Shutdown::install();
    let context = NodeContext::open_observer(&cli.node, "monitor")?;
    let eyegate = match cli.eyegate {
        Some(path) => path,
        None => std::env::current_exe()?.with_file_name("eyegate"),
    };
    let sessions = session::Sessions::new(eyegate, cli.session_launch);
    node::run(
        &context,
        cli.http,
        tls,
        accounts,
        cli.recordings,
        sessions,
        shutdown,
    )
}
