//! `eyegate recording fetch`: the recorder host's closed recordings, listed or taken to this
//! host over the bus, each kept only when its SHA-256 is the one the recorder sealed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;

use messages::Names;
use recording::remote::{self, Index, Listed};
use transport::Bus;

use crate::progress::Progress;

#[derive(Args, Debug)]
pub struct FetchArgs {
    /// The recordings to fetch, by the names the list shows (none: list them).
    pub names: Vec<String>,
    /// The clinic's launch file (its room, hosts, certificates and keys).
    #[arg(long, value_name = "FILE")]
    pub launch: PathBuf,
    /// This host's name in the launch file: one that joins the recorder's host over TLS
    /// (the control room's).
    #[arg(long)]
    pub host: String,
    /// Folder the recordings are fetched into (created if missing).
    #[arg(long, value_name = "DIR", default_value = "recordings")]
    pub into: PathBuf,
    /// Fetch every closed recording listed (those already here are checked, not fetched).
    #[arg(long, conflicts_with = "names")]
    pub all: bool,
}

/// How long the recorder may take to be heard after joining.
const FIRST_ANSWER: Duration = Duration::from_secs(10);
const ANSWER: Duration = Duration::from_secs(5);

pub fn run(args: &FetchArgs) -> anyhow::Result<ExitCode> {
    let (bus, names) = crate::commands::launch::remote_host_bus(&args.launch, &args.host)?;
    let index = index(&bus, &names)?;
    if args.names.is_empty() && !args.all {
        print_list(&index);
        return Ok(ExitCode::SUCCESS);
    }
    let wanted: Vec<&Listed> = if args.all {
        index.files.iter().collect()
    } else {
        args.names
            .iter()
            .map(|name| {
                index
                    .files
                    .iter()
                    .find(|f| &f.name == name)
                    .ok_or_else(|| remote::RemoteError::NotListed(name.clone()))
            })
            .collect::<Result<_, _>>()?
    };
    for listed in wanted {
        fetch(&bus, &names, listed, &args.into)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The recorder's index, waiting up to [`FIRST_ANSWER`] for a session just opened to hear
/// the recorder.
pub fn index(bus: &Bus, names: &Names) -> anyhow::Result<Index> {
    let trust = bus
        .trust()
        .context("the room's trust file is needed to check the recorder's index")?;
    let deadline = Instant::now() + FIRST_ANSWER;
    loop {
        let asked = remote::ask_index(
            |key| bus.fetch(key, ANSWER).map_err(|e| e.to_string()),
            trust,
            names,
        );
        match asked {
            Err(remote::RemoteError::Ask { .. }) if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(250));
            }
            other => return Ok(other?),
        }
    }
}

fn print_list(index: &Index) {
    println!(
        "{} closed recording(s) of the recorder on {}:",
        index.files.len(),
        index.host
    );
    for file in &index.files {
        println!(
            "  {}  {:>9.1} MB  {}  sha256 {}",
            file.name,
            file.bytes as f64 / 1e6,
            nodekit::utc_stamp(file.modified_ns),
            file.sha256.as_deref().unwrap_or("(being computed)")
        );
    }
}

/// One recording into `into`, with a progress bar; its path here.
pub fn fetch(bus: &Bus, names: &Names, listed: &Listed, into: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(into).with_context(|| format!("creating {}", into.display()))?;
    let mut progress = Progress::new(listed.bytes);
    let started = Instant::now();
    let fetched = remote::download(
        |key| bus.fetch(key, ANSWER).map_err(|e| e.to_string()),
        names,
        listed,
        into,
        |done, _| progress.show(done, &listed.name),
    );
    progress.clear();
    let fetched = fetched?;
    let seconds = started.elapsed().as_secs_f64();
    if fetched.already_here {
        println!(
            "{}: already here, SHA-256 {} as the recorder's",
            fetched.path.display(),
            listed.sha256.as_deref().unwrap_or_default()
        );
    } else {
        println!(
            "{}: {:.1} MB in {seconds:.1} s ({:.1} MB/s), SHA-256 {} as the recorder's{}",
            fetched.path.display(),
            listed.bytes as f64 / 1e6,
            listed.bytes as f64 / 1e6 / seconds.max(1e-3),
            listed.sha256.as_deref().unwrap_or_default(),
            match fetched.retried {
                0 => String::new(),
                n => format!(" ({n} chunks asked again)"),
            }
        );
    }
    Ok(fetched.path)
}

/// `name` (a recording's name, as listed) fetched from the recorder's host into `into`.
pub fn fetch_named(launch: &Path, host: &str, name: &Path, into: &Path) -> anyhow::Result<PathBuf> {
    let name = name.to_str().unwrap_or_default();
    anyhow::ensure!(
        remote::is_recording_name(name),
        "{name:?}: with --fetch-from, FILE is a recording's name as `eyegate recording fetch` lists it"
    );
    let (bus, names) = crate::commands::launch::remote_host_bus(launch, host)?;
    let index = index(&bus, &names)?;
    let listed = index
        .files
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| remote::RemoteError::NotListed(name.to_owned()))?;
    fetch(&bus, &names, listed, into)
}
