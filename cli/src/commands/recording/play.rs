//! `eyegate recording play`: a recording back into a live graph (frames to shared memory,
//! results to Zenoh) at its pace, faster, or a frame at a time.

use std::io::BufRead;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

use messages::{CameraId, Names, Room};
use recording::{Entry, Recording};

use super::replay::{Output, Pace, Progress, Replayed, open_bus};

#[derive(Args, Debug)]
pub struct PlayArgs {
    /// The recording (.mcap); with --fetch-from, its name on the recorder's host.
    pub file: PathBuf,
    /// Fetch the recording first from a clinic's recorder host, as `eyegate recording
    /// fetch` does (SHA-256 checked), as this host of that launch file (--fetch-host).
    #[arg(long, value_name = "FILE", requires = "fetch_host")]
    pub fetch_from: Option<PathBuf>,
    /// This host's name in the --fetch-from launch file.
    #[arg(long, value_name = "HOST", requires = "fetch_from")]
    pub fetch_host: Option<String>,
    /// Folder a fetched recording lands in.
    #[arg(long, value_name = "DIR", default_value = "recordings")]
    pub into: PathBuf,
    /// The graph to play into: its room and this host's router (default: the recorded room on
    /// tcp/127.0.0.1:7447).
    #[arg(long, value_name = "FILE")]
    pub launch: Option<PathBuf>,
    /// Room to play into (instead of --launch).
    #[arg(long, conflicts_with = "launch")]
    pub room: Option<String>,
    /// Router endpoint to connect to (instead of --launch; repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT", conflicts_with = "launch")]
    pub connect: Vec<String>,
    /// The room's keys directory (default: the launch file's `keys`): each recorded message
    /// is played signed as its producer, so the player needs their keys.
    #[arg(long, value_name = "DIR")]
    pub keys: Option<PathBuf>,
    /// Play N times faster than recorded (0.5 = half speed).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// One frame pair at a time: Enter for the next, q to stop.
    #[arg(long)]
    pub step: bool,
}

pub fn run(args: &PlayArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.speed.is_finite() && args.speed > 0.0,
        "--speed must be a positive number"
    );
    let file = match (&args.fetch_from, &args.fetch_host) {
        (Some(launch), Some(host)) => {
            super::fetch::fetch_named(launch, host, &args.file, &args.into)?
        }
        _ => args.file.clone(),
    };
    let recording = Recording::open(&file)?;
    let (room, connect, keys) = match &args.launch {
        Some(file) => {
            let (room, listen, keys) = crate::launchfile::room_endpoints_keys(file)?;
            (room, listen, args.keys.clone().or(keys))
        }
        None => (
            match &args.room {
                Some(room) => Room::new(room)?,
                None => recording.names().room().clone(),
            },
            if args.connect.is_empty() {
                vec!["tcp/127.0.0.1:7447".to_owned()]
            } else {
                args.connect.clone()
            },
            args.keys.clone(),
        ),
    };
    let keys = keys.map(crate::keys::KeyDir);
    let names = Names::new(room);
    let bus = open_bus(&names, connect, true, keys.as_ref())?;
    let mut out = Output::new(&bus, &names, "eyegate-player")?;
    match keys {
        Some(keys) => out.sign_with(&keys)?,
        None => eprintln!(
            "eyegate: no keys (--keys or a launch file's): only frames are played, no bus message"
        ),
    }
    let mut pace = Pace::new(args.speed);
    let mut progress = Progress::new(recording.len());
    let stdin = std::io::stdin();
    let mut played = 0u64;
    let mut damage = Vec::new();
    let mut entries = recording.entries();
    while let Some(entry) = entries.next() {
        let entry = match entry {
            Ok(entry) => entry,
            Err(d) => {
                progress.clear();
                eprintln!("{}: {d} (playing on with what is valid)", file.display());
                damage.push(d);
                continue;
            }
        };
        let Entry::Message {
            channel,
            log_ns,
            data,
            ..
        } = entry
        else {
            continue;
        };
        pace.wait(log_ns);
        match out.replay(
            &channel.topic,
            channel.kind.as_ref(),
            &data,
            recording.names(),
        )? {
            Replayed::Frame(camera, frame_id) if args.step && camera == CameraId::Right => {
                progress.clear();
                eprint!("frame {frame_id} — Enter for the next, q to stop: ");
                let mut line = String::new();
                if stdin.lock().read_line(&mut line)? == 0 || line.trim() == "q" {
                    break;
                }
                pace.restart(log_ns);
            }
            _ => {}
        }
        played += 1;
        progress.show(entries.offset(), &format!("{played} messages"));
    }
    while out.next_frame(true)?.is_some() {}
    progress.clear();
    println!(
        "played {played} messages of {} into room {}{}",
        file.display(),
        names.room(),
        if out.unsigned > 0 {
            format!(
                " ({} bus messages left out: no key of their producer)",
                out.unsigned
            )
        } else {
            String::new()
        }
    );
    Ok(if damage.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
