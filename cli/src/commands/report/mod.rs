//! `eyegate report`: a treatment fraction's report from its recording(s) alone, one
//! self-contained HTML page (SVG plots, printable to PDF): room, plan and calibration, the
//! reference, beam-on time, inhibits by reason, the tumour's displacement and the eye's
//! rotation over time against the tolerance, each breach's time to beam off, the latency
//! histogram, faults, operator actions, and every file with its SHA-256. A damaged file is
//! reported as such, with what it still holds.

mod html;
mod plot;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;

use messages::{Event, Features, Gate, GateState, Gaze, Reason, ReasonSet, TopicKind};
use recording::layout::{self, CALIBRATION_ATTACHMENT, PLAN_ATTACHMENT};
use recording::{Entry, Recording};

use crate::stages::Stages;

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// The recording files of the fraction (a rotated session's files, in any order).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// The report to write (HTML).
    #[arg(long, short, value_name = "FILE.html")]
    pub output: PathBuf,
}

/// One recording file as the report lists it.
#[derive(Debug, Default)]
pub struct FileSummary {
    pub path: PathBuf,
    pub bytes: u64,
    pub sha256: String,
    pub closed_cleanly: bool,
    pub damage: Vec<String>,
    pub messages: u64,
    pub first_ns: Option<i64>,
    pub last_ns: Option<i64>,
    pub session: BTreeMap<String, String>,
}

/// A gate message, as far as the report needs it.
#[derive(Clone, Copy, Debug)]
pub struct GatePoint {
    pub at_ns: i64,
    pub valid_until_ns: i64,
    pub state: GateState,
    pub reasons: ReasonSet,
}

/// A gaze sample's measures against the reference, at its frame's capture.
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    pub at_ns: i64,
    pub displacement_mm: Option<f64>,
    pub rotation_deg: Option<f64>,
}

/// A moment the eye left the tolerance, and when the beam went off after it.
#[derive(Clone, Debug)]
pub struct Breach {
    pub at_ns: i64,
    pub what: String,
    /// `None`: the beam was already off; otherwise how long it stayed on after the breach
    /// (to the next inhibit, or the expiry of the last ENABLE: the dead-man).
    pub to_off_ns: Option<i64>,
}

#[derive(Default)]
pub struct Fraction {
    pub files: Vec<FileSummary>,
    pub calibration: Option<String>,
    pub plan: Option<calibration::plan::Plan>,
    pub plan_text: Option<String>,
    pub gates: Vec<GatePoint>,
    pub samples: Vec<Sample>,
    pub events: Vec<Event>,
    pub stages: Stages,
    pub undecodable: u64,
}

impl Fraction {
    pub fn span_ns(&self) -> Option<(i64, i64)> {
        let first = self.files.iter().filter_map(|f| f.first_ns).min()?;
        let last = self.files.iter().filter_map(|f| f.last_ns).max()?;
        Some((first, last))
    }

    /// The intervals the gate held the beam enabled: each ENABLE until the next message or
    /// its expiry, whichever came first.
    pub fn beam_on(&self) -> Vec<(i64, i64)> {
        self.intervals(|g| g.state == GateState::Enable)
    }

    /// The merged intervals of the gate messages that `holds`: each until the next message
    /// or its expiry, whichever came first.
    fn intervals(&self, holds: impl Fn(&GatePoint) -> bool) -> Vec<(i64, i64)> {
        let mut out: Vec<(i64, i64)> = Vec::new();
        for (i, g) in self.gates.iter().enumerate() {
            if !holds(g) {
                continue;
            }
            let next = self.gates.get(i + 1).map_or(g.valid_until_ns, |n| n.at_ns);
            let end = next.min(g.valid_until_ns);
            if end <= g.at_ns {
                continue;
            }
            match out.last_mut() {
                Some(last) if last.1 >= g.at_ns => last.1 = last.1.max(end),
                _ => out.push((g.at_ns, end)),
            }
        }
        out
    }

    /// Per reason: how many times it began to inhibit, and for how long it did (each gate
    /// message counts until the next one, at most its validity).
    pub fn inhibits(&self) -> Vec<(Reason, u64, i64)> {
        let mut by: BTreeMap<Reason, (u64, i64)> = BTreeMap::new();
        let mut before = ReasonSet::EMPTY;
        for (i, g) in self.gates.iter().enumerate() {
            let reasons = if g.state == GateState::Inhibit {
                g.reasons
            } else {
                ReasonSet::EMPTY
            };
            let next = self.gates.get(i + 1).map_or(g.valid_until_ns, |n| n.at_ns);
            let held = (next.min(g.valid_until_ns) - g.at_ns).max(0);
            for reason in reasons.iter() {
                let entry = by.entry(reason).or_default();
                if !before.contains(reason) {
                    entry.0 += 1;
                }
                entry.1 += held;
            }
            before = reasons;
        }
        by.into_iter().map(|(r, (n, d))| (r, n, d)).collect()
    }

    /// The intervals a reason inhibited (for the plot's marks).
    pub fn reason_intervals(&self, reason: Reason) -> Vec<(i64, i64)> {
        self.intervals(|g| g.reasons.contains(reason))
    }

    /// Each time the eye left the tolerance (a sample beyond it after one within), and how
    /// long the beam stayed on after it.
    pub fn breaches(&self) -> Vec<Breach> {
        let Some(plan) = &self.plan else {
            return Vec::new();
        };
        let beyond = |s: &Sample| -> Option<String> {
            let mut what = Vec::new();
            if let Some(d) = s.displacement_mm
                && d > plan.tolerance_mm
            {
                what.push(format!("displacement {d:.3} mm"));
            }
            if let Some(r) = s.rotation_deg
                && r > plan.tolerance_deg
            {
                what.push(format!("rotation {r:.3} deg"));
            }
            (!what.is_empty()).then(|| what.join(", "))
        };
        let on = self.beam_on();
        let mut out = Vec::new();
        let mut was_beyond = false;
        for s in &self.samples {
            let now = beyond(s);
            if let (Some(what), false) = (&now, was_beyond) {
                let to_off_ns = on
                    .iter()
                    .find(|(a, b)| *a <= s.at_ns && s.at_ns < *b)
                    .map(|(_, end)| *end - s.at_ns);
                out.push(Breach {
                    at_ns: s.at_ns,
                    what: what.clone(),
                    to_off_ns,
                });
            }
            was_beyond = now.is_some();
        }
        out
    }
}

/// Reads one file into the fraction; its summary says what was found and what is damaged.
fn read_file(path: &Path, fraction: &mut Fraction) -> anyhow::Result<()> {
    let sha256 = recording::remote::sha256_file(path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let mut summary = FileSummary {
        path: path.to_owned(),
        bytes,
        sha256,
        ..FileSummary::default()
    };
    let recording = match Recording::open(path) {
        Ok(r) => r,
        Err(e) => {
            summary.damage.push(format!("cannot be opened: {e}"));
            fraction.files.push(summary);
            return Ok(());
        }
    };
    summary.session = recording.session().clone();
    let mut entries = recording.entries();
    for entry in entries.by_ref() {
        let entry = match entry {
            Ok(entry) => entry,
            Err(damage) => {
                summary.damage.push(damage.to_string());
                continue;
            }
        };
        match entry {
            Entry::Attachment { name, data, .. } => {
                let text = String::from_utf8_lossy(&data).into_owned();
                if name == CALIBRATION_ATTACHMENT && fraction.calibration.is_none() {
                    fraction.calibration = Some(text);
                } else if name == PLAN_ATTACHMENT && fraction.plan.is_none() {
                    fraction.plan = calibration::plan::Plan::parse(&text, PLAN_ATTACHMENT).ok();
                    fraction.plan_text = Some(text);
                }
            }
            Entry::Message {
                channel,
                log_ns,
                data,
                ..
            } => {
                summary.messages += 1;
                summary.first_ns = Some(summary.first_ns.map_or(log_ns, |f| f.min(log_ns)));
                summary.last_ns = Some(summary.last_ns.map_or(log_ns, |l| l.max(log_ns)));
                let Some(kind) = &channel.kind else {
                    continue;
                };
                let read = match kind {
                    TopicKind::Features(_) => layout::json_to::<Features>(&data)
                        .map(|f| fraction.stages.on_features(&f))
                        .is_ok(),
                    TopicKind::Gaze => layout::json_to::<Gaze>(&data)
                        .map(|g| {
                            fraction.stages.on_gaze(&g);
                            if let Ok(pose) = &g.pose {
                                fraction.samples.push(Sample {
                                    at_ns: g.stamp.capture_ns,
                                    displacement_mm: pose.tumour_displacement_mm,
                                    rotation_deg: pose.rotation_deg,
                                });
                            }
                        })
                        .is_ok(),
                    TopicKind::Gate => layout::json_to::<Gate>(&data)
                        .map(|g| {
                            fraction.stages.on_gate(&g);
                            fraction.gates.push(GatePoint {
                                at_ns: g.produced_ns,
                                valid_until_ns: g.valid_until_ns,
                                state: g.state,
                                reasons: g.reasons,
                            });
                        })
                        .is_ok(),
                    TopicKind::Events => layout::json_to::<Event>(&data)
                        .map(|e| {
                            fraction.stages.on_event(&e);
                            fraction.events.push(e);
                        })
                        .is_ok(),
                    _ => true,
                };
                if !read {
                    fraction.undecodable += 1;
                }
            }
            Entry::Metadata { .. } => {}
        }
    }
    if !entries.finished() {
        summary
            .damage
            .push("not closed cleanly: the file ends early".to_owned());
    } else {
        summary.closed_cleanly = true;
    }
    fraction.files.push(summary);
    Ok(())
}

/// Every file, in the order their sessions and files began.
pub fn read(files: &[PathBuf]) -> anyhow::Result<Fraction> {
    let mut fraction = Fraction::default();
    for (i, path) in files.iter().enumerate() {
        crate::progress::line(i, files.len(), &path.display().to_string());
        read_file(path, &mut fraction)?;
    }
    crate::progress::line(files.len(), files.len(), "files read");
    fraction.files.sort_by_key(|f| f.first_ns);
    fraction.gates.sort_by_key(|g| g.at_ns);
    fraction.samples.sort_by_key(|s| s.at_ns);
    fraction.events.sort_by_key(|e| e.produced_ns);
    Ok(fraction)
}

pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    for f in &args.files {
        if !f.is_file() {
            anyhow::bail!("{}: no such file", f.display());
        }
    }
    let fraction = read(&args.files)?;
    let page = html::page(&fraction);
    let tmp = args.output.with_extension("html.partial");
    std::fs::write(&tmp, page).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    let damaged = fraction
        .files
        .iter()
        .filter(|f| !f.damage.is_empty())
        .count();
    println!(
        "wrote {} ({} file(s), {} damaged)",
        args.output.display(),
        fraction.files.len(),
        damaged
    );
    for f in &fraction.files {
        for d in &f.damage {
            eprintln!("{}: {d}", f.path.display());
        }
    }
    Ok(if damaged == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn gate(at_ms: i64, state: GateState, reasons: &[Reason]) -> GatePoint {
        GatePoint {
            at_ns: at_ms * MS,
            valid_until_ns: at_ms * MS + 8 * MS,
            state,
            reasons: reasons.iter().copied().collect(),
        }
    }

    fn plan() -> calibration::plan::Plan {
        calibration::plan::Plan::parse(
            "format = 1\ntumour_eye_mm = [0.0, 0.0, 10.0]\ntolerance_mm = 1.0\ntolerance_deg = 2.0\nsettle_ms = 100\n",
            "plan.toml",
        )
        .unwrap()
    }

    /// Enabled from 0 to 20 ms (gates every 5 ms), a blink inhibits 20-30 (and the eye
    /// leaves the tolerance at 22 ms during it), enabled 30-45, a breach at 42 ms inhibits
    /// at 45 ms.
    fn fraction() -> Fraction {
        use GateState::{Enable, Inhibit};
        let mut f = Fraction {
            plan: Some(plan()),
            ..Fraction::default()
        };
        for t in [0, 5, 10, 15] {
            f.gates.push(gate(t, Enable, &[]));
        }
        f.gates.push(gate(20, Inhibit, &[Reason::Blink]));
        f.gates.push(gate(25, Inhibit, &[Reason::Blink]));
        for t in [30, 35, 40] {
            f.gates.push(gate(t, Enable, &[]));
        }
        f.gates
            .push(gate(45, Inhibit, &[Reason::TumourDisplacement]));
        f.gates
            .push(gate(50, Inhibit, &[Reason::TumourDisplacement]));
        for (t, d) in [
            (22, 1.2),
            (24, 0.2),
            (36, 0.2),
            (41, 0.9),
            (42, 1.4),
            (43, 1.5),
            (48, 0.3),
        ] {
            f.samples.push(Sample {
                at_ns: t * MS,
                displacement_mm: Some(d),
                rotation_deg: Some(0.1),
            });
        }
        f
    }

    #[test]
    fn beam_on_inhibits_and_breaches_are_read_from_the_gate_messages() {
        let f = fraction();
        assert_eq!(f.beam_on(), [(0, 20 * MS), (30 * MS, 45 * MS)]);
        assert_eq!(
            f.inhibits(),
            [
                (Reason::TumourDisplacement, 1, 13 * MS),
                (Reason::Blink, 1, 10 * MS)
            ]
        );
        let breaches = f.breaches();
        assert_eq!(breaches.len(), 2, "{breaches:?}");
        // During the blink the beam was already off.
        assert_eq!((breaches[0].at_ns, breaches[0].to_off_ns), (22 * MS, None));
        assert_eq!(
            (breaches[1].at_ns, breaches[1].to_off_ns),
            (42 * MS, Some(3 * MS))
        );
        assert_eq!(f.reason_intervals(Reason::Blink), [(20 * MS, 30 * MS)]);
    }
}
