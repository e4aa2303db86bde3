//! `cargo xtask soak`: the demo's launch file (both cameras at 224 fps, the recorder on, the
//! monitor's page open in headless Chromium) for a while in steady state, and what it cost:
//! the gating path's latency by stage against the real-time budget, frames dropped by any
//! node, results lost, every node's CPU and whether its memory stays flat, and what the
//! recorder wrote. A benchmark, not a test: it prints a report (markdown) and exits 1 when a
//! bound is not met.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::{build, node_tools, packages, target_dir, workspace};

/// The real-time budget of frame published -> gate published (the real-time budget issue),
/// ms: p99, p99.9, max.
const BUDGET_MS: [f64; 3] = [2.0, 4.0, 8.0];
/// Memory of a node may move this much after the settling time.
const RSS_FLAT: f64 = 0.01;
/// The cameras pre-render their loop before they stream; beside a busy machine, longer.
const STREAMING_WITHIN: Duration = Duration::from_secs(300);
const SAMPLE_EVERY: Duration = Duration::from_secs(1);

struct Options {
    seconds: u64,
    settle: u64,
    /// The recorder's arguments of each run, over the demo's (`key = value` pairs of its
    /// `args` table); one run each, side by side.
    variants: Vec<Vec<(String, String)>>,
    /// The builds to run, each a directory holding `eyegate` and the nodes' binaries
    /// (`None`: this tree's release build), in the order given: `--bin OLD --bin release
    /// --bin OLD --bin release` alternates two builds. Each runs every variant.
    bins: Vec<Option<PathBuf>>,
}

/// `key = value, key = value` (TOML inline-table entries whose values hold no comma).
fn parse_pairs(text: &str) -> Result<Vec<(String, String)>, String> {
    text.split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .map(|pair| {
            pair.split_once('=')
                .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
                .filter(|(k, v)| !k.is_empty() && !v.is_empty())
                .ok_or(format!("{pair:?} is not `key = value`"))
        })
        .collect()
}

fn variant_label(variant: &[(String, String)]) -> String {
    if variant.is_empty() {
        return "the demo's recorder".to_owned();
    }
    let pairs: Vec<String> = variant.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    format!("recorder {}", pairs.join(", "))
}

fn run_label(bin: &Option<PathBuf>, recorder: &[(String, String)]) -> String {
    match bin {
        Some(dir) => format!(
            "{}, the build in {}",
            variant_label(recorder),
            dir.display()
        ),
        None => variant_label(recorder),
    }
}

fn parse_args(args: &[String]) -> Result<Options, String> {
    let mut options = Options {
        seconds: 60,
        settle: 60,
        variants: Vec::new(),
        bins: Vec::new(),
    };
    let mut i = 0;
    while i < args.len() {
        let value = args
            .get(i + 1)
            .ok_or(format!("{} needs a value", args[i]))?;
        let seconds = || {
            value
                .trim_end_matches('s')
                .parse::<u64>()
                .map_err(|_| format!("{} {value:?}: seconds, e.g. 60", args[i]))
        };
        match args[i].as_str() {
            "--for" => options.seconds = seconds()?,
            "--settle" => options.settle = seconds()?,
            "--full-hz" => {
                for r in value.split(',') {
                    match r.parse::<f64>() {
                        Ok(hz) if hz >= 0.0 => options
                            .variants
                            .push(vec![("full_hz".to_owned(), hz.to_string())]),
                        _ => {
                            return Err(format!("--full-hz {value:?}: rates >= 0, e.g. 5 or 2,5"));
                        }
                    }
                }
            }
            "--bin" if value == "release" => options.bins.push(None),
            "--bin" => {
                let dir = PathBuf::from(value);
                if !dir.join("eyegate").is_file() {
                    return Err(format!(
                        "--bin {value:?}: no `eyegate` there (a directory of a build's binaries, or `release` for this tree's)"
                    ));
                }
                options.bins.push(Some(dir));
            }
            "--recorder" => options
                .variants
                .push(parse_pairs(value).map_err(|e| format!("--recorder: {e}"))?),
            other => {
                return Err(format!(
                    "soak: unknown argument {other:?} (cargo xtask soak [--for S] [--settle S] [--full-hz HZ,...] [--recorder 'KEY = VALUE, ...']... [--bin DIR|release]...)"
                ));
            }
        }
        i += 2;
    }
    if options.seconds == 0 {
        return Err("--for must be at least 1 s".into());
    }
    if options.variants.is_empty() {
        options.variants.push(Vec::new());
    }
    if options.bins.is_empty() {
        options.bins.push(None);
    }
    Ok(options)
}

/// utime + stime of a process, seconds.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: plain libc query.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// Resident memory of a process, bytes: all of it, and its own (anonymous and file pages,
/// not the shared memory of the frames, which grows as a node first touches each slot of
/// a channel and is bounded by the channel's size).
fn rss_bytes(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb = |key: &str| -> Option<u64> {
        let line = status.lines().find(|l| l.starts_with(key))?;
        line[key.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse::<u64>()
            .ok()
    };
    Some((
        kb("VmRSS:")? * 1024,
        (kb("RssAnon:")? + kb("RssFile:")?) * 1024,
    ))
}

fn free_port() -> Result<u16, String> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| format!("no free loopback port: {e}"))
}

/// `launch/sim.toml` as the demo runs it, in a room and on ports of its own, with files
/// under `dir` and the recorder rotating every minute (the soak deletes closed files, so a
/// long soak does not fill the disk).
fn launch_file(
    room: &str,
    dir: &Path,
    recorder: &[(String, String)],
) -> Result<(PathBuf, u16), String> {
    let (zenoh, http) = (free_port()?, free_port()?);
    let mut text =
        std::fs::read_to_string(workspace().join("launch/sim.toml")).map_err(|e| e.to_string())?;
    let ws = workspace();
    let recordings = dir.join("recordings");
    for (from, to) in [
        ("room = \"room1\"".to_owned(), format!("room = \"{room}\"")),
        (
            "tcp/127.0.0.1:7447".to_owned(),
            format!("tcp/127.0.0.1:{zenoh}"),
        ),
        (
            "calibration = \"rig/".to_owned(),
            format!("calibration = \"{}/launch/rig/", ws.display()),
        ),
        (
            "plan = \"plans/".to_owned(),
            format!("plan = \"{}/launch/plans/", ws.display()),
        ),
        (
            "keys = \"keys\"".to_owned(),
            format!("keys = \"{}/keys\"", dir.display()),
        ),
        recorder_args(&text, &recordings, recorder)?,
        (
            "args = { http = \"127.0.0.1:8080\", recordings = \"recordings\" }".to_owned(),
            format!(
                "args = {{ http = \"127.0.0.1:{http}\", recordings = \"{}\" }}",
                recordings.display()
            ),
        ),
    ] {
        if !text.contains(&from) {
            return Err(format!(
                "launch/sim.toml has no `{from}` any more: update xtask/src/soak.rs"
            ));
        }
        text = text.replace(&from, &to);
    }
    let file = dir.join(format!("soak-{room}.toml"));
    std::fs::write(&file, text).map_err(|e| format!("{}: {e}", file.display()))?;
    Ok((file, http))
}

/// The demo's recorder line and what replaces it: files under `recordings`, rotating every
/// minute (the soak deletes them as they close), no retention, `overrides` over the rest.
fn recorder_args(
    launch: &str,
    recordings: &Path,
    overrides: &[(String, String)],
) -> Result<(String, String), String> {
    let line = launch
        .lines()
        .find(|l| l.starts_with("args = { dir = \"recordings\""))
        .ok_or("launch/sim.toml has no recorder line `args = { dir = \"recordings\", ... }` any more: update xtask/src/soak.rs")?;
    let inner = line
        .trim_start_matches("args = {")
        .trim_end()
        .trim_end_matches('}');
    let mut pairs = parse_pairs(inner)?;
    pairs.retain(|(k, _)| k != "keep_gb");
    let mut set = |key: &str, value: String| match pairs.iter_mut().find(|(k, _)| k == key) {
        Some(pair) => pair.1 = value,
        None => pairs.push((key.to_owned(), value)),
    };
    set("dir", format!("\"{}\"", recordings.display()));
    set("rotate_min", "1".to_owned());
    for (key, value) in overrides {
        set(key, value.clone());
    }
    let entries: Vec<String> = pairs.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    Ok((
        line.to_owned(),
        format!("args = {{ {} }}", entries.join(", ")),
    ))
}

/// What the launcher's log says.
enum Said {
    Started { node: String, pid: u32 },
    Closed(PathBuf),
    Streaming,
    Other,
}

fn parse_line(line: &str) -> Said {
    if let Some(rest) = line.strip_prefix("[eyegate] started ")
        && let Some((node, pid)) = rest.split_once(" (pid ")
        && let Ok(pid) = pid.trim_end_matches(')').parse()
    {
        return Said::Started {
            node: node.to_owned(),
            pid,
        };
    }
    // At a rotation `closed PATH`; at the end `closed PATH (N bus messages, ...)`.
    if let Some(rest) = line.strip_prefix("[recorder] recorder: closed ") {
        let path = rest.split(" (").next().unwrap_or(rest);
        return Said::Closed(PathBuf::from(path.trim()));
    }
    // The status line: both cameras at a measured rate.
    let fps = |camera: &str| {
        line.split(&format!("| {camera} "))
            .nth(1)
            .and_then(|rest| rest.split(" fps").next())
            .and_then(|n| n.parse::<f64>().ok())
    };
    if line.starts_with("[eyegate] gate")
        && fps("left").is_some_and(|f| f > 0.0)
        && line
            .split(", right ")
            .nth(1)
            .and_then(|rest| rest.split(" fps").next())
            .and_then(|n| n.parse::<f64>().ok())
            .is_some_and(|f| f > 0.0)
    {
        return Said::Streaming;
    }
    Said::Other
}

/// One node's samples.
#[derive(Default)]
struct NodeSamples {
    pid: u32,
    restarts: u32,
    samples: Vec<Sample>,
}

#[derive(Clone, Copy)]
struct Sample {
    /// Since the soak began, s.
    at: f64,
    cpu_s: f64,
    rss: u64,
    /// RSS less shared memory.
    own: u64,
}

struct Run {
    /// What the recorder ran with, over the demo's.
    label: String,
    summary: Value,
    /// The last file's `eyegate recording info`: the recorder's counts.
    recorder_counts: String,
    bytes: u64,
    nodes: BTreeMap<String, NodeSamples>,
    /// Seconds since the soak began: cameras streaming, end of settling, stop.
    streaming_at: f64,
    settled_at: f64,
    stopped_at: f64,
    page: String,
}

fn spawn_log_reader(child: &mut Child, log: PathBuf) -> Result<mpsc::Receiver<String>, String> {
    let stderr = child.stderr.take().ok_or("no stderr of eyegate launch")?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut file = std::fs::File::create(&log).ok();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(f) = file.as_mut() {
                let _ = writeln!(f, "{line}");
            }
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok(rx)
}

/// The page's last report, kept by a reader thread.
fn watch_page(http: u16) -> Result<(Child, std::sync::Arc<std::sync::Mutex<String>>), String> {
    let modules = node_tools()?;
    let mut browser = Command::new("node")
        .arg(workspace().join("xtask/browser/watch.cjs"))
        .arg(format!("http://127.0.0.1:{http}/"))
        .env("EYEGATE_NODE_MODULES", &modules)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot run node: {e}"))?;
    let last = std::sync::Arc::new(std::sync::Mutex::new(String::from("no report")));
    let kept = last.clone();
    let stdout = browser.stdout.take().ok_or("no stdout of the browser")?;
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Ok(mut l) = kept.lock() {
                *l = line;
            }
        }
    });
    Ok((browser, last))
}

fn stop(child: &mut Child, signal: i32, within: Duration) -> bool {
    // Reaped already: its pid may be another process's by now.
    if let Ok(Some(_)) = child.try_wait() {
        return true;
    }
    // SAFETY: a signal to our own child, not yet reaped.
    unsafe { libc::kill(child.id() as i32, signal) };
    let until = Instant::now() + within;
    while Instant::now() < until {
        if let Ok(Some(_)) = child.try_wait() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
    false
}

/// A run: the build's binaries (`None`: this tree's) and the recorder's arguments.
type RunSpec<'a> = (&'a Option<PathBuf>, &'a [(String, String)]);

fn one(
    options: &Options,
    index: usize,
    (bin, recorder): RunSpec,
    dir: &Path,
) -> Result<Run, String> {
    let room = format!("soak-{}-{index}", std::process::id());
    let (file, http) = launch_file(&room, dir, recorder)?;
    let summary = dir.join(format!("summary-{index}.json"));
    let eyegate = bin
        .clone()
        .unwrap_or_else(|| target_dir().join("release"))
        .join("eyegate");
    let began = Instant::now();
    let mut launcher = Command::new(&eyegate)
        .arg("launch")
        .arg(&file)
        .args(["--status", "--summary"])
        .arg(&summary)
        .args(["--latency-after", &format!("{}s", options.settle)])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot run {}: {e}", eyegate.display()))?;
    let log = dir.join(format!("launch-{index}.log"));
    let lines = spawn_log_reader(&mut launcher, log.clone())?;
    let mut nodes = BTreeMap::new();
    // The launcher itself: the supervisor and the summary's collector.
    nodes.insert(
        "eyegate launch".to_owned(),
        NodeSamples {
            pid: launcher.id(),
            ..NodeSamples::default()
        },
    );
    let mut run = Run {
        label: run_label(bin, recorder),
        summary: Value::Null,
        recorder_counts: String::new(),
        bytes: 0,
        nodes,
        streaming_at: 0.0,
        settled_at: 0.0,
        stopped_at: 0.0,
        page: String::new(),
    };
    let mut browser: Option<(Child, std::sync::Arc<std::sync::Mutex<String>>)> = None;
    let mut streaming: Option<Instant> = None;
    let mut next_sample = Instant::now();
    let mut last_progress = Instant::now();
    let outcome = loop {
        if let Ok(Some(status)) = launcher.try_wait() {
            break Err(format!(
                "eyegate launch stopped by itself ({status}); its log: {}",
                log.display()
            ));
        }
        while let Ok(line) = lines.try_recv() {
            match parse_line(&line) {
                Said::Started { node, pid } => {
                    let n = run.nodes.entry(node).or_default();
                    if n.pid != 0 {
                        n.restarts += 1;
                    }
                    n.pid = pid;
                }
                Said::Closed(path) => {
                    // Closed: its size counts, and it goes (a long soak would fill the disk).
                    run.bytes += std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                    let _ = std::fs::remove_file(&path);
                }
                Said::Streaming if streaming.is_none() => {
                    streaming = Some(Instant::now());
                    run.streaming_at = began.elapsed().as_secs_f64();
                    eprintln!(
                        "xtask: both cameras streaming after {:.0} s; settling {} s, then {} s measured",
                        run.streaming_at, options.settle, options.seconds
                    );
                }
                _ => {}
            }
        }
        if browser.is_none() && std::net::TcpStream::connect(("127.0.0.1", http)).is_ok() {
            browser = Some(watch_page(http)?);
        }
        if Instant::now() >= next_sample {
            next_sample += SAMPLE_EVERY;
            let t = began.elapsed().as_secs_f64();
            for n in run.nodes.values_mut() {
                if let (Some(cpu_s), Some((rss, own))) = (cpu_seconds(n.pid), rss_bytes(n.pid)) {
                    n.samples.push(Sample {
                        at: t,
                        cpu_s,
                        rss,
                        own,
                    });
                }
            }
        }
        match streaming {
            None if began.elapsed() > STREAMING_WITHIN => {
                break Err(format!(
                    "the cameras did not stream within {} s; the launcher's log: {}",
                    STREAMING_WITHIN.as_secs(),
                    log.display()
                ));
            }
            Some(at) => {
                let elapsed = at.elapsed().as_secs();
                if run.settled_at == 0.0 && elapsed >= options.settle {
                    run.settled_at = began.elapsed().as_secs_f64();
                }
                if elapsed >= options.settle + options.seconds {
                    break Ok(());
                }
                if last_progress.elapsed() >= Duration::from_secs(30) {
                    last_progress = Instant::now();
                    eprintln!(
                        "xtask: soak {elapsed} of {} s",
                        options.settle + options.seconds
                    );
                }
            }
            None => {}
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    run.stopped_at = began.elapsed().as_secs_f64();
    if let Some((mut b, last)) = browser {
        let _ = b.kill();
        let _ = b.wait();
        run.page = last.lock().map(|l| l.clone()).unwrap_or_default();
    }
    // The launcher stops the graph in order and writes its summary.
    if !stop(&mut launcher, libc::SIGINT, Duration::from_secs(60)) {
        return Err(format!(
            "eyegate launch did not stop within 60 s of SIGINT; its log: {}",
            log.display()
        ));
    }
    outcome?;
    while let Ok(line) = lines.recv_timeout(Duration::from_secs(2)) {
        if let Said::Closed(path) = parse_line(&line) {
            run.bytes += std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            // The run's last file carries the recorder's counts over the whole run.
            let info = Command::new(&eyegate)
                .args(["recording", "info"])
                .arg(&path)
                .output()
                .map_err(|e| e.to_string())?;
            run.recorder_counts = String::from_utf8_lossy(&info.stdout)
                .lines()
                .find(|l| l.starts_with("drops: "))
                .unwrap_or("drops: not in the file")
                .to_owned();
            let _ = std::fs::remove_file(&path);
        }
    }
    run.summary = serde_json::from_str(
        &std::fs::read_to_string(&summary).map_err(|e| format!("{}: {e}", summary.display()))?,
    )
    .map_err(|e| format!("{}: {e}", summary.display()))?;
    Ok(run)
}

fn ms(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Prints the run's report; false if a bound is not met.
fn report(options: &Options, run: &Run) -> bool {
    let s = &run.summary;
    let mut met = true;
    let measured = run.stopped_at - run.settled_at;
    println!(
        "\n### Soak: launch/sim.toml, {}, {:.0} s measured after {} s of settling (cameras streaming {:.0} s after the start)\n",
        run.label, measured, options.settle, run.streaming_at
    );
    println!("| stage | samples | p50 ms | p99 ms | p99.9 ms | max ms |");
    println!("|---|---|---|---|---|---|");
    let l = &s["latency"];
    let mut rows: Vec<(String, &Value)> = ["left", "right"]
        .iter()
        .map(|c| {
            (
                format!("frame -> features ({c})"),
                &l["frame_to_features"][*c],
            )
        })
        .collect();
    rows.push(("features -> gaze".into(), &l["features_to_gaze"]));
    rows.push(("gaze -> gate".into(), &l["gaze_to_gate"]));
    rows.push(("gate -> beam interface".into(), &l["gate_to_beam"]));
    rows.push(("**frame -> gate**".into(), &l["frame_to_gate"]));
    for (name, v) in &rows {
        println!(
            "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            v["samples"],
            ms(&v["p50_ms"]),
            ms(&v["p99_ms"]),
            ms(&v["p999_ms"]),
            ms(&v["max_ms"])
        );
    }
    let whole = &l["frame_to_gate"];
    let got = [
        ms(&whole["p99_ms"]),
        ms(&whole["p999_ms"]),
        ms(&whole["max_ms"]),
    ];
    println!();
    for ((name, bound), got) in ["p99", "p99.9", "max"].iter().zip(BUDGET_MS).zip(got) {
        let ok = got <= bound;
        met &= ok;
        println!(
            "- frame -> gate {name} {got:.3} ms, bound {bound} ms: {}",
            if ok { "met" } else { "NOT MET" }
        );
    }
    let mut dropped = 0u64;
    for camera in ["left", "right"] {
        let c = &s["cameras"][camera];
        dropped += c["frames_dropped"].as_u64().unwrap_or(0);
        println!(
            "- camera {camera}: {} frames published ({:.1} fps), {} dropped, {} features",
            c["frames_published"],
            ms(&c["measured_fps"]),
            c["frames_dropped"],
            c["features"]
        );
    }
    // The cameras' own count is their drops above; the recorder's comes from its file.
    let skipped: Vec<String> = s["skipped_frames_by_node"]
        .as_object()
        .map(|m| {
            m.iter()
                .filter(|(node, _)| !node.starts_with("camera") && *node != "recorder")
                .map(|(node, n)| {
                    dropped += n.as_u64().unwrap_or(0);
                    format!("{node} {n}")
                })
                .collect()
        })
        .unwrap_or_default();
    println!(
        "- frames skipped by the nodes that process them: {}",
        skipped.join(", ")
    );
    println!("- recorder: {}", run.recorder_counts);
    let recorder_dropped: u64 = run
        .recorder_counts
        .split("; results")
        .next()
        .unwrap_or("")
        .split(',')
        .filter_map(|part| part.split_whitespace().last()?.parse::<u64>().ok())
        .sum();
    let results_dropped: u64 = run
        .recorder_counts
        .split("; results ")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .and_then(|n| n.trim().parse::<u64>().ok())
        // Bus messages the recorder's full queue refused are results lost too.
        .map(|results| {
            results
                + run
                    .recorder_counts
                    .split("; bus messages ")
                    .nth(1)
                    .and_then(|rest| rest.split(';').next())
                    .and_then(|n| n.trim().parse::<u64>().ok())
                    .unwrap_or(0)
        })
        .unwrap_or(u64::MAX);
    dropped += recorder_dropped;
    let ok = dropped == 0;
    met &= ok;
    println!(
        "- frames dropped anywhere (cameras, nodes, recorder): {dropped}: {}",
        if ok { "met" } else { "NOT MET" }
    );
    let ok = results_dropped == 0;
    met &= ok;
    println!(
        "- results lost (the recorder's count of gaps and of bus messages it dropped): {}: {}",
        if results_dropped == u64::MAX {
            "unknown".to_owned()
        } else {
            results_dropped.to_string()
        },
        if ok { "met" } else { "NOT MET" }
    );
    let streamed = (run.stopped_at - run.streaming_at).max(1e-9);
    println!(
        "- recording: {:.0} MB in {streamed:.0} s of streaming, {:.1} MB/s",
        run.bytes as f64 / 1e6,
        run.bytes as f64 / 1e6 / streamed
    );
    println!(
        "- gate: beam on {:.1} % of the time, inhibits by reason (s): {}",
        ms(&s["timeline"]["beam_on_fraction"]) * 100.0,
        s["timeline"]["inhibit_ms_by_reason"]
            .as_object()
            .map(|m| {
                m.iter()
                    .map(|(r, v)| format!("{r} {:.1}", ms(v) / 1e3))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default()
    );
    println!("- the page: {}", run.page);
    println!(
        "\n| node | CPU % of a core | RSS MB (with shared memory) | own RSS after settling MB | own RSS after it, min–max MB | change | restarts |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, n) in &run.nodes {
        let window: Vec<&Sample> = n
            .samples
            .iter()
            .filter(|s| s.at >= run.settled_at)
            .collect();
        let (Some(first), Some(last)) = (window.first(), window.last()) else {
            println!(
                "| {name} | no samples after settling | | | | | {} |",
                n.restarts
            );
            met = false;
            continue;
        };
        let cpu = 100.0 * (last.cpu_s - first.cpu_s) / (last.at - first.at).max(1e-9);
        let reference = first.own as f64;
        let (lo, hi) = window
            .iter()
            .fold((u64::MAX, 0), |(lo, hi), s| (lo.min(s.own), hi.max(s.own)));
        let change = (hi as f64 - reference).max(reference - lo as f64) / reference;
        let ok = change <= RSS_FLAT && n.restarts == 0;
        met &= ok;
        println!(
            "| {name} | {cpu:.1} | {:.1} | {:.1} | {:.1}–{:.1} | {:.2} %{} | {} |",
            last.rss as f64 / 1e6,
            reference / 1e6,
            lo as f64 / 1e6,
            hi as f64 / 1e6,
            change * 100.0,
            if ok { "" } else { " NOT MET" },
            n.restarts
        );
    }
    met
}

pub fn run(args: &[String]) -> Result<(), String> {
    let options = parse_args(args)?;
    packages::ensure_for_tests()?;
    build()?;
    let dir = target_dir().join("soak");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let mut all_met = true;
    let runs: Vec<RunSpec> = options
        .bins
        .iter()
        .flat_map(|bin| options.variants.iter().map(move |v| (bin, v.as_slice())))
        .collect();
    for (index, &(bin, variant)) in runs.iter().enumerate() {
        eprintln!(
            "xtask: soak {} of {}: launch/sim.toml with {}: {} s settling, {} s measured",
            index + 1,
            runs.len(),
            run_label(bin, variant),
            options.settle,
            options.seconds
        );
        let run = one(&options, index, (bin, variant), &dir)?;
        all_met &= report(&options, &run);
    }
    // The recordings are gone (deleted as they closed); the launcher's log and summary stay.
    eprintln!("xtask: the launcher's log and summary: {}", dir.display());
    if all_met {
        Ok(())
    } else {
        Err("soak: a bound was not met (above)".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorder_line_takes_the_soaks_folder_and_overrides() {
        let launch = "x\nargs = { dir = \"recordings\", keep_gb = 20, full_hz = 1 }\ny";
        let (from, to) = recorder_args(
            launch,
            Path::new("/tmp/s"),
            &[
                ("full_hz".into(), "5".into()),
                ("images".into(), "\"raw\"".into()),
            ],
        )
        .unwrap();
        assert_eq!(
            from,
            "args = { dir = \"recordings\", keep_gb = 20, full_hz = 1 }"
        );
        assert_eq!(
            to,
            "args = { dir = \"/tmp/s\", full_hz = 5, rotate_min = 1, images = \"raw\" }"
        );
        assert!(recorder_args("args = { http = 1 }", Path::new("/t"), &[]).is_err());
    }

    #[test]
    fn the_launchers_lines_are_read() {
        assert!(matches!(
            parse_line("[eyegate] started detector-left (pid 4242)"),
            Said::Started { node, pid: 4242 } if node == "detector-left"
        ));
        assert!(matches!(
            parse_line("[recorder] recorder: closed /tmp/a.mcap"),
            Said::Closed(p) if p == Path::new("/tmp/a.mcap")
        ));
        assert!(matches!(
            parse_line("[recorder] recorder: closed /tmp/b.mcap (12 bus messages, 3 crops)"),
            Said::Closed(p) if p == Path::new("/tmp/b.mcap")
        ));
        let status =
            "[eyegate] gate ENABLE | left 224 fps, right 223 fps | frame->gate p50 1.00 ms";
        assert!(matches!(parse_line(status), Said::Streaming));
        let starting =
            "[eyegate] gate: no data | left 0 fps, right 0 fps | frame->gate p50 0.00 ms";
        assert!(matches!(parse_line(starting), Said::Other));
    }

    #[test]
    fn arguments_are_checked() {
        let args = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let o = parse_args(&args(&["--for", "600", "--full-hz", "2,5"])).unwrap();
        let rates: Vec<_> = o.variants.iter().map(|v| v[0].1.as_str()).collect();
        assert_eq!((o.seconds, o.settle, rates), (600, 60, vec!["2", "5"]));
        let o = parse_args(&args(&["--recorder", "crop_px = \"pupil\", full_hz = 1"])).unwrap();
        assert_eq!(o.variants.len(), 1);
        assert_eq!(o.variants[0][0], ("crop_px".into(), "\"pupil\"".into()));
        assert!(parse_args(&args(&["--recorder", "crop_px"])).is_err());
        let o = parse_args(&args(&[])).unwrap();
        assert_eq!(o.variants, vec![Vec::new()]);
        assert_eq!(o.bins, vec![None]);
        let dir = std::env::temp_dir().join(format!("soak-bin-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let old = dir.display().to_string();
        let e = parse_args(&args(&["--bin", &old])).err().unwrap();
        assert!(e.contains("no `eyegate` there"), "{e}");
        std::fs::write(dir.join("eyegate"), "").unwrap();
        let o = parse_args(&args(&["--bin", &old, "--bin", "release"])).unwrap();
        assert_eq!(o.bins, vec![Some(dir.clone()), None]);
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(parse_args(&args(&["--for"])).is_err());
        assert!(parse_args(&args(&["--for", "ten"])).is_err());
        assert!(parse_args(&args(&["--full-hz", "-1"])).is_err());
        assert!(parse_args(&args(&["--bogus", "1"])).is_err());
    }
}
