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
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; none for a gateway
    /// that only dials).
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
    /// The host's gateway to other hosts: no low-latency links (Zenoh negotiates one only
    /// when both ends offer it), so its links queue and drop, never block; a silent link is
    /// closed within a second.
    #[arg(long)]
    gateway: bool,
    /// The users this router admits, one `user:password` a line (mode 600; written by the
    /// launcher from the room's keys): with it, a link without a known user is refused.
    #[arg(long, value_name = "FILE", requires = "rules")]
    users: Option<PathBuf>,
    /// What each user and each linked host may do (JSON: Zenoh's `access_control`,
    /// `low_pass_filter` and `downsampling`; written by the launcher, `eyegate access`
    /// shows it): everything else is denied.
    #[arg(long, value_name = "FILE", requires = "users")]
    rules: Option<PathBuf>,
    /// This router's own user on the router it joins (a gateway joining its host's router).
    #[arg(long, requires = "password_file")]
    user: Option<String>,
    /// The file holding that user's password (mode 600).
    #[arg(long, value_name = "FILE", requires = "user")]
    password_file: Option<PathBuf>,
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
    transport::zenoh_log_to_stderr();
    let credentials = match (&cli.user, &cli.password_file) {
        (Some(user), Some(file)) => Some(transport::Credentials {
            user: user.clone(),
            password: read_secret(file)?,
        }),
        _ => None,
    };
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
            low_latency: !cli.gateway,
            tls: match (cli.tls_ca, cli.tls_cert, cli.tls_key) {
                (Some(ca), Some(cert), Some(key)) => Some(TlsFiles { ca, cert, key }),
                _ => None,
            },
            gateway: cli.gateway,
            credentials,
            policy,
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

/// A password file's one line (its owner's alone).
fn read_secret(path: &std::path::Path) -> anyhow::Result<String> {
    let secret = nodekit::read_private(path)?.trim().to_owned();
    anyhow::ensure!(!secret.is_empty(), "{}: empty", path.display());
    Ok(secret)
}
