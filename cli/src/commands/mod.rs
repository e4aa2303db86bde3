//! The `eyegate` command's verbs, grouped by noun. Each group's shared helpers live inside
//! its group; what several groups need (launch files, keys) is in the crate's root.

pub mod calibrate;
pub mod cameras;
pub mod command;
pub mod detect;
pub mod keys;
pub mod launch;
pub mod pki;
pub mod recording;
pub mod report;
pub mod rig;
pub mod sensitivity;
pub mod session;
pub mod solve;
pub mod watch;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a launch file's nodes on this host until Ctrl-C, SIGTERM or --for.
    Launch(launch::LaunchArgs),
    /// Check a launch file (keys, values, node binaries and their arguments) and exit.
    Check {
        /// The launch file, e.g. launch/sim.toml.
        file: PathBuf,
        /// Check only this host's part (as named by `host = ...` and `[hosts.<name>]`);
        /// without it, every host of the file.
        #[arg(long)]
        host: Option<String>,
    },
    /// Who may do what on the bus: each router's users and hosts and their rights, as the
    /// launcher starts it (everything not listed is denied).
    Access {
        /// The launch file.
        file: PathBuf,
        /// Only this host's routers; without it, every host of the file.
        #[arg(long)]
        host: Option<String>,
        /// Also write each router's users file and rules (mode 600) into DIR, as the
        /// launcher does, for a router run by hand (`router --users ... --rules ...`).
        #[arg(long, value_name = "DIR")]
        write: Option<PathBuf>,
    },
    /// The synthetic eye rig: scenes with their ground truth.
    #[command(subcommand)]
    Rig(rig::RigCommand),
    /// Calibrate the rig (cameras, LEDs), the subject (visual axis), and check a calibration
    /// before treatment.
    #[command(subcommand)]
    Calibrate(calibrate::CalibrateCommand),
    /// Detect pupil, glints and torsion in image files (8-bit PGM) and print one JSON line
    /// per image, as the detector node would publish them.
    Detect(detect::DetectArgs),
    /// Solve `eyegate detect` output: one JSON line per frame with corneal centre, pupil
    /// centre, optic axis, torsion, tumour, uncertainty and conditioning, or the reason there
    /// is no pose. Input: --left and --right files paired line by line, or standard input
    /// with one `{"left": LINE, "right": LINE}` per frame.
    Solve(solve::SolveArgs),
    /// Watch a sequence of frames (8-bit PGM) as the watchdog does: one JSON line per frame
    /// with an event or a change of eye state.
    Watch(watch::WatchArgs),
    /// The sensitivity report of a rig (thesis ch. 5), with the curves as SVG.
    Sensitivity(sensitivity::SensitivityArgs),
    /// Inspect, recover, play or re-process an MCAP recording.
    #[command(subcommand)]
    Recording(recording::RecordingCommand),
    /// A treatment fraction's report from its recording(s) alone: one self-contained HTML
    /// page (plan, calibration, reference, beam-on time, inhibits, the eye against the
    /// tolerance over time, breaches and their time to beam off, latency, faults, operator
    /// actions, every file with its SHA-256). Exit 1 if a file is damaged (it is still
    /// reported).
    Report(report::ReportArgs),
    /// A treatment fraction, guided, against the room's running graph: pre-treatment QA
    /// (keys, cameras at rate, the calibration on live frames, the LEDs' eye safety, the beam
    /// interface), the subject calibration, the reference, treatment and close. Every step is a
    /// signed event in the recording (`eyegate report` shows them). Exit 1 at a failed step,
    /// with what failed and what to do.
    Session(session::SessionArgs),
    /// The GenICam cameras this host sees, and stereo pairs of a running graph's cameras.
    #[command(subcommand)]
    Cameras(cameras::CamerasCommand),
    /// Authentication keys.
    #[command(subcommand)]
    Keys(keys::KeysCommand),
    /// Certificates for the mutual-TLS links between a clinic's hosts: a lab CA, a
    /// certificate per host.
    #[command(subcommand)]
    Pki(pki::PkiCommand),
    /// An operator's command to the arbiter (arm, disarm, set-reference, reset), signed with
    /// the operator key; prints the arbiter's answer, exits non-zero on a refusal.
    #[command(name = "command")]
    Operator(command::CommandArgs),
}

impl Command {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let done = |()| ExitCode::SUCCESS;
        match self {
            Command::Launch(args) => launch::run(&args),
            Command::Check { file, host } => launch::check(&file, host.as_deref()).map(|parts| {
                println!("{}: ok ({})", file.display(), parts.join(", "));
                ExitCode::SUCCESS
            }),
            Command::Access { file, host, write } => {
                launch::access(&file, host.as_deref(), write.as_deref()).map(done)
            }
            Command::Rig(command) => rig::run(&command).map(done),
            Command::Calibrate(command) => calibrate::run(&command),
            Command::Detect(args) => detect::run(args).map(done),
            Command::Solve(args) => solve::run(args).map(done),
            Command::Watch(args) => watch::run(args).map(done),
            Command::Sensitivity(args) => sensitivity::run(args).map(done),
            Command::Recording(command) => recording::run(&command),
            Command::Report(args) => report::run(&args),
            Command::Session(args) => session::run(&args),
            Command::Cameras(command) => cameras::run(&command),
            Command::Keys(command) => keys::run(command).map(done),
            Command::Pki(command) => pki::run(&command).map(done),
            Command::Operator(args) => command::run(&args),
        }
    }
}

/// A duration argument: 10s, 500ms, 2m, 1h (a bare number is seconds).
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let text = text.trim();
    let split = text
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let value: f64 = number
        .parse()
        .map_err(|_| format!("{text:?} is not a duration like 10s, 500ms or 2m"))?;
    let seconds = match unit {
        "" | "s" => value,
        "ms" => value / 1e3,
        "m" | "min" => value * 60.0,
        "h" => value * 3600.0,
        other => {
            return Err(format!(
                "unknown unit {other:?} in {text:?}; use ms, s, m or h"
            ));
        }
    };
    if seconds.is_finite() && seconds > 0.0 {
        Ok(Duration::from_secs_f64(seconds))
    } else {
        Err(format!("{text:?} must be a positive duration"))
    }
}

#[cfg(test)]
mod tests {
    use super::parse_duration;
    use std::time::Duration;

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration("10s"), Ok(Duration::from_secs(10)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert_eq!(parse_duration("3"), Ok(Duration::from_secs(3)));
        assert!(parse_duration("10 parsecs").is_err());
        assert!(parse_duration("0s").is_err());
        assert!(parse_duration("").is_err());
    }
}
