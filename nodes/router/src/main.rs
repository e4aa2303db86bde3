//! `router`: the room's Zenoh router, a process of its own. Every node of the host is a
//! client of it, so it carries the gating path: it runs at the launch file's real-time
//! priority and links only the transport (no OpenCV, no camera driver, no tools).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use messages::{Names, Room};
use nodekit::Shutdown;
use transport::{Bus, BusConfig, Identity, TlsFiles, ZenohMode};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate router: the room's Zenoh router (started by `eyegate launch`)"
)]
struct Cli {
    /// The room (for the log lines; the router forwards every key).
    #[arg(long)]
    room: String,
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7447 and, for other hosts' processes,
    /// tls/10.77.1.1:7448 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Other hosts' routers to join (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// The clinic's CA (PEM): the only root its mutual-TLS links (`tls/` endpoints) trust.
    #[arg(long, requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// This host's certificate (PEM), shown to the hosts it links to and that link to it.
    #[arg(long, requires_all = ["tls_ca", "tls_key"])]
    tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM).
    #[arg(long, requires_all = ["tls_ca", "tls_cert"])]
    tls_key: Option<PathBuf>,
    /// Other hosts' processes join it (its `tls/` endpoints): a silent link is closed
    /// within a second. Their links are not low-latency (Zenoh negotiates that only when
    /// both ends offer it), so it queues and drops what a cut link cannot take.
    #[arg(long)]
    remote_links: bool,
    /// The users this router admits, one `user:password` a line (mode 600; written by the
    /// launcher from the room's keys): with it, a link without a known user is refused.
    #[arg(long, value_name = "FILE", requires = "rules")]
    users: Option<PathBuf>,
    /// What each user and each linked host may do (JSON: Zenoh's `access_control`,
    /// `low_pass_filter` and `downsampling`; written by the launcher, `eyegate access`
    /// shows it): everything else is denied.
    #[arg(long, value_name = "FILE", requires = "users")]
    rules: Option<PathBuf>,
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
    transport::zenoh_log();
    let policy = match (cli.users, cli.rules) {
        (Some(users), Some(rules)) => Some(transport::RouterPolicy { users, rules }),
        _ => None,
    };
    let shutdown = Shutdown::install();
    let _bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Router,
            listen: cli.listen.clone(),
            connect: cli.connect.clone(),
            low_latency: true,
            tls: match (cli.tls_ca, cli.tls_cert, cli.tls_key) {
                (Some(ca), Some(cert), Some(key)) => Some(TlsFiles { ca, cert, key }),
                _ => None,
            },
            remote_links: cli.remote_links,
            credentials: None,
            policy,
            receive_buffer: None,
        },
        Names::new(room),
        Identity::default(),
    )
    .with_context(|| format!("room {}: the router's Zenoh session", cli.room))?;
    eprintln!(
        "routing room {} on {}{}",
        cli.room,
        if cli.listen.is_empty() {
            "no endpoint of its own".to_owned()
        } else {
            cli.listen.join(", ")
        },
        if cli.connect.is_empty() {
            String::new()
        } else {
            format!(", joining {}", cli.connect.join(", "))
        }
    );
    while !shutdown.requested() {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}
