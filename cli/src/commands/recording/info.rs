//! `eyegate recording info`: a recording's topics, counts, duration, drops, attachments and
//! damage.

use std::process::ExitCode;

use recording::Recording;

pub fn run(file: &std::path::Path) -> anyhow::Result<ExitCode> {
    let recording = Recording::open(file)?;
    let info = recording::info(&recording);
    let session = &info.session;
    let get = |key: &str| session.get(key).map(String::as_str).unwrap_or("?");
    println!(
        "{}: {:.1} MB, {}",
        file.display(),
        info.bytes as f64 / 1e6,
        if info.finished {
            "closed cleanly"
        } else {
            "NOT closed cleanly (recorder killed or file damaged; `eyegate recording recover` it)"
        }
    );
    // Recordings before these keys: the watchdog's window held, raw images.
    let watchdog = match session.get("crop_holds_watchdog").map(String::as_str) {
        Some("false") => " (the pupil's alone)",
        _ => " (holding the watchdog's window)",
    };
    println!(
        "room {}, eyegate {}, wire version {}, host {}, crop {}{watchdog}, full frames {} Hz, \
         images {}, chunks {}",
        get("room"),
        get("software_version"),
        get("wire_version"),
        get("host"),
        get("crop_px"),
        get("full_hz"),
        session.get("images").map_or("raw", String::as_str),
        get("compression")
    );
    println!(
        "{} messages over {:.3} s",
        info.messages(),
        info.duration_s()
    );
    let width = info.topics.keys().map(String::len).max().unwrap_or(0);
    for (topic, t) in &info.topics {
        println!(
            "  {topic:<width$}  {:<22} {:>8} msgs {:>9.2} MB",
            t.schema,
            t.messages,
            t.bytes as f64 / 1e6
        );
    }
    match &info.stats {
        Some(stats) => println!(
            "drops: frames left {}, right {}; results {}; bus messages {}; undecodable bus \
             payloads {} (the recorder's counts, {} crops and {} full frames written)",
            stats.frames_dropped[0],
            stats.frames_dropped[1],
            stats.results_dropped,
            stats.bus_dropped,
            stats.undecodable,
            stats.crops_written,
            stats.full_frames_written
        ),
        None => println!("drops: no counts in the file (recorder died in its first second)"),
    }
    if info.attachments.is_empty() {
        println!("attachments: none");
    } else {
        let list: Vec<String> = info
            .attachments
            .iter()
            .map(|(name, len)| format!("{name} ({len} B)"))
            .collect();
        println!("attachments: {}", list.join(", "));
    }
    for damage in &info.damage {
        eprintln!("{}: {damage}", file.display());
    }
    Ok(if info.finished && info.damage.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
