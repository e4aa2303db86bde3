//! `router`: the room's Zenoh router, a process of its own. Every node of the host is a
//! client of it, so it carries the gating path: it runs at the launch file's real-time
//! priority and links only the transport (no OpenCV, no camera driver, no tools).

use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use messages::{Names, Room};
use nodekit::Shutdown;
use transport::{Bus, BusConfig, Identity, ZenohMode};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate router: the room's Zenoh router (started by `eyegate launch`)"
)]
struct Cli {
    /// The room (for the log lines; the router forwards every key).
    #[arg(long)]
    room: String,
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long, required = true)]
    listen: Vec<String>,
    /// Other hosts' routers to join (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Check the arguments and exit.
    #[arg(long)]
    check_args: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.check_args {
        return Ok(());
    }
    let room = Room::new(&cli.room).with_context(|| format!("--room {:?}", cli.room))?;
    let shutdown = Shutdown::install();
    let _bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Router,
            listen: cli.listen.clone(),
            connect: cli.connect.clone(),
            low_latency: true,
        },
        Names::new(room),
        Identity::default(),
    )
    .with_context(|| format!("room {}: the router's Zenoh session", cli.room))?;
    eprintln!("routing room {} on {}", cli.room, cli.listen.join(", "));
    while !shutdown.requested() {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}
