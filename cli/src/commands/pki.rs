//! `eyegate pki init|issue`: a lab CA and the hosts' certificates for the clinic's links.

use std::net::IpAddr;
use std::path::PathBuf;

use clap::Subcommand;

use crate::pki::{self, PkiDir};

#[derive(Subcommand, Debug)]
pub enum PkiCommand {
    /// Make a lab CA in DIR (ca.pem, and ca.key with mode 600: keep it off the clinic's
    /// hosts once their certificates are issued). A hospital's own CA can be used instead:
    /// the launch file only names PEM files (docs/clinic.md).
    Init {
        dir: PathBuf,
        /// The CA's common name.
        #[arg(long, default_value = "eyegate lab CA")]
        name: String,
        /// Days the CA is valid.
        #[arg(long, default_value_t = 3650)]
        days: u32,
    },
    /// Issue a host's certificate from DIR's CA: DIR/<name>.pem and DIR/<name>.key (mode
    /// 600), valid as server and as client, naming every address other hosts dial it at.
    Issue {
        dir: PathBuf,
        /// The host's name, as in the launch file's [hosts.<name>].
        #[arg(long)]
        name: String,
        /// An IP address other hosts dial this host at (repeatable).
        #[arg(long = "ip", value_name = "ADDRESS")]
        ips: Vec<IpAddr>,
        /// A DNS name other hosts dial this host at (repeatable).
        #[arg(long = "dns", value_name = "NAME")]
        dns: Vec<String>,
        /// Days the certificate is valid; a link closes when it expires.
        #[arg(long, default_value_t = 397)]
        days: u32,
    },
}

pub fn run(command: &PkiCommand) -> anyhow::Result<()> {
    match command {
        PkiCommand::Init { dir, name, days } => {
            let dir = PkiDir(dir.clone());
            pki::init(&dir, name, *days)?;
            println!(
                "{}: the CA {name:?}, valid {days} days; its key {} (mode 600)",
                dir.ca().display(),
                dir.ca_key().display()
            );
        }
        PkiCommand::Issue {
            dir,
            name,
            ips,
            dns,
            days,
        } => {
            let dir = PkiDir(dir.clone());
            pki::issue(&dir, name, ips, dns, *days)?;
            let names: Vec<String> = ips
                .iter()
                .map(ToString::to_string)
                .chain(dns.iter().cloned())
                .collect();
            println!(
                "{}: host {name}, names {}, valid {days} days; its key {} (mode 600)",
                dir.cert(name).display(),
                names.join(", "),
                dir.key(name).display()
            );
        }
    }
    Ok(())
}
