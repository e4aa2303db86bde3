//! `eyegate recording reprocess`: the recorded frames through today's detector, watchdog,
//! solver and arbiter, in process (`pipeline`), and every difference from the recorded
//! results.
//!
//! What the recorded graph decided by timing (which frames each node took, the order of the
//! solver's pairs, when each input reached the arbiter) comes from the recording; the clock
//! is the recording's. The same file gives the same results on every run, byte for byte,
//! however busy the machine.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use serde_json::Value;

use messages::{CameraId, TopicKind};
use recording::Recording;
use recording::layout::{self, CALIBRATION_ATTACHMENT, LAUNCH_ATTACHMENT, PLAN_ATTACHMENT};

use super::replay::{self, Progress};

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

#[derive(clap::Args, Debug)]
pub struct ReprocessArgs {
    /// The recording (.mcap).
    pub file: std::path::PathBuf,
    /// Largest numeric difference that is not a difference.
    #[arg(long, default_value_t = 1e-9)]
    pub tolerance: f64,
    /// Write the re-processed results as JSON lines here.
    #[arg(long, value_name = "FILE")]
    pub outputs: Option<std::path::PathBuf>,
}

/// The recorded graph's nodes and their settings, from its launch file and attachments.
fn setup(
    launch_text: &str,
    found: &BTreeMap<String, Vec<u8>>,
) -> anyhow::Result<(pipeline::Setup, Vec<String>)> {
    let doc: toml::Table = launch_text.parse().context("the recorded launch file")?;
    let calibration = match found.get(CALIBRATION_ATTACHMENT) {
        Some(data) => Some(calibration::Calibration::parse(
            std::str::from_utf8(data).context("the recorded calibration is not UTF-8")?,
            CALIBRATION_ATTACHMENT,
        )?),
        None => None,
    };
    let plan = match found.get(PLAN_ATTACHMENT) {
        Some(data) => Some(calibration::plan::Plan::parse(
            std::str::from_utf8(data).context("the recorded plan is not UTF-8")?,
            PLAN_ATTACHMENT,
        )?),
        None => None,
    };
    let mut setup = pipeline::Setup {
        calibration,
        plan,
        detectors: [false, false],
        watchdog: None,
        arbiter: None,
    };
    let mut names = Vec::new();
    let nodes = doc
        .get("node")
        .and_then(|n| n.as_array())
        .cloned()
        .unwrap_or_default();
    for node in &nodes {
        let Some(table) = node.as_table() else {
            continue;
        };
        let run = table.get("run").and_then(|r| r.as_str()).unwrap_or("");
        let name = table.get("name").and_then(|r| r.as_str()).unwrap_or(run);
        let args = table
            .get("args")
            .and_then(|a| a.as_table())
            .cloned()
            .unwrap_or_default();
        match run {
            "detector" => {
                let camera = args.get("camera").and_then(|c| c.as_str()).unwrap_or("");
                let camera: CameraId = camera
                    .parse()
                    .map_err(|e| anyhow::anyhow!("the recorded launch file: node {name}: {e}"))?;
                setup.detectors[camera.index()] = true;
            }
            "watchdog" => {
                let ms = args
                    .get("frame_period_ms")
                    .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                    .unwrap_or(gate::Options::default().frame_period_ms);
                setup.watchdog = Some(ms / 1000.0);
            }
            "arbiter" => {
                let options: gate::Options = toml::Value::Table(args)
                    .try_into()
                    .with_context(|| format!("the recorded launch file: node {name}'s args"))?;
                setup.arbiter = Some(options);
            }
            "solver" => {}
            _ => continue,
        }
        names.push(name.to_owned());
    }
    anyhow::ensure!(
        !names.is_empty(),
        "the recorded launch file runs no detector, watchdog, solver or arbiter"
    );
    Ok((setup, names))
}

pub fn run(args: &ReprocessArgs) -> anyhow::Result<ExitCode> {
    // The command's whole time, as its user sees it, is what the speed is of.
    let started = Instant::now();
    let recording = Recording::open(&args.file)?;
    let file = recording.path();
    let found = replay::attachments(&recording);
    let launch_text = String::from_utf8(replay::need(&found, LAUNCH_ATTACHMENT, file)?)
        .context("the recorded launch file is not UTF-8")?;
    let (setup, nodes) = setup(&launch_text, &found)?;
    let mut progress = Progress::new(2 * recording.len());
    let len = recording.len();
    // The recorded results are flattened for the comparison while the frames are re-made.
    let (outcome, old) = pipeline::run_alongside(
        &recording,
        &setup,
        &mut |pass, at| match pass {
            pipeline::Pass::Schedule => progress.show(at, "reading the schedule"),
            pipeline::Pass::Frames => progress.show(len + at, "re-processing the frames"),
        },
        by_identity,
    )
    .with_context(|| format!("re-processing {}", file.display()))?;
    progress.clear();
    let skipped = not_comparable(&recording);
    let mut old = old;
    old.retain(|(topic, _), _| !skipped.contains(&topic.as_str()));
    for damage in &outcome.damage {
        eprintln!("{}: {damage} (re-processed what is valid)", file.display());
    }
    let comparing = Instant::now();
    let replayed: [BTreeSet<u64>; 2] = outcome.frames.clone().map(|f| f.into_iter().collect());
    // Results of frames the recording lacks (the recorder dropped them, or they came before
    // its first frame) cannot be made again.
    let was_replayed = |topic: &str, frame: u64| replayable(topic, frame, &replayed, &old);
    // Frames missing between a camera's first and last recorded frame: gaps in the file.
    // Before the first, the graph ran before the recorder; after the last, the rest is in
    // the next file.
    let replayed_span = |topic: &str| {
        match topic {
            "features/left" | "motion/left" => replayed[0].first().zip(replayed[0].last()),
            "features/right" | "motion/right" => replayed[1].first().zip(replayed[1].last()),
            _ => None,
        }
        .map(|(a, b)| (*a, *b))
    };
    // The outputs are written while the results are compared.
    let (written, report) = std::thread::scope(|scope| {
        let written = args
            .outputs
            .as_deref()
            .map(|path| scope.spawn(|| write_outputs(path, &outcome.outputs)));
        let report = compare(
            &old,
            &outcome.outputs,
            args.tolerance,
            was_replayed,
            replayed_span,
            skipped,
        );
        let written = written.map(|w| w.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        (written, report)
    });
    written.transpose()?;
    let took = started.elapsed();
    let frames = outcome.frames[0].len() + outcome.frames[1].len();
    let speed = |span_ns: i64| span_ns as f64 / 1e9 / took.as_secs_f64().max(1e-9);
    println!(
        "re-processed {frames} frames of {} through today's {} in {:.1} s (schedule {:.1} s, \
         frames {:.1} s, comparison {:.1} s): {:.1}x the recorded {:.1} s, {:.1}x the {:.1} s \
         its frames span",
        file.display(),
        nodes.join(", "),
        took.as_secs_f64(),
        outcome.took[0].as_secs_f64(),
        outcome.took[1].as_secs_f64(),
        comparing.elapsed().as_secs_f64(),
        speed(outcome.span_ns),
        outcome.span_ns as f64 / 1e9,
        speed(outcome.frames_span_ns),
        outcome.frames_span_ns as f64 / 1e9,
    );
    print!("{}", report.text);
    if !skipped.is_empty() {
        println!(
            "  {} not compared: the recorder cropped the pupil alone (crop_without_watchdog), \
             so the watchdog's window was re-made partly from older whole frames, and its \
             verdicts and the gates made of them follow other pixels",
            skipped.join(", ")
        );
    }
    if report.not_recorded > 0 {
        println!(
            "  the recording lacks frames the nodes saw ({} results without their frame): \
             after such a gap the re-made results follow another history (tracking, \
             references, the solver's learnt optics)",
            report.not_recorded
        );
    }
    let failed = report.differences > 0 || !outcome.damage.is_empty();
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

/// The topics whose re-made results are not compared: the recording does not hold every
/// pixel their nodes read live.
fn not_comparable(recording: &Recording) -> &'static [&'static str] {
    let held = recording
        .session()
        .get("crop_holds_watchdog")
        .is_none_or(|v| v != "false");
    if held {
        &[]
    } else {
        &["motion/left", "motion/right", "gate"]
    }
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
    // The gate's sequence counts its messages since the arbiter started, before the
    // recording did.
    last.ends_with("_ns") || last == "seq"
}

/// The first message of each identity (a stalled stream repeats its last frame).
fn by_identity(messages: &[(TopicKind, Value)]) -> Flat {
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

/// The recorded results, flattened by identity ([`by_identity`]).
type Flat = BTreeMap<(String, u64), Vec<(String, Value)>>;

/// Whether the recording holds what a recorded result of `frame` on `topic` was made from.
/// A gaze (and its gate) needs every frame whose features were recorded: at a file's end
/// the recorder may have written one camera's frame into the next file.
fn replayable(topic: &str, frame: u64, replayed: &[BTreeSet<u64>; 2], old: &Flat) -> bool {
    match topic {
        "features/left" | "motion/left" => replayed[0].contains(&frame),
        "features/right" | "motion/right" => replayed[1].contains(&frame),
        _ => {
            let recorded = |camera: &str| old.contains_key(&(format!("features/{camera}"), frame));
            (replayed[0].contains(&frame) || replayed[1].contains(&frame))
                && ["left", "right"]
                    .iter()
                    .zip(replayed)
                    .all(|(camera, frames)| !recorded(camera) || frames.contains(&frame))
        }
    }
}

fn compare(
    old: &Flat,
    outputs: &[(TopicKind, Value)],
    tolerance: f64,
    was_replayed: impl Fn(&str, u64) -> bool,
    replayed_span: impl Fn(&str) -> Option<(u64, u64)>,
    skipped: &[&str],
) -> Report {
    let new = by_identity(outputs);
    let mut topics: BTreeMap<String, TopicReport> = BTreeMap::new();
    for ((topic, frame), fields) in old {
        let report = topics.entry(topic.clone()).or_default();
        report.recorded += 1;
        if !was_replayed(topic, *frame) {
            report.not_replayed += 1;
            if replayed_span(topic).is_some_and(|(first, last)| (first..last).contains(frame)) {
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
            report.differing += 1;
            if report.examples.len() < EXAMPLES {
                report.examples.push(format!(
                    "frame {frame}: {}",
                    describe(fields, &again, tolerance)
                ));
            }
        }
    }
    for (topic, frame) in new.keys() {
        if !skipped.contains(&topic.as_str()) && !old.contains_key(&(topic.clone(), *frame)) {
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
             extra {:>4}  differing {:>4}  {largest}\n",
            r.recorded,
            r.not_replayed,
            r.compared,
            r.missing,
            r.extra,
            r.differing,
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

/// The re-made results, one JSON line each in the order they were made, every field: two
/// runs over one file give the same bytes.
fn write_outputs(path: &Path, outputs: &[(TopicKind, Value)]) -> anyhow::Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("{}", path.display()))?;
    let mut file = std::io::BufWriter::new(file);
    for (kind, value) in outputs {
        let topic = match kind {
            TopicKind::Features(c) => format!("features/{c}"),
            TopicKind::Motion => "motion".into(),
            TopicKind::Gaze => "gaze".into(),
            TopicKind::Gate => "gate".into(),
            other => other.message_name().to_owned(),
        };
        writeln!(
            file,
            "{}",
            serde_json::json!({"topic": topic, "message": value})
        )?;
    }
    file.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaze(frame: u64, torsion: f64, produced_ns: i64) -> (TopicKind, Value) {
        let value = serde_json::json!({
            "stamp": {"frame_id": frame, "capture_ns": 1},
            "produced_ns": produced_ns,
            "pose": {"Ok": {"torsion_deg": torsion}},
        });
        (TopicKind::Gaze, value)
    }

    #[test]
    fn results_are_compared_field_by_field_beyond_the_tolerance_and_never_by_time() {
        let recorded = vec![gaze(1, 0.5, 10), gaze(2, 0.5, 20), gaze(3, 0.5, 30)];
        // Another time is no difference; a torsion 1e-6 away is, at a tolerance of 1e-9.
        let remade = vec![gaze(1, 0.5, 11), gaze(2, 0.500001, 20), gaze(4, 0.5, 40)];
        let report = compare(
            &by_identity(&recorded),
            &remade,
            1e-9,
            |_, _| true,
            |_| Some((1, 3)),
            &[],
        );
        // Frame 2 differs, frame 3 is missing, frame 4 extra (not a difference).
        assert_eq!(report.differences, 2, "{}", report.text);
        assert!(
            report.text.contains("pose.Ok.torsion_deg 0.5 -> 0.500001"),
            "{}",
            report.text
        );
        let same = compare(
            &by_identity(&recorded),
            &recorded,
            1e-9,
            |_, _| true,
            |_| Some((1, 3)),
            &[],
        );
        assert_eq!(same.differences, 0, "{}", same.text);
        // A result of a frame the recording lacks is not compared.
        let lacking = compare(
            &by_identity(&recorded),
            &remade,
            1e-9,
            |_, f| f == 1,
            |_| Some((1, 3)),
            &[],
        );
        assert_eq!(lacking.differences, 0, "{}", lacking.text);
        // A topic not compared counts neither its missing nor its extra results.
        let mut old = by_identity(&recorded);
        old.retain(|(topic, _), _| topic != "gaze");
        let skipped = compare(
            &old,
            &remade,
            1e-9,
            |_, _| true,
            |_| Some((1, 3)),
            &["gaze"],
        );
        assert_eq!(skipped.differences, 0, "{}", skipped.text);
        assert!(!skipped.text.contains("gaze"), "{}", skipped.text);
    }

    #[test]
    fn a_gaze_is_made_again_only_where_every_frame_it_used_is_recorded() {
        let features = |camera: &str, frame: u64| {
            let key = (format!("features/{camera}"), frame);
            (key, Vec::new())
        };
        let old: Flat = [
            features("left", 7),
            features("right", 7),
            features("left", 8),
        ]
        .into_iter()
        .collect();
        let replayed = [BTreeSet::from([7, 8]), BTreeSet::from([8])];
        assert!(replayable("features/left", 7, &replayed, &old));
        assert!(!replayable("features/right", 7, &replayed, &old));
        // Frame 7's right features were recorded, its frame was not: no stereo gaze again.
        assert!(!replayable("gaze", 7, &replayed, &old));
        assert!(!replayable("gate", 7, &replayed, &old));
        // Frame 8 had left features alone: its left frame is enough.
        assert!(replayable("gaze", 8, &replayed, &old));
        assert!(!replayable("gaze", 9, &replayed, &old));
    }
}
