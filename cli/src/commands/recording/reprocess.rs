//! `eyegate recording reprocess`: the recorded frames and operator commands through today's
//! detector, watchdog, solver and arbiter, in a graph of their own built from the recorded
//! launch file, and every difference from the recorded results.
//!
//! Frames go one at a time per camera: the next frame of a camera is published only when its
//! features and motion for the previous one have arrived, and a new pair only when the gaze
//! of the previous pair has. No node skips a frame for being late, so the same file gives
//! the same detector, watchdog and solver outputs every time. The arbiter's deadlines and
//! settle time run on its own clock (docs/design.md §6), so its verdict may move by a frame around a
//! transition: `--gate-frames` says how far.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::Path;
use std::process::{Child, Command as Process, ExitCode, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde_json::Value;

use messages::{CameraState, Names, NodeName, OperatorCommand, Reason, Room, TopicKind};
use recording::layout::{self, CALIBRATION_ATTACHMENT, LAUNCH_ATTACHMENT, PLAN_ATTACHMENT};
use recording::{Entry, Recording};

use super::replay::{self, Output, Pace, Progress};

/// The nodes whose results are re-made; everything else of the recorded graph stays out.
const REPROCESSED: [&str; 4] = ["detector", "watchdog", "solver", "arbiter"];
/// SCHED_FIFO priority of the player while it stands in for the cameras.
const CAMERA_PRIORITY: u8 = 50;
/// How long one frame's results may take before they count as missing.
const RESULT_WAIT: Duration = Duration::from_millis(500);

/// The newest frame each result stream has reached.
#[derive(Default)]
struct Reached {
    features: [Option<u64>; 2],
    motion: [Option<u64>; 2],
    gaze: Option<u64>,
}

struct Collected {
    reached: Mutex<Reached>,
    /// Capture to arrival of each re-made gaze sample, ns: how far re-processing kept pace.
    gaze_age_ns: Mutex<Vec<i64>>,
    changed: Condvar,
    outputs: Mutex<Vec<(TopicKind, Value)>>,
}

fn frame_of(value: &Value) -> Option<u64> {
    value.get("stamp")?.get("frame_id")?.as_u64()
}

fn camera_index(value: &Value) -> Option<usize> {
    match value.get("camera")?.as_str()? {
        "Left" => Some(0),
        "Right" => Some(1),
        _ => None,
    }
}

/// A graph of today's nodes, started by `eyegate launch` from a rewritten launch file.
struct Graph {
    child: Child,
    dir: std::path::PathBuf,
}

impl Drop for Graph {
    fn drop(&mut self) {
        // SAFETY: plain syscall on our child.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                let _ = std::fs::remove_dir_all(&self.dir);
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// The recorded launch file with its room, endpoints, files and keys replaced and only the
/// re-processed nodes kept. Returns the file's text, the room, the endpoint and the names of
/// the recorded graph's cameras (the player stands in for them).
fn rewrite_launch(
    text: &str,
    room: &str,
    endpoint: &str,
    has: (bool, bool),
) -> anyhow::Result<(String, Vec<String>, Vec<String>)> {
    let mut doc: toml::Table = text.parse().context("the recorded launch file")?;
    doc.insert("room".into(), room.into());
    for (key, present, file) in [
        ("calibration", has.0, CALIBRATION_ATTACHMENT),
        ("plan", has.1, PLAN_ATTACHMENT),
    ] {
        if present {
            doc.insert(key.into(), file.into());
        } else {
            doc.remove(key);
        }
    }
    // The keys are made before, for the whole recorded graph: the player signs as its
    // cameras.
    doc.insert("keys".into(), "keys".into());
    doc.insert("generate_keys".into(), false.into());
    doc.remove("hosts");
    let mut zenoh = doc
        .get("zenoh")
        .and_then(|z| z.as_table())
        .cloned()
        .unwrap_or_default();
    zenoh.insert("listen".into(), toml::Value::Array(vec![endpoint.into()]));
    zenoh.remove("connect");
    doc.insert("zenoh".into(), zenoh.into());
    let nodes = doc
        .get("node")
        .and_then(|n| n.as_array())
        .cloned()
        .unwrap_or_default();
    let mut kept = Vec::new();
    let mut cameras = Vec::new();
    let mut names = Vec::new();
    for node in nodes {
        let Some(table) = node.as_table() else {
            continue;
        };
        let run = table.get("run").and_then(|r| r.as_str()).unwrap_or("");
        let name = table.get("name").and_then(|r| r.as_str()).unwrap_or("");
        if run == "camera" {
            cameras.push(name.to_owned());
        }
        if REPROCESSED.contains(&run) {
            let mut table = table.clone();
            table.remove("host");
            names.push(name.to_owned());
            kept.push(toml::Value::Table(table));
        }
    }
    anyhow::ensure!(
        !kept.is_empty(),
        "the recorded launch file runs none of {REPROCESSED:?}"
    );
    doc.insert("node".into(), toml::Value::Array(kept));
    Ok((toml::to_string(&doc)?, names, cameras))
}

#[derive(clap::Args, Debug)]
pub struct ReprocessArgs {
    /// The recording (.mcap).
    pub file: std::path::PathBuf,
    /// Feed the frames N times faster than recorded (0.5 = half speed).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Largest numeric difference that is not a difference.
    #[arg(long, default_value_t = 1e-9)]
    pub tolerance: f64,
    /// A gate verdict may differ within this many frames of a change of the recorded verdict
    /// (state, mode or reasons): the arbiter's deadlines and settle time run on its own clock.
    #[arg(long, default_value_t = 2)]
    pub gate_frames: u64,
    /// Write the re-processed results as JSON lines here.
    #[arg(long, value_name = "FILE")]
    pub outputs: Option<std::path::PathBuf>,
}

pub fn run(args: &ReprocessArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.speed.is_finite() && args.speed > 0.0,
        "--speed must be a positive number"
    );
    let recording = Recording::open(&args.file)?;
    let recording = &recording;
    let file = recording.path();
    let found = replay::attachments(recording);
    let launch_text = String::from_utf8(replay::need(&found, LAUNCH_ATTACHMENT, file)?)
        .context("the recorded launch file is not UTF-8")?;
    let dir = std::env::temp_dir().join(format!("eyegate-reprocess-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    for name in [CALIBRATION_ATTACHMENT, PLAN_ATTACHMENT] {
        if let Some(data) = found.get(name) {
            std::fs::write(dir.join(name), data)?;
        }
    }
    let room = Room::new(&format!("reprocess-{}", std::process::id()))?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let (text, nodes, cameras) = rewrite_launch(
        &launch_text,
        room.as_str(),
        &endpoint,
        (
            found.contains_key(CALIBRATION_ATTACHMENT),
            found.contains_key(PLAN_ATTACHMENT),
        ),
    )?;
    let launch_file = dir.join("launch.toml");
    std::fs::write(&launch_file, text)?;
    // Keys for every node of the recorded graph, cameras included (the player is them).
    let mut recorded: toml::Table = launch_text.parse().context("the recorded launch file")?;
    recorded.insert("room".into(), room.as_str().into());
    let recorded_file = dir.join("recorded-launch.toml");
    std::fs::write(&recorded_file, toml::to_string(&recorded)?)?;
    let keys = crate::keys::KeyDir(dir.join("keys"));
    crate::keys::ensure(&keys, &crate::launchfile::load(&recorded_file)?.file, &[])?;
    let log = std::fs::File::create(dir.join("launch.log"))?;
    eprintln!(
        "reprocess: starting {} in room {room} (log {})",
        nodes.join(", "),
        dir.join("launch.log").display()
    );
    let child = Process::new(std::env::current_exe()?)
        .arg("launch")
        .arg(&launch_file)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("starting the re-processing graph")?;
    let graph = Graph {
        child,
        dir: dir.clone(),
    };

    // The player stands in for the cameras: it runs at their priority (sim.toml's 50) if it
    // may, so that its frames come as evenly as theirs did; its Zenoh threads inherit it.
    if let Err(e) = nodekit::sched::this_thread(Some(CAMERA_PRIORITY)) {
        eprintln!(
            "reprocess: runs without real-time priority ({e}): the arbiter may see late frames"
        );
    }
    let names = Names::new(room.clone());
    let bus = replay::open_bus(&names, vec![endpoint], false)?;
    // The player is the graph's cameras: the arbiter requires them alive.
    let _alive: Vec<_> = cameras
        .iter()
        .filter_map(|c| NodeName::new(c).ok())
        .map(|c| bus.declare_alive(&c))
        .collect::<Result<_, _>>()?;
    wait_alive(&bus, &nodes, &graph)?;

    let collected = Arc::new(Collected {
        reached: Mutex::new(Reached::default()),
        gaze_age_ns: Mutex::new(Vec::new()),
        changed: Condvar::new(),
        outputs: Mutex::new(Vec::new()),
    });
    let sink = collected.clone();
    let classify = names.clone();
    // The results are compared with the recording's only if the re-processing graph's
    // nodes signed them: its trust file was made above.
    let trust = keys.load_trust()?;
    let refused = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let refusals = refused.clone();
    let _results = bus.subscribe_raw(&names.everything(), move |key, bytes| {
        let Some(kind) = classify.classify(key) else {
            return;
        };
        if !matches!(
            kind,
            TopicKind::Features(_) | TopicKind::Motion | TopicKind::Gaze | TopicKind::Gate
        ) {
            return;
        }
        let Ok(opened) = trust.verify(key, bytes) else {
            refusals.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            return;
        };
        let Ok(json) = layout::wire_to_json(&kind, opened.body) else {
            refusals.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            return;
        };
        let Ok(value) = serde_json::from_slice::<Value>(&json.json) else {
            return;
        };
        let frame = frame_of(&value);
        if let Ok(mut reached) = sink.reached.lock() {
            match (&kind, frame) {
                (TopicKind::Features(c), Some(f)) => reached.features[c.index()] = Some(f),
                (TopicKind::Motion, Some(f)) => {
                    if let Some(c) = camera_index(&value) {
                        reached.motion[c] = Some(f);
                    }
                }
                (TopicKind::Gaze, Some(f)) => {
                    reached.gaze = Some(f);
                    let capture = value
                        .get("stamp")
                        .and_then(|s| s.get("capture_ns"))
                        .and_then(Value::as_i64);
                    if let (Some(capture), Ok(mut ages)) = (capture, sink.gaze_age_ns.lock()) {
                        ages.push(nodekit::realtime_ns() - capture);
                    }
                }
                _ => {}
            }
        }
        sink.changed.notify_all();
        if let Ok(mut outputs) = sink.outputs.lock() {
            outputs.push((kind, value));
        }
    })?;
    // Zenoh declares a new session's routes asynchronously: let them settle before the first
    // message (a lost first frame would be a difference).
    std::thread::sleep(Duration::from_millis(300));

    let mut out = Output::new(&bus, &names, "eyegate-reprocess")?;
    out.sign_with(&keys)?;
    out.retime = true;
    let mut pace = Pace::new(args.speed);
    let mut progress = Progress::new(recording.len());
    let mut recorded: Vec<(TopicKind, Value)> = Vec::new();
    let mut step = Lockstep::default();
    let mut damage = Vec::new();
    // The file is read (and its chunks decompressed) on a thread of its own, so that the
    // frames go out as evenly as the cameras sent them: a late frame is a stale input to the
    // arbiter, and a different verdict.
    let (tx, rx) = std::sync::mpsc::sync_channel(256);
    std::thread::scope(|scope| -> anyhow::Result<()> {
        scope.spawn(move || {
            let _ = nodekit::sched::this_thread(None);
            let mut entries = recording.entries();
            while let Some(entry) = entries.next() {
                if tx.send((entry, entries.offset())).is_err() {
                    break;
                }
            }
        });
        for (entry, offset) in rx {
            let entry = match entry {
                Ok(entry) => entry,
                Err(d) => {
                    progress.clear();
                    eprintln!("{}: {d} (re-processing what is valid)", file.display());
                    damage.push(d);
                    continue;
                }
            };
            let Entry::Message { channel, data, .. } = entry else {
                continue;
            };
            match &channel.kind {
                Some(
                    kind @ (TopicKind::Features(_)
                    | TopicKind::Motion
                    | TopicKind::Gaze
                    | TopicKind::Gate),
                ) => {
                    if let Ok(value) = serde_json::from_slice::<Value>(&data) {
                        recorded.push((kind.clone(), value));
                    }
                }
                Some(TopicKind::Command) => {
                    let command: OperatorCommand = layout::json_to(&data)?;
                    step.held
                        .push_back((command.issued_ns, Held::Command(command)));
                }
                Some(TopicKind::CameraState(_)) => {
                    let state: CameraState = layout::json_to(&data)?;
                    step.held
                        .push_back((state.produced_ns, Held::Camera(state)));
                }
                Some(_) => {}
                None => {
                    out.frame(&channel.topic, &data, recording.names())?;
                    while step.publish(&mut out, &mut pace, &collected, false)? {
                        step.release(&mut out, &cameras, false)?;
                    }
                }
            }
            progress.show(offset, &format!("{} frames", step.frames));
        }
        Ok(())
    })?;
    while step.publish(&mut out, &mut pace, &collected, true)? {
        step.release(&mut out, &cameras, false)?;
    }
    step.finish(&collected);
    step.release(&mut out, &cameras, true)?;
    let Lockstep {
        replayed,
        late,
        frames,
        ..
    } = step;
    // The arbiter's verdict on the last gaze.
    std::thread::sleep(Duration::from_millis(50));
    progress.clear();
    // The player's shared memory goes before the graph's launcher removes the room's files.
    drop(out);
    drop(graph);
    let outputs = collected
        .outputs
        .lock()
        .map(|o| o.clone())
        .unwrap_or_default();
    if let Some(path) = &args.outputs {
        write_outputs(path, &outputs)?;
    }
    // Results of frames the recording lacks (the recorder dropped them, or they came before
    // its first frame) cannot be made again.
    let was_replayed = |topic: &str, frame: u64| match topic {
        "features/left" | "motion/left" => replayed[0].contains(&frame),
        "features/right" | "motion/right" => replayed[1].contains(&frame),
        _ => replayed[0].contains(&frame) && replayed[1].contains(&frame),
    };
    let first_replayed = |topic: &str| match topic {
        "features/left" | "motion/left" => replayed[0].first().copied(),
        "features/right" | "motion/right" => replayed[1].first().copied(),
        _ => None,
    };
    let report = compare(
        &recorded,
        &outputs,
        args.tolerance,
        args.gate_frames,
        was_replayed,
        first_replayed,
    );
    let refused = refused.load(std::sync::atomic::Ordering::Relaxed);
    println!(
        "re-processed {frames} frames of {} through today's {}; {late} waits for results \
         timed out; {refused} results refused (unsigned, forged or undecodable)",
        file.display(),
        nodes.join(", ")
    );
    let mut ages = collected
        .gaze_age_ns
        .lock()
        .map(|a| a.clone())
        .unwrap_or_default();
    ages.sort_unstable();
    if let (Some(median), Some(max)) = (ages.get(ages.len() / 2), ages.last()) {
        println!(
            "capture to re-made gaze: median {:.2} ms, max {:.2} ms",
            *median as f64 / 1e6,
            *max as f64 / 1e6
        );
    }
    print!("{}", report.text);
    if report.not_recorded > 0 {
        println!(
            "  the recording lacks frames the nodes saw ({} results without their frame): \
             after such a gap the re-made results follow another history (tracking, \
             references, the solver's learnt optics)",
            report.not_recorded
        );
    }
    let failed = report.differences > 0 || late > 0 || refused > 0 || !damage.is_empty();
    println!(
        "{}",
        if failed {
            "DIFFERENCES beyond tolerance"
        } else {
            "no differences beyond tolerance"
        }
    );
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// A bus input of the re-processed nodes, held until the frames have caught up with it.
enum Held {
    Command(OperatorCommand),
    Camera(CameraState),
}

/// Frames published one at a time per camera, each after its camera's previous results, a
/// new pair after the previous pair's gaze.
#[derive(Default)]
struct Lockstep {
    pending: [Option<u64>; 2],
    published: [Option<u64>; 2],
    pair_pending: Option<u64>,
    replayed: [BTreeSet<u64>; 2],
    late: u64,
    frames: u64,
    /// Commands and camera states by their recorded time, waiting for the frames.
    held: std::collections::VecDeque<(i64, Held)>,
    /// When the newest published frame was published, as recorded.
    frame_published_ns: Option<i64>,
    /// When the cameras' last heartbeat went out (realtime).
    heartbeat_ns: i64,
}

impl Lockstep {
    /// Publishes the next frame in trigger order, if one is due; false when none was.
    fn publish(
        &mut self,
        out: &mut Output<'_>,
        pace: &mut Pace,
        collected: &Collected,
        all: bool,
    ) -> anyhow::Result<bool> {
        let Some((camera, next_id, published_ns)) = out.next_camera(all) else {
            return Ok(false);
        };
        // Each frame at its recorded time: the arbiter's deadlines and settle time see the
        // pace the cameras had.
        pace.wait(published_ns);
        // The results of this camera's previous frame first: its nodes take every frame.
        self.wait_camera(camera.index(), collected);
        // A newer trigger only after the solver has answered the previous pair.
        if let Some(n) = self.pair_pending
            && next_id > n
        {
            self.late += wait_for(collected, |r| r.gaze >= Some(n));
            self.pair_pending = None;
        }
        let Some((camera, frame_id, published_ns)) = out.next_frame(all)? else {
            return Ok(false);
        };
        self.frame_published_ns = Some(published_ns);
        let i = camera.index();
        self.pending[i] = Some(frame_id);
        self.published[i] = Some(frame_id);
        self.replayed[i].insert(frame_id);
        if self.published[1 - i] == Some(frame_id) {
            self.pair_pending = Some(frame_id);
        }
        self.frames += 1;
        Ok(true)
    }

    /// Publishes the held inputs whose recorded time the frames have reached (`all`: every
    /// one). Commands are signed again, for the new room and key, and issued now: the
    /// recorded signature was checked when it was recorded and would be a replay now.
    fn release(
        &mut self,
        out: &mut Output<'_>,
        cameras: &[String],
        all: bool,
    ) -> anyhow::Result<()> {
        // The cameras' heartbeats: the arbiter counts a node present on its signed health.
        let now = nodekit::realtime_ns();
        if now - self.heartbeat_ns >= 500_000_000 {
            self.heartbeat_ns = now;
            for camera in cameras {
                let Ok(node) = NodeName::new(camera) else {
                    continue;
                };
                let health = messages::Health {
                    node: camera.clone(),
                    produced_ns: now,
                    state: messages::HealthState::Ok,
                    rate_hz: 0.0,
                    skipped_frames: 0,
                    latency_p50_ns: 0,
                    latency_max_ns: 0,
                    detail: "played by eyegate recording reprocess".into(),
                };
                out.publish(&TopicKind::Health(node), messages::encode(&health))?;
            }
        }
        while let Some((at, _)) = self.held.front() {
            if !all && self.frame_published_ns.is_none_or(|p| p < *at) {
                break;
            }
            let Some((_, held)) = self.held.pop_front() else {
                break;
            };
            match held {
                Held::Command(mut command) => {
                    // Issued now, by the re-processing room's operator.
                    command.issued_ns = nodekit::realtime_ns();
                    command.operator = crate::keys::DEFAULT_OPERATOR.to_owned();
                    out.publish(&TopicKind::Command, messages::encode(&command))?;
                }
                Held::Camera(mut state) => {
                    // A status, not a result: as fresh now as it was then.
                    state.produced_ns = nodekit::realtime_ns();
                    let kind = TopicKind::CameraState(state.camera);
                    out.publish(&kind, messages::encode(&state))?;
                }
            }
        }
        Ok(())
    }

    /// Waits (bounded) for the features and motion of camera `i`'s last published frame.
    fn wait_camera(&mut self, i: usize, collected: &Collected) {
        if let Some(n) = self.pending[i].take() {
            self.late += wait_for(collected, |r| {
                r.features[i] >= Some(n) && r.motion[i] >= Some(n)
            });
        }
    }

    fn finish(&mut self, collected: &Collected) {
        for i in 0..2 {
            self.wait_camera(i, collected);
        }
        if let Some(n) = self.pair_pending.take() {
            self.late += wait_for(collected, |r| r.gaze >= Some(n));
        }
    }
}

/// Waits (bounded) until `done` holds; 1 if it timed out.
fn wait_for(collected: &Collected, done: impl Fn(&Reached) -> bool) -> u64 {
    let deadline = Instant::now() + RESULT_WAIT;
    let Ok(mut reached) = collected.reached.lock() else {
        return 1;
    };
    while !done(&reached) {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return 1;
        }
        match collected.changed.wait_timeout(reached, left) {
            Ok((guard, _)) => reached = guard,
            Err(_) => return 1,
        }
    }
    0
}

fn wait_alive(bus: &transport::Bus, nodes: &[String], graph: &Graph) -> anyhow::Result<()> {
    let alive = Arc::new((Mutex::new(BTreeSet::new()), Condvar::new()));
    let seen = alive.clone();
    let _watch = bus.watch_alive(move |node, up| {
        if let Ok(mut set) = seen.0.lock() {
            if up {
                set.insert(node.to_string());
            } else {
                set.remove(node.as_str());
            }
        }
        seen.1.notify_all();
    })?;
    let deadline = Instant::now() + Duration::from_secs(60);
    let (lock, changed) = &*alive;
    let mut set = lock.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    while !nodes.iter().all(|n| set.contains(n)) {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            let missing: Vec<_> = nodes.iter().filter(|n| !set.contains(*n)).collect();
            anyhow::bail!(
                "re-processing graph: {missing:?} not alive after 60 s (see {})",
                graph.dir.join("launch.log").display()
            );
        }
        set = changed
            .wait_timeout(set, left.min(Duration::from_millis(200)))
            .map_err(|_| anyhow::anyhow!("poisoned"))?
            .0;
    }
    Ok(())
}

/// A result's identity: its topic, camera and frame; `None` for one without a frame.
fn identity(kind: &TopicKind, value: &Value) -> Option<(String, u64)> {
    let frame = frame_of(value)?;
    let topic = match kind {
        TopicKind::Features(c) => format!("features/{c}"),
        TopicKind::Motion => match camera_index(value)? {
            0 => "motion/left".into(),
            _ => "motion/right".into(),
        },
        TopicKind::Gaze => "gaze".into(),
        TopicKind::Gate => "gate".into(),
        _ => return None,
    };
    Some((topic, frame))
}

/// Fields that are not results: times (re-processing runs on today's clock), signatures
/// (another key), sequence numbers.
fn ignored(path: &str) -> bool {
    let last = path.rsplit('.').next().unwrap_or(path);
    let last = last.split('[').next().unwrap_or(last);
    // The reference epoch is random per reference: today's run has its own.
    last.ends_with("_ns") || last == "seq" || last == "reference_epoch"
}

/// The first message of each identity (a stalled stream repeats its last frame).
fn by_identity(messages: &[(TopicKind, Value)]) -> BTreeMap<(String, u64), Vec<(String, Value)>> {
    let mut map = BTreeMap::new();
    for (kind, value) in messages {
        let Some(id) = identity(kind, value) else {
            continue;
        };
        map.entry(id).or_insert_with(|| {
            let mut flat = Vec::new();
            layout::flatten(value, &mut String::new(), &mut flat);
            flat.retain(|(path, _)| !ignored(path));
            flat
        });
    }
    map
}

#[derive(Default)]
struct TopicReport {
    recorded: u64,
    /// Recorded results whose frames are not in the recording.
    not_replayed: u64,
    /// Of those, the ones after the recording's first frame (gaps, not its start).
    gaps: u64,
    compared: u64,
    missing: u64,
    extra: u64,
    differing: u64,
    excused: u64,
    /// Gate verdicts that differ only by reasons of timing (stale inputs, settling after
    /// them, startup): the live run's and the re-processing's own scheduling, not the frames.
    timing: u64,
    largest: Option<(f64, String, u64)>,
    /// The first few differences, for the report: frame and each field's recorded and re-made
    /// value.
    examples: Vec<String>,
}

/// Differences shown per topic.
const EXAMPLES: usize = 3;

/// "field recorded -> re-made" for every field of a result that differs (reasons by name).
fn describe(old: &[(String, Value)], new: &HashMap<&str, &Value>, tolerance: f64) -> String {
    let show = |path: &str, v: Option<&Value>| match (path, v) {
        ("reasons", Some(v)) => v
            .as_u64()
            .map(|bits| messages::ReasonSet(bits as u32).to_string())
            .unwrap_or_else(|| v.to_string()),
        (_, Some(v)) => v.to_string(),
        (_, None) => "(none)".into(),
    };
    old.iter()
        .filter(|(path, value)| match (value, new.get(path.as_str())) {
            (Value::Number(a), Some(Value::Number(b))) => {
                let (a, b) = (
                    a.as_f64().unwrap_or(f64::NAN),
                    b.as_f64().unwrap_or(f64::NAN),
                );
                !((a - b).abs() <= tolerance)
            }
            (a, Some(b)) => a != *b,
            _ => true,
        })
        .map(|(path, value)| {
            format!(
                "{path} {} -> {}",
                show(path, Some(value)),
                show(path, new.get(path.as_str()).copied())
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

struct Report {
    text: String,
    differences: u64,
    /// Recorded results of frames inside the recording that it lacks (not before its first
    /// frame of each camera).
    not_recorded: u64,
}

fn compare(
    recorded: &[(TopicKind, Value)],
    outputs: &[(TopicKind, Value)],
    tolerance: f64,
    gate_frames: u64,
    was_replayed: impl Fn(&str, u64) -> bool,
    first_replayed: impl Fn(&str) -> Option<u64>,
) -> Report {
    let old = by_identity(recorded);
    let new = by_identity(outputs);
    let mut topics: BTreeMap<String, TopicReport> = BTreeMap::new();
    // Frames where the recorded verdict (state, mode or reasons) changed.
    let mut gate_states: Vec<(u64, Vec<Value>)> = old
        .iter()
        .filter(|((t, _), _)| t == "gate")
        .map(|((_, f), flat)| {
            let verdict = flat
                .iter()
                .filter(|(p, _)| p == "state" || p == "mode" || p == "reasons")
                .map(|(_, v)| v.clone())
                .collect();
            (*f, verdict)
        })
        .collect();
    gate_states.sort_by_key(|(f, _)| *f);
    let transitions: Vec<u64> = gate_states
        .windows(2)
        .filter(|w| w[0].1 != w[1].1)
        .map(|w| w[1].0)
        .collect();
    let near_transition = |f: u64| transitions.iter().any(|t| t.abs_diff(f) <= gate_frames);
    for ((topic, frame), fields) in &old {
        let report = topics.entry(topic.clone()).or_default();
        report.recorded += 1;
        if !was_replayed(topic, *frame) {
            report.not_replayed += 1;
            if first_replayed(topic).is_some_and(|first| *frame > first) {
                report.gaps += 1;
            }
            continue;
        }
        let Some(again) = new.get(&(topic.clone(), *frame)) else {
            report.missing += 1;
            continue;
        };
        report.compared += 1;
        let again: HashMap<&str, &Value> = again.iter().map(|(p, v)| (p.as_str(), v)).collect();
        let mut differs = fields.len() != again.len();
        for (path, value) in fields {
            match (value, again.get(path.as_str())) {
                (Value::Number(a), Some(Value::Number(b))) => {
                    let (a, b) = (
                        a.as_f64().unwrap_or(f64::NAN),
                        b.as_f64().unwrap_or(f64::NAN),
                    );
                    let deviation = (a - b).abs();
                    if !(deviation <= tolerance) {
                        differs = true;
                    }
                    if deviation > 0.0
                        && report
                            .largest
                            .as_ref()
                            .is_none_or(|(d, _, _)| deviation > *d)
                    {
                        report.largest = Some((deviation, path.clone(), *frame));
                    }
                }
                (a, Some(b)) if a == *b => {}
                _ => differs = true,
            }
        }
        if differs {
            if topic == "gate" && near_transition(*frame) {
                report.excused += 1;
            } else if (topic == "gate" && timing_alone(fields, &again))
                || (topic == "gaze" && pairing_alone(fields, &again))
                || (topic.starts_with("motion/") && after_a_skipped_frame(fields, &again))
            {
                report.timing += 1;
            } else {
                report.differing += 1;
                if report.examples.len() < EXAMPLES {
                    report.examples.push(format!(
                        "frame {frame}: {}",
                        describe(fields, &again, tolerance)
                    ));
                }
            }
        }
    }
    for (topic, frame) in new.keys() {
        if !old.contains_key(&(topic.clone(), *frame)) {
            topics.entry(topic.clone()).or_default().extra += 1;
        }
    }
    let mut text = String::new();
    let mut differences = 0;
    let mut not_recorded = 0;
    for (topic, r) in &topics {
        differences += r.differing + r.missing;
        if topic.starts_with("features/") {
            not_recorded += r.gaps;
        }
        let largest = match &r.largest {
            Some((d, path, frame)) => format!("largest deviation {d:.3e} ({path}, frame {frame})"),
            None => "largest deviation 0".into(),
        };
        text.push_str(&format!(
            "  {topic:<14} recorded {:>6} (frames not recorded {:>3})  compared {:>6}  missing {:>4}  \
             extra {:>4}  differing {:>4}{}  {largest}\n",
            r.recorded,
            r.not_replayed,
            r.compared,
            r.missing,
            r.extra,
            r.differing,
            if topic == "gate" {
                format!(
                    " (+{} within {gate_frames} frames of a transition, +{} from timing alone)",
                    r.excused, r.timing
                )
            } else if topic == "gaze" {
                format!(" (+{} paired in one run only)", r.timing)
            } else if topic.starts_with("motion/") {
                format!(" (+{} after a frame one run skipped)", r.timing)
            } else {
                String::new()
            }
        ));
        for example in &r.examples {
            text.push_str(&format!("      {example}\n"));
        }
    }
    Report {
        text,
        differences,
        not_recorded,
    }
}

/// Reasons that come from when inputs arrived, not from what the frames show: two runs over
/// the same frames may differ in them (docs/design.md §6: deadlines run on the arbiter's clock).
fn timing_reasons() -> u32 {
    bits(&[
        Reason::StaleGaze,
        Reason::StaleMotion,
        Reason::NodeLost,
        Reason::Settling,
        Reason::NoGaze,
        Reason::CameraFault,
    ])
}

/// The bit mask of `reasons`, as on the wire.
fn bits(reasons: &[Reason]) -> u32 {
    reasons.iter().copied().collect::<messages::ReasonSet>().0
}

/// Reasons the arbiter can only judge on a fresh input: where one run found the gaze (or a
/// camera's verdict) stale, it never looked at what that input says, so those reasons are
/// timing too.
fn hidden_by_staleness(reasons: u32) -> u32 {
    let mut hidden = 0;
    if reasons & bits(&[Reason::StaleGaze]) != 0 {
        hidden |= bits(&[
            Reason::TumourDisplacement,
            Reason::Rotation,
            Reason::LowConfidence,
            Reason::DegenerateGeometry,
            Reason::BadInput,
            Reason::OtherReference,
            Reason::UncalibratedOptics,
        ]);
    }
    if reasons & bits(&[Reason::StaleMotion]) != 0 {
        hidden |= bits(&[
            Reason::Blink,
            Reason::Saccade,
            Reason::LidOcclusion,
            Reason::Blur,
            Reason::LowConfidence,
        ]);
    }
    hidden
}

/// The reference is taken from a run of consecutive fresh samples, so the frame it takes
/// effect at is a matter of timing too: where one run is settling after it, the other's
/// `no_reference` is the same moment seen a few frames apart.
fn reference_timing(reasons: u32) -> u32 {
    if reasons & bits(&[Reason::Settling]) != 0 {
        bits(&[Reason::NoReference])
    } else {
        0
    }
}

/// Whether one run solved a pair the other could not (`NoStereo`): the solver waits a few
/// frames for a camera's partner, so whether the pair was made depends on when the features
/// arrived, not on the frames.
fn pairing_alone(old: &[(String, Value)], new: &HashMap<&str, &Value>) -> bool {
    let no_stereo = |v: Option<&Value>| v.and_then(Value::as_str) == Some("NoStereo");
    let old_unpaired = no_stereo(old.iter().find(|(p, _)| p == "pose.Err").map(|(_, v)| v));
    let new_unpaired = no_stereo(new.get("pose.Err").copied());
    old_unpaired != new_unpaired
}

/// Whether one run's watchdog skipped the frame before this one (it takes the newest frame;
/// the live one can fall a frame behind, the lockstep one never does): its motion was then
/// measured against another previous frame, and `frames_dropped` says so.
fn after_a_skipped_frame(old: &[(String, Value)], new: &HashMap<&str, &Value>) -> bool {
    let dropped = |v: Option<&Value>| v.and_then(Value::as_u64).unwrap_or(0) > 0;
    let old_dropped = dropped(
        old.iter()
            .find(|(p, _)| p == "frames_dropped")
            .map(|(_, v)| v),
    );
    old_dropped || dropped(new.get("frames_dropped").copied())
}

/// Whether a gate verdict differs only in its timing reasons (and so in its state and mode):
/// every data-derived reason and every other field agree.
fn timing_alone(old: &[(String, Value)], new: &HashMap<&str, &Value>) -> bool {
    let mask = timing_reasons();
    old.iter().all(|(path, value)| {
        let again = new.get(path.as_str()).copied();
        match path.as_str() {
            "state" | "mode" => true,
            "reasons" => {
                let (a, b) = (value.as_u64(), again.and_then(Value::as_u64));
                let (Some(a), Some(b)) = (a, b) else {
                    return false;
                };
                let (a, b) = (a as u32, b as u32);
                let mask = mask | hidden_by_staleness(a | b) | reference_timing(a | b);
                a & !mask == b & !mask
            }
            _ => again == Some(value),
        }
    })
}

/// The re-processed results without their times, one JSON line each in topic and frame
/// order, the gate's verdict by the frames alone: two runs over one file give the same bytes.
fn write_outputs(path: &Path, outputs: &[(TopicKind, Value)]) -> anyhow::Result<()> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
    // What a fresh gaze or verdict says is judged only when it is fresh (a matter of timing
    // too): those reasons are left to the gaze and motion lines, which carry their inputs.
    let mask = u64::from(timing_reasons() | hidden_by_staleness(u32::MAX));
    for ((topic, frame), fields) in by_identity(outputs) {
        let mut fields: serde_json::Map<String, Value> = fields.into_iter().collect();
        if topic == "gate" {
            // The verdict by the frames: state, mode and the timing reasons follow the
            // arbiter's own clock (stale inputs, settling) and differ from run to run.
            fields.remove("state");
            fields.remove("mode");
            if let Some(reasons) = fields.get("reasons").and_then(Value::as_u64) {
                fields.insert("reasons".into(), Value::from(reasons & !mask));
            }
        }
        writeln!(
            file,
            "{}",
            serde_json::json!({"topic": topic, "frame": frame, "fields": fields})
        )?;
    }
    file.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn verdict(reasons: &[Reason]) -> Vec<(String, Value)> {
        let bits: messages::ReasonSet = reasons.iter().copied().collect();
        vec![
            ("reasons".into(), Value::from(bits.0)),
            ("stamp.frame_id".into(), Value::from(7)),
        ]
    }

    fn differs_by_timing_alone(old: &[Reason], new: &[Reason]) -> bool {
        let new = verdict(new);
        let new: HashMap<&str, &Value> = new.iter().map(|(p, v)| (p.as_str(), v)).collect();
        timing_alone(&verdict(old), &new)
    }

    #[test]
    fn what_a_stale_input_would_have_said_is_timing_and_anything_else_is_a_difference() {
        use Reason::*;
        // The re-processing found the gaze stale: it never judged the pose.
        assert!(differs_by_timing_alone(
            &[NoReference, UncalibratedOptics],
            &[NoReference, StaleGaze]
        ));
        assert!(differs_by_timing_alone(&[Blink], &[StaleMotion]));
        // The reference took effect a few frames apart: one run settles, the other waits.
        assert!(differs_by_timing_alone(&[NoReference], &[Settling]));
        assert!(!differs_by_timing_alone(&[NoReference], &[]));
        // Both judged a fresh gaze and disagree: a difference.
        assert!(!differs_by_timing_alone(
            &[NoReference, UncalibratedOptics],
            &[NoReference]
        ));
        assert!(!differs_by_timing_alone(&[TumourDisplacement], &[Rotation]));
        // A latched fault is never a matter of timing, stale gaze or not.
        assert!(!differs_by_timing_alone(
            &[StaleGaze],
            &[StaleGaze, PlanMismatch]
        ));
    }

    #[test]
    fn a_pair_made_in_one_run_only_is_timing_and_another_missing_reason_is_not() {
        let gaze = |err: Option<&str>| -> Vec<(String, Value)> {
            match err {
                Some(e) => vec![("pose.Err".into(), Value::from(e))],
                None => vec![("pose.Ok.torsion_deg".into(), Value::from(0.1))],
            }
        };
        let paired = |old: Option<&str>, new: Option<&str>| {
            let new = gaze(new);
            let new: HashMap<&str, &Value> = new.iter().map(|(p, v)| (p.as_str(), v)).collect();
            pairing_alone(&gaze(old), &new)
        };
        assert!(paired(Some("NoStereo"), None));
        assert!(paired(None, Some("NoStereo")));
        assert!(!paired(Some("DegenerateGeometry"), None));
        assert!(!paired(None, None));
    }
}
