//! `eyegate cameras list|capture`: the cameras this host sees, and stereo pairs of a running
//! graph's cameras for calibration.

mod capture;
mod list;

use std::process::ExitCode;

use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum CamerasCommand {
    /// The GenICam cameras (GigE Vision, USB3 Vision) this host sees: device id, vendor,
    /// model, serial number, interface, address.
    List,
    /// Save synchronised stereo pairs of a running graph's cameras (same host) into a dated
    /// folder of left/ and right/ PGM images, for `eyegate calibrate cameras --images`.
    Capture(capture::CaptureArgs),
}

pub fn run(command: &CamerasCommand) -> anyhow::Result<ExitCode> {
    match command {
        CamerasCommand::List => list::run(),
        CamerasCommand::Capture(args) => capture::run(args),
    }
}
