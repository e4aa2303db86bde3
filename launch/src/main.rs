//! `eyegate`: the one user-facing command. `eyegate launch <file>` runs the launch file's nodes
//! of this host, supervises them and stops them cleanly.

mod calibrate_cmd;
mod camera_cmd;
mod check_cmd;
mod commands;
mod keys;
mod launch;
mod launchfile;
mod operator;
mod play_cmd;
mod recording_cmd;
mod reprocess;
mod rig_cmd;
mod shm;
mod status;
mod subject_cmd;
mod summary;
mod supervise;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "eyegate",
    version,
    about = "eyegate: stereo eye tracking that gates a proton beam"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a launch file's nodes on this host until Ctrl-C, SIGTERM or --for.
    Launch(LaunchArgs),
    /// Check a launch file (keys, values, node binaries and their arguments) and exit.
    Check {
        /// The launch file, e.g. launch/sim.toml.
        file: PathBuf,
        /// Check the nodes of this host (as named by `host = ...` in the file).
        #[arg(long)]
        host: Option<String>,
    },
    /// The synthetic eye rig.
    #[command(subcommand)]
    Rig(RigCommand),
    /// An operator's command to the arbiter (arm, disarm, set-reference, reset), signed with
    /// the operator key; prints the arbiter's answer, exits non-zero on a refusal.
    #[command(name = "command")]
    Operator(operator::CommandArgs),
    /// Authentication keys.
    #[command(subcommand)]
    Keys(KeysCommand),
    /// Calibrate the rig (cameras, LEDs), the subject (visual axis), and check a calibration
    /// before treatment.
    #[command(subcommand)]
    Calibrate(calibrate_cmd::CalibrateCommand),
    /// Inspect or recover an MCAP recording.
    #[command(subcommand)]
    Recording(recording_cmd::RecordingCommand),
    /// Play a recording into a live graph (frames to shared memory, results to Zenoh), or
    /// re-process it through today's nodes and report the differences.
    Play(play_cmd::PlayArgs),
    /// The GenICam cameras (GigE Vision, USB3 Vision) this host sees: device id, vendor,
    /// model, serial number, interface, address.
    Cameras,
    /// Detect pupil, glints and torsion in image files (8-bit PGM) and print one JSON line
    /// per image, as the detector node would publish them.
    Detect(commands::detect::DetectArgs),
    /// Solve `eyegate detect` output: one JSON line per frame with corneal centre, pupil
    /// centre, optic axis, torsion, tumour, uncertainty and conditioning, or the reason there
    /// is no pose. Input: --left and --right files paired line by line, or standard input
    /// with one `{"left": LINE, "right": LINE}` per frame.
    Solve(commands::solve::SolveArgs),
    /// Watch a sequence of frames (8-bit PGM) as the watchdog does: one JSON line per frame
    /// with an event or a change of eye state.
    Watch(commands::watch::WatchArgs),
    /// The sensitivity report of a rig (thesis ch. 5), with the curves as SVG.
    Sensitivity(commands::sensitivity::SensitivityArgs),
    /// Save synchronised stereo pairs of a running graph's cameras (same host) into a dated
    /// folder of left/ and right/ PGM images, for `eyegate calibrate cameras --images`.
    Capture(camera_cmd::CaptureArgs),
}

#[derive(Subcommand, Debug)]
enum KeysCommand {
    /// Make a room's keys in a new directory: an Ed25519 key pair per node of the launch
    /// file, the launcher's and each operator's (mode 600), and the trust file of their
    /// public keys and what each may publish.
    Generate {
        dir: PathBuf,
        /// The launch file whose nodes get keys.
        #[arg(long)]
        launch: PathBuf,
        /// An operator to make a key for (repeatable; default: one named "operator").
        #[arg(long = "operator", value_name = "NAME")]
        operators: Vec<String>,
    },
}

#[derive(Subcommand, Debug)]
enum RigCommand {
    /// Write N frames of a scenario for both cameras (PGM), the ground truth (JSON lines)
    /// and the rig's calibration file to a folder.
    Render(rig_cmd::RenderArgs),
    /// Checkerboard views (9x6 inner corners, 3.5 mm) for camera calibration, with the
    /// exact corner positions.
    Checkerboard(rig_cmd::SceneArgs),
    /// The mirror scene for LED calibration, one view per LED, with its ground truth.
    Mirror(rig_cmd::SceneArgs),
    /// The 9-point fixation scene for the subject calibration: images of the eye fixating
    /// nine known targets, the targets file and the subject's truth.
    Subject(rig_cmd::SubjectArgs),
    /// Print the true calibration file of a rig layout (default, thesis).
    Calibration {
        #[arg(long, default_value = "default")]
        layout: String,
    },
}

#[derive(Args, Debug)]
pub struct LaunchArgs {
    /// The launch file, e.g. launch/sim.toml.
    pub file: PathBuf,
    /// Stop the graph after this long (e.g. 10s, 500ms, 2m).
    #[arg(long = "for", value_name = "DURATION", value_parser = parse_duration)]
    pub run_for: Option<Duration>,
    /// Write a JSON summary of the run here when it stops.
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,
    /// Show a live one-line status (gate, frame rates, latency) and the summary at the end.
    #[arg(long)]
    pub status: bool,
    /// Run the nodes of this host (as named by `host = ...`); default: nodes without a host.
    #[arg(long)]
    pub host: Option<String>,
    /// Time between SIGTERM and SIGKILL when stopping.
    #[arg(long, value_name = "DURATION", default_value = "3s", value_parser = parse_duration)]
    pub grace: Duration,
}

fn parse_duration(text: &str) -> Result<Duration, String> {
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Launch(args) => launch::run(&args),
        Command::Rig(RigCommand::Render(args)) => rig_cmd::render(&args).map(|_| ExitCode::SUCCESS),
        Command::Rig(RigCommand::Checkerboard(args)) => {
            rig_cmd::checkerboard(&args).map(|_| ExitCode::SUCCESS)
        }
        Command::Rig(RigCommand::Mirror(args)) => rig_cmd::mirror(&args).map(|_| ExitCode::SUCCESS),
        Command::Rig(RigCommand::Subject(args)) => {
            rig_cmd::subject(&args).map(|_| ExitCode::SUCCESS)
        }
        Command::Rig(RigCommand::Calibration { layout }) => {
            rig_cmd::calibration(&layout).map(|_| ExitCode::SUCCESS)
        }
        Command::Operator(args) => operator::run(&args),
        Command::Calibrate(command) => calibrate_cmd::run(&command),
        Command::Recording(command) => recording_cmd::run(&command),
        Command::Play(args) => play_cmd::run(&args),
        Command::Detect(args) => commands::detect::run(args).map(|_| ExitCode::SUCCESS),
        Command::Solve(args) => commands::solve::run(args).map(|_| ExitCode::SUCCESS),
        Command::Watch(args) => commands::watch::run(args).map(|_| ExitCode::SUCCESS),
        Command::Sensitivity(args) => commands::sensitivity::run(args).map(|_| ExitCode::SUCCESS),
        Command::Cameras => camera_cmd::list(),
        Command::Capture(args) => camera_cmd::capture(&args),
        Command::Keys(KeysCommand::Generate {
            dir,
            launch,
            operators,
        }) => keys::generate(&dir, &launch, &operators).map(|_| ExitCode::SUCCESS),
        Command::Check { file, host } => launch::check(&file, host.as_deref()).map(|_| {
            println!("{}: ok", file.display());
            ExitCode::SUCCESS
        }),
    };
    match result {
        Ok(code) => code,
        Err(error) => {
            eprintln!("eyegate: {error:#}");
            ExitCode::from(2)
        }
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
