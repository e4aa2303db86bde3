//! `eyegate recording info|latency|recover|fetch|play|reprocess`: what a recording holds,
//! its gating path's latency by stage, a complete copy of one whose recorder was killed,
//! taking one from the recorder's host, playing it into a live graph, and re-processing it
//! through today's methods.

mod fetch;
mod info;
mod latency;
mod play;
mod replay;
mod reprocess;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;

use recording::Recording;

#[derive(Subcommand, Debug)]
pub enum RecordingCommand {
    /// Topics, message counts, duration, drops, attachments and any damage of a recording
    /// (exit 1 if it is damaged or was not closed cleanly).
    Info { file: PathBuf },
    /// The gating path's latency by stage from the recorded stamps (frame -> features per
    /// camera, features -> gaze, gaze -> gate, gate -> beam interface, and the whole path),
    /// p50/p99/p99.9/max, with a histogram picture (exit 1 if the file is damaged).
    Latency(latency::LatencyArgs),
    /// Write a complete, indexed copy of every readable message of a recording whose recorder
    /// died (or of a damaged file), with a summary.
    Recover {
        file: PathBuf,
        /// The new file (default: FILE with `.recovered.mcap`).
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
    /// List the closed recordings of a clinic's recorder host, or fetch them to this host
    /// over the bus (mutual TLS, the room's access control), each checked against the
    /// SHA-256 the recorder sealed: a file that arrives altered is not kept.
    Fetch(fetch::FetchArgs),
    /// Play a recording into a live graph (frames to shared memory, results to Zenoh) at its
    /// pace, faster, or a frame at a time.
    Play(play::PlayArgs),
    /// Re-process the recorded frames through today's detector, watchdog, solver and arbiter,
    /// in this process, on the recorded schedule and clock (the same file gives the same
    /// results on every run), and report every difference from the recorded results (exit 1
    /// on any).
    Reprocess(reprocess::ReprocessArgs),
}

pub fn run(command: &RecordingCommand) -> anyhow::Result<ExitCode> {
    match command {
        RecordingCommand::Info { file } => info::run(file),
        RecordingCommand::Latency(args) => latency::run(args),
        RecordingCommand::Recover { file, output } => recover(file, output.as_deref()),
        RecordingCommand::Fetch(args) => fetch::run(args),
        RecordingCommand::Play(args) => play::run(args),
        RecordingCommand::Reprocess(args) => reprocess::run(args),
    }
}

fn recover(file: &Path, output: Option<&Path>) -> anyhow::Result<ExitCode> {
    let recording = Recording::open(file)?;
    let output = output
        .map(Path::to_path_buf)
        .unwrap_or_else(|| file.with_extension("recovered.mcap"));
    let recovered = recording::recover(&recording, &output)?;
    for damage in &recovered.damage {
        eprintln!("{}: {damage}", file.display());
    }
    println!(
        "{}: {} messages and {} attachments kept; summary written",
        recovered.output.display(),
        recovered.messages,
        recovered.attachments
    );
    Ok(ExitCode::SUCCESS)
}
