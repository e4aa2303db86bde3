//! `eyegate`: the one user-facing command. `eyegate launch <file>` runs a launch file's nodes
//! of this host, supervises them and stops them cleanly; the other verbs calibrate, run the
//! methods offline, and inspect, play and re-process recordings (`eyegate --help`).

mod access;
mod commands;
mod keys;
mod launchfile;
mod password;
mod pki;
mod progress;
mod stages;

use std::process::ExitCode;

use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    name = "eyegate",
    version,
    about = "eyegate: stereo eye tracking that gates a proton beam"
)]
struct Cli {
    #[command(subcommand)]
    command: commands::Command,
}

fn main() -> ExitCode {
    match Cli::parse().command.run() {
        Ok(code) => code,
        Err(error) => {
            eprintln!("eyegate: {error:#}");
            ExitCode::from(2)
        }
    }
}
