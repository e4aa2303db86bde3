//! `eyegate recording latency`: the gating path's latency stage by stage from a recording's
//! own stamps, and a histogram of the whole path.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;

use messages::{Event, Features, Gate, Gaze, TopicKind};
use recording::{Entry, Recording, layout};

use crate::stages::{Stages, histogram_svg};

#[derive(Args, Debug)]
pub struct LatencyArgs {
    /// The recording (one file of a rotated set gives that file's span).
    pub file: PathBuf,
    /// Write a histogram of frame published -> gate published here (SVG).
    #[arg(long, value_name = "FILE.svg")]
    pub svg: Option<PathBuf>,
    /// Print the figures as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &LatencyArgs) -> anyhow::Result<ExitCode> {
    let recording = Recording::open(&args.file)?;
    let (stages, damage, undecodable) = read(&recording);
    let latency = stages.summary();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&latency)?);
    } else {
        println!(
            "{}: room {}, frame published -> gate published by stage",
            args.file.display(),
            recording.names().room()
        );
        print!("{}", latency.table("  "));
    }
    if latency.frame_to_gate.samples == 0 {
        eprintln!(
            "{}: no gate message with a frame stamp: nothing of the path to measure",
            args.file.display()
        );
    }
    if let Some(svg) = &args.svg {
        let title = format!(
            "{} (room {})",
            file_name(&args.file),
            recording.names().room()
        );
        std::fs::write(
            svg,
            histogram_svg(&title, stages.frame_to_gate(), &latency.frame_to_gate),
        )
        .with_context(|| format!("writing {}", svg.display()))?;
        eprintln!("histogram written to {}", svg.display());
    }
    if undecodable > 0 {
        eprintln!(
            "{}: {undecodable} recorded messages could not be read as their schema",
            args.file.display()
        );
    }
    for d in &damage {
        eprintln!(
            "{}: {d} (the figures are of what comes before and after it)",
            args.file.display()
        );
    }
    Ok(if damage.is_empty() && undecodable == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// Every message of the path in file order (the recorder's order of arrival).
fn read(recording: &Recording) -> (Stages, Vec<String>, u64) {
    let mut stages = Stages::default();
    let mut damage = Vec::new();
    let mut undecodable = 0u64;
    let mut entries = recording.entries();
    for entry in entries.by_ref() {
        let (kind, data) = match entry {
            Ok(Entry::Message { channel, data, .. }) => match channel.kind.clone() {
                Some(kind) => (kind, data),
                None => continue,
            },
            Ok(_) => continue,
            Err(d) => {
                damage.push(d.to_string());
                continue;
            }
        };
        let read = match kind {
            TopicKind::Features(_) => layout::json_to::<Features>(&data)
                .map(|f| stages.on_features(&f))
                .is_ok(),
            TopicKind::Gaze => layout::json_to::<Gaze>(&data)
                .map(|g| stages.on_gaze(&g))
                .is_ok(),
            TopicKind::Gate => layout::json_to::<Gate>(&data)
                .map(|g| stages.on_gate(&g))
                .is_ok(),
            TopicKind::Events => layout::json_to::<Event>(&data)
                .map(|e| stages.on_event(&e))
                .is_ok(),
            _ => true,
        };
        if !read {
            undecodable += 1;
        }
    }
    if !entries.finished() {
        damage.push("not closed cleanly: the file ends early".to_owned());
    }
    (stages, damage, undecodable)
}
