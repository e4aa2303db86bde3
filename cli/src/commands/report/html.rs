//! The report's page: one HTML file with its styles and plots inline, printable to PDF.

use messages::{Event, EventKind, Reason};

use super::plot::{self, Panel};
use super::{FileSummary, Fraction};
use crate::stages::histogram_svg;

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// CLOCK_REALTIME ns as UTC text.
fn utc(ns: i64) -> String {
    let seconds = ns.div_euclid(1_000_000_000);
    let millis = ns.rem_euclid(1_000_000_000) / 1_000_000;
    match time::OffsetDateTime::from_unix_timestamp(seconds) {
        Ok(t) => format!(
            "{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{millis:03} UTC",
            t.year(),
            u8::from(t.month()),
            t.day(),
            t.hour(),
            t.minute(),
            t.second()
        ),
        Err(_) => format!("{ns} ns"),
    }
}

fn seconds(ns: i64) -> String {
    format!("{:.3} s", ns as f64 / 1e9)
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:24px auto;max-width:960px;color:#111}\
h1{font-size:22px;margin-bottom:4px}h2{font-size:17px;border-bottom:1px solid #bbb;margin-top:28px}\
table{border-collapse:collapse;font-size:13px;margin:6px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}\
th{background:#f0f0f0}td.n{text-align:right;font-variant-numeric:tabular-nums}\
.bad{color:#b00;font-weight:bold}.ok{color:#060}pre{font-size:12px;background:#f7f7f7;padding:8px;overflow-x:auto}\
.sign{margin-top:36px;display:flex;gap:48px}.sign div{border-top:1px solid #333;padding-top:4px;width:260px;font-size:13px}\
@media print{h2{break-after:avoid}svg{break-inside:avoid}}";

pub fn page(f: &Fraction) -> String {
    let mut out = String::new();
    let room = f
        .files
        .iter()
        .find_map(|file| file.session.get("room").cloned())
        .unwrap_or_else(|| "?".into());
    out.push_str(&format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>eyegate treatment report, room {}</title><style>{STYLE}</style></head><body>\n",
        escape(&room)
    ));
    out.push_str(&format!(
        "<h1>Treatment report, room {}</h1>\n",
        escape(&room)
    ));
    let span = f.span_ns();
    match span {
        Some((a, b)) => out.push_str(&format!(
            "<p id=\"span\">From {} to {} ({}), from {} recording file(s).</p>\n",
            utc(a),
            utc(b),
            seconds(b - a),
            f.files.len()
        )),
        None => out.push_str("<p id=\"span\" class=\"bad\">The recordings hold no message.</p>\n"),
    }
    let damaged: Vec<&FileSummary> = f.files.iter().filter(|x| !x.damage.is_empty()).collect();
    if !damaged.is_empty() {
        out.push_str(&format!(
            "<p class=\"bad\" id=\"damaged\">{} of the files are damaged: this report holds what they still hold (see Files).</p>\n",
            damaged.len()
        ));
    }

    section_setup(&mut out, f);
    section_qa(&mut out, f);
    section_reference(&mut out, f);
    section_beam(&mut out, f);
    section_motion(&mut out, f);
    section_breaches(&mut out, f);
    section_latency(&mut out, f);
    section_events(&mut out, f);
    section_files(&mut out, f);
    out.push_str(
        "<div class=\"sign\"><div>Reviewed by (physicist), date</div><div>Signature</div></div>\n",
    );
    out.push_str(&format!(
        "<p style=\"font-size:11px;color:#666\">Made by eyegate {} from the recordings alone (<code>eyegate report</code>).</p>\n",
        env!("CARGO_PKG_VERSION")
    ));
    out.push_str("</body></html>\n");
    out
}

fn section_setup(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"setup\">Plan and calibration</h2>\n<table>\n");
    let session = f.files.first().map(|x| &x.session);
    let get = |key: &str| {
        session
            .and_then(|s| s.get(key))
            .map(|v| escape(v))
            .unwrap_or_else(|| "?".into())
    };
    out.push_str(&format!(
        "<tr><th>software</th><td>eyegate {}, wire version {}, host {}</td></tr>\n",
        get("software_version"),
        get("wire_version"),
        get("host")
    ));
    match &f.plan {
        Some(plan) => out.push_str(&format!(
            "<tr><th>plan</th><td>id {}: tolerance {} mm, {} deg; settle {} ms; tumour in the eye at ({}, {}, {}) mm; required nodes {}</td></tr>\n",
            plan.id(),
            plan.tolerance_mm,
            plan.tolerance_deg,
            plan.settle_ms,
            plan.tumour_eye_mm[0],
            plan.tumour_eye_mm[1],
            plan.tumour_eye_mm[2],
            escape(&plan.required_nodes.join(", "))
        )),
        None => out.push_str(
            "<tr><th>plan</th><td class=\"bad\">none attached to the recordings</td></tr>\n",
        ),
    }
    match &f.calibration {
        Some(text) => {
            let parsed = calibration::Calibration::parse(text, "the recorded calibration");
            let id = parsed
                .as_ref()
                .map(|c| c.id().to_string())
                .unwrap_or_else(|e| format!("unreadable: {e}"));
            out.push_str(&format!(
                "<tr><th>calibration</th><td>id {}</td></tr>\n",
                escape(&id)
            ));
            // The calibration's own figures: the notes each step wrote above its data.
            let notes: Vec<&str> = text
                .lines()
                .take_while(|l| l.starts_with('#'))
                .map(|l| l.trim_start_matches('#').trim())
                .filter(|l| !l.is_empty())
                .collect();
            if !notes.is_empty() {
                out.push_str(&format!(
                    "<tr><th>calibration figures</th><td><pre>{}</pre></td></tr>\n",
                    escape(&notes.join("\n"))
                ));
            }
            if let Ok(c) = &parsed {
                let baseline: f64 = c
                    .cameras
                    .right
                    .world_from_camera
                    .translation_mm
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt();
                out.push_str(&format!(
                    "<tr><th>rig</th><td>baseline {baseline:.3} mm, {} LEDs ({})</td></tr>\n",
                    c.leds.len(),
                    escape(
                        &c.leds
                            .iter()
                            .map(|l| l.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                ));
            }
        }
        None => out.push_str(
            "<tr><th>calibration</th><td class=\"bad\">none attached to the recordings</td></tr>\n",
        ),
    }
    out.push_str("</table>\n");
}

/// A session's step as its event says it: `session ID: STEP: OUTCOME: DETAIL`
/// (`eyegate session`), signed by the operator who ran it.
fn session_step(e: &Event) -> Option<(&str, &str, &str, &str, &str)> {
    let EventKind::OperatorAction { operator, action } = &e.kind else {
        return None;
    };
    let rest = action.strip_prefix("session ")?;
    let (id, rest) = rest.split_once(": ")?;
    let (step, rest) = rest.split_once(": ")?;
    let (outcome, detail) = rest.split_once(": ").unwrap_or((rest, ""));
    Some((operator, id, step, outcome, detail))
}

fn section_qa(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"qa\">The session: pre-treatment QA, subject calibration, reference, treatment</h2>\n");
    let steps: Vec<_> = f
        .events
        .iter()
        .filter_map(|e| session_step(e).map(|s| (e.produced_ns, s)))
        .collect();
    if steps.is_empty() {
        out.push_str("<p>No session step is recorded in these files: the fraction was not run as a guided session (<code>eyegate session</code>).</p>\n");
        return;
    }
    out.push_str("<table id=\"session\"><tr><th>time</th><th>session</th><th>operator</th><th>step</th><th>result</th><th>detail</th></tr>\n");
    for (at, (operator, id, step, outcome, detail)) in steps {
        let class = match outcome {
            "FAILED" => " class=\"bad\"",
            "PASSED" => " class=\"ok\"",
            _ => "",
        };
        out.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td{class}>{}</td><td>{}</td></tr>\n",
            utc(at),
            escape(id),
            escape(operator),
            escape(step),
            escape(outcome),
            escape(detail)
        ));
    }
    out.push_str("</table>\n");
}

fn section_reference(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"reference\">Reference</h2>\n");
    let refs: Vec<_> = f
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::ReferenceSet {
                tumour_mm,
                samples,
                spread_mm,
            } => Some((e.produced_ns, *tumour_mm, *samples, *spread_mm)),
            _ => None,
        })
        .collect();
    if refs.is_empty() {
        out.push_str("<p>No reference was taken in these files.</p>\n");
        return;
    }
    out.push_str("<table><tr><th>time</th><th>tumour (mm, world)</th><th>samples</th><th>spread (mm)</th></tr>\n");
    for (at, t, n, spread) in refs {
        out.push_str(&format!(
            "<tr><td>{}</td><td>({:.3}, {:.3}, {:.3})</td><td class=\"n\">{n}</td><td class=\"n\">{spread:.4}</td></tr>\n",
            utc(at),
            t[0],
            t[1],
            t[2]
        ));
    }
    out.push_str("</table>\n");
}

fn section_beam(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"beam\">Beam and inhibits</h2>\n");
    let on: i64 = f.beam_on().iter().map(|(a, b)| b - a).sum();
    let span = f.span_ns().map_or(0, |(a, b)| b - a);
    let fraction = if span > 0 {
        on as f64 / span as f64 * 100.0
    } else {
        0.0
    };
    out.push_str(&format!(
        "<p id=\"beam-on\">Beam enabled {} of {} ({fraction:.1} %), by {} gate messages.</p>\n",
        seconds(on),
        seconds(span),
        f.gates.len()
    ));
    let inhibits = f.inhibits();
    if inhibits.is_empty() {
        out.push_str("<p>No inhibit.</p>\n");
        return;
    }
    out.push_str(
        "<table id=\"inhibits\"><tr><th>reason</th><th>times</th><th>duration</th></tr>\n",
    );
    for (reason, count, duration) in inhibits {
        out.push_str(&format!(
            "<tr><td>{}</td><td class=\"n\">{count}</td><td class=\"n\">{}</td></tr>\n",
            reason.as_str(),
            seconds(duration)
        ));
    }
    out.push_str("</table>\n");
}

fn section_motion(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"motion\">Tumour displacement and eye rotation</h2>\n");
    let Some(span) = f.span_ns() else {
        out.push_str("<p>No sample.</p>\n");
        return;
    };
    let displacement: Vec<(i64, f64)> = f
        .samples
        .iter()
        .filter_map(|s| Some((s.at_ns, s.displacement_mm?)))
        .collect();
    let rotation: Vec<(i64, f64)> = f
        .samples
        .iter()
        .filter_map(|s| Some((s.at_ns, s.rotation_deg?)))
        .collect();
    out.push_str(&format!(
        "<p>{} gaze samples with a displacement from the reference ({} without one). Green: beam enabled; marks along the top: blinks (blue) and saccades (orange) as the arbiter inhibited for them.</p>\n",
        displacement.len(),
        f.samples.len() - displacement.len()
    ));
    let beam_on = f.beam_on();
    let blinks = f.reason_intervals(Reason::Blink);
    let saccades = f.reason_intervals(Reason::Saccade);
    let marks = [
        ("blink", "#3b6fd8", blinks.as_slice()),
        ("saccade", "#e08a00", saccades.as_slice()),
    ];
    let tolerance = |g: fn(&calibration::plan::Plan) -> f64| f.plan.as_ref().map(g);
    out.push_str(&plot::svg(
        &Panel {
            title: "tumour displacement from the reference",
            unit: "mm",
            points: &displacement,
            tolerance: tolerance(|p| p.tolerance_mm),
        },
        span,
        &beam_on,
        &marks,
    ));
    out.push_str(&plot::svg(
        &Panel {
            title: "eye rotation from the reference",
            unit: "deg",
            points: &rotation,
            tolerance: tolerance(|p| p.tolerance_deg),
        },
        span,
        &beam_on,
        &marks,
    ));
}

fn section_breaches(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"breaches\">Breaches of the tolerance</h2>\n");
    if f.plan.is_none() {
        out.push_str("<p class=\"bad\">No plan in the recordings: the tolerance is unknown.</p>\n");
        return;
    }
    let breaches = f.breaches();
    if breaches.is_empty() {
        out.push_str("<p>The eye never left the tolerance.</p>\n");
        return;
    }
    let switched: Vec<i64> = breaches.iter().filter_map(|b| b.to_off_ns).collect();
    let worst = switched.iter().copied().max();
    out.push_str(&format!(
        "<p>{} breaches; {} while the beam was on, worst time from the breach's frame to beam off {}.</p>\n",
        breaches.len(),
        switched.len(),
        worst.map_or("-".into(), |w| format!("{:.2} ms", w as f64 / 1e6))
    ));
    out.push_str(
        "<table><tr><th>time (frame capture)</th><th>what</th><th>to beam off</th></tr>\n",
    );
    for b in breaches.iter().take(200) {
        out.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td class=\"n\">{}</td></tr>\n",
            utc(b.at_ns),
            escape(&b.what),
            b.to_off_ns.map_or("already off".into(), |t| format!(
                "{:.2} ms",
                t as f64 / 1e6
            ))
        ));
    }
    out.push_str("</table>\n");
    if breaches.len() > 200 {
        out.push_str(&format!("<p>... and {} more.</p>\n", breaches.len() - 200));
    }
}

fn section_latency(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"latency\">Latency</h2>\n");
    let summary = f.stages.summary();
    out.push_str(&format!("<pre>{}</pre>\n", escape(&summary.table(""))));
    if summary.frame_to_gate.samples > 0 {
        out.push_str(&histogram_svg(
            "frame published -> gate published",
            f.stages.frame_to_gate(),
            &summary.frame_to_gate,
        ));
    }
}

fn section_events(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"faults\">Faults</h2>\n");
    let faults: Vec<_> = f
        .events
        .iter()
        .filter(|e| {
            matches!(
                e.kind,
                EventKind::Fault { .. }
                    | EventKind::NodeExited { .. }
                    | EventKind::CommandRejected { .. }
            )
        })
        .collect();
    if faults.is_empty() {
        out.push_str("<p>None.</p>\n");
    } else {
        out.push_str("<table><tr><th>time</th><th>node</th><th>what</th></tr>\n");
        for e in faults {
            let what = match &e.kind {
                EventKind::Fault { what } => what.clone(),
                EventKind::NodeExited { status } => format!("exited: {status}"),
                EventKind::CommandRejected { why } => format!("command rejected: {why}"),
                _ => String::new(),
            };
            out.push_str(&format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td></tr>\n",
                utc(e.produced_ns),
                escape(&e.node),
                escape(&what)
            ));
        }
        out.push_str("</table>\n");
    }
    out.push_str("<h2 id=\"operators\">Operator actions</h2>\n");
    let actions: Vec<_> = f
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            // A session's steps have their own section.
            EventKind::OperatorAction { .. } if session_step(e).is_some() => None,
            EventKind::OperatorAction { operator, action } => {
                Some((e.produced_ns, operator.clone(), action.clone()))
            }
            EventKind::CommandAccepted { operator } => Some((
                e.produced_ns,
                operator.clone(),
                format!("accepted: {}", e.text),
            )),
            _ => None,
        })
        .collect();
    if actions.is_empty() {
        out.push_str("<p>None recorded.</p>\n");
        return;
    }
    out.push_str("<table><tr><th>time</th><th>operator</th><th>action</th></tr>\n");
    for (at, operator, action) in actions {
        out.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            utc(at),
            escape(&operator),
            escape(&action)
        ));
    }
    out.push_str("</table>\n");
}

fn section_files(out: &mut String, f: &Fraction) {
    out.push_str("<h2 id=\"files\">Files</h2>\n<table><tr><th>file</th><th>size</th><th>messages</th><th>state</th><th>SHA-256</th></tr>\n");
    for file in &f.files {
        let name = file
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let state = if file.damage.is_empty() {
            "<span class=\"ok\">closed cleanly</span>".to_owned()
        } else {
            format!(
                "<span class=\"bad\">damaged</span>: {}",
                escape(&file.damage.join("; "))
            )
        };
        out.push_str(&format!(
            "<tr><td>{}</td><td class=\"n\">{:.1} MB</td><td class=\"n\">{}</td><td>{state}</td><td><code>{}</code></td></tr>\n",
            escape(&name),
            file.bytes as f64 / 1e6,
            file.messages,
            file.sha256
        ));
    }
    out.push_str("</table>\n");
    if f.undecodable > 0 {
        out.push_str(&format!(
            "<p class=\"bad\">{} recorded messages could not be read as their schema.</p>\n",
            f.undecodable
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn action(operator: &str, action: &str) -> Event {
        Event::new(
            operator,
            1_000,
            EventKind::OperatorAction {
                operator: operator.to_owned(),
                action: action.to_owned(),
            },
            action.to_owned(),
        )
    }

    #[test]
    fn a_sessions_steps_have_their_section_and_no_row_among_the_operator_actions() {
        let f = Fraction {
            events: vec![
                action(
                    "ann",
                    "session 1a2b: QA eye safety: PASSED: cornea 6.36 of 100 W/m²",
                ),
                action(
                    "ann",
                    "session 1a2b: close: FAILED: the arbiter refused Disarm",
                ),
                action("monitor", "signed in"),
            ],
            ..Fraction::default()
        };
        assert_eq!(
            session_step(&f.events[0]),
            Some((
                "ann",
                "1a2b",
                "QA eye safety",
                "PASSED",
                "cornea 6.36 of 100 W/m²"
            ))
        );
        assert_eq!(session_step(&f.events[2]), None);
        let html = page(&f);
        let session = &html[html.find("id=\"session\"").unwrap()..];
        let session = &session[..session.find("</table>").unwrap()];
        assert_eq!(session.matches("<tr><td>").count(), 2, "{session}");
        assert!(
            session.contains("<td class=\"ok\">PASSED</td>"),
            "{session}"
        );
        assert!(
            session.contains("<td class=\"bad\">FAILED</td>"),
            "{session}"
        );
        let operators = &html[html.find("id=\"operators\"").unwrap()..];
        assert!(operators.contains("signed in"), "{operators}");
        assert!(!operators.contains("session 1a2b"), "{operators}");
    }
}
