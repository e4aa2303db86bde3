//! The live one-line status and the end-of-run report, for a person at a terminal.

use std::io::{IsTerminal, Write};

use messages::GateState;

use super::summary::{Status, Summary};

pub struct Terminal {
    live: bool,
    shown: bool,
    last: String,
}

impl Terminal {
    pub fn new(status: bool) -> Terminal {
        Terminal {
            live: status && std::io::stderr().is_terminal(),
            shown: false,
            last: String::new(),
        }
    }

    /// Prints a log line, keeping the status line at the bottom.
    pub fn log(&mut self, line: &str) {
        let mut err = std::io::stderr().lock();
        if self.live && self.shown {
            let _ = write!(err, "\r\x1b[K");
        }
        let _ = writeln!(err, "{line}");
        if self.live && self.shown {
            let _ = write!(err, "{}", self.last);
        }
        let _ = err.flush();
    }

    pub fn status(&mut self, status: &Status) {
        let gate = match &status.gate {
            None => "gate: no data".to_owned(),
            Some((GateState::Enable, _)) => "gate ENABLE".to_owned(),
            Some((GateState::Inhibit, reasons)) => format!("gate INHIBIT ({reasons})"),
        };
        let line = format!(
            "{gate} | left {:.0} fps, right {:.0} fps | frame->gate p50 {:.2} ms, p99 {:.2} ms | beam on {:.0}% | blinks {}/{}, saccades {}/{}",
            status.fps[0],
            status.fps[1],
            status.latency_p50_us / 1e3,
            status.latency_p99_us / 1e3,
            status.beam_on_fraction * 100.0,
            status.blinks[0],
            status.blinks[1],
            status.saccades[0],
            status.saccades[1],
        );
        self.last = line.clone();
        if self.live {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[K{line}");
            let _ = err.flush();
            self.shown = true;
        } else {
            self.log(&format!("[eyegate] {line}"));
        }
    }

    pub fn finish(&mut self) {
        if self.live && self.shown {
            let _ = writeln!(std::io::stderr());
            self.shown = false;
        }
    }
}

pub fn report(summary: &Summary) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "run of room {} for {:.1} s\n",
        summary.room, summary.duration_s
    ));
    for (camera, c) in &summary.cameras {
        out.push_str(&format!(
            "  camera {camera}: {} frames published, {} dropped, {} features ({} with a pupil)\n",
            c.frames_published, c.frames_dropped, c.features, c.features_with_pupil
        ));
    }
    out.push_str(&format!(
        "  gate: {} samples, {} ENABLE, beam on {:.1}% of the time, {} inhibit episodes\n",
        summary.gate_samples,
        summary.enable_samples,
        summary.beam_on_fraction * 100.0,
        summary.inhibit_episodes
    ));
    let t = &summary.timeline;
    out.push_str(&format!(
        "  beam (the beam interface's switches): on {:.1}% of the time, {} switches\n",
        t.beam_on_fraction * 100.0,
        t.beam_switches
    ));
    for (reason, n) in &summary.inhibit_samples_by_reason {
        let ms = t.inhibit_ms_by_reason.get(reason).copied().unwrap_or(0.0);
        out.push_str(&format!(
            "    inhibited with {reason}: {:.2} s ({n} gate messages)\n",
            ms / 1e3
        ));
    }
    let mut by_kind: std::collections::BTreeMap<&str, Vec<f64>> = Default::default();
    for b in &t.breaches {
        by_kind.entry(b.what).or_default().push(b.to_beam_off_ms);
    }
    for (what, ms) in &by_kind {
        let worst = ms.iter().copied().fold(f64::MIN, f64::max);
        let mean = ms.iter().sum::<f64>() / ms.len() as f64;
        out.push_str(&format!(
            "    {what} with the beam on: {} times, capture to beam off mean {mean:.2} ms, worst {worst:.2} ms\n",
            ms.len()
        ));
    }
    let after = if summary.latency_after_s > 0.0 {
        format!(
            ", after the first {:.0} s of frames at the gate",
            summary.latency_after_s
        )
    } else {
        String::new()
    };
    out.push_str(&format!(
        "  latency of the gating path, frame published -> gate published by stage{after}:\n"
    ));
    out.push_str(&summary.latency.table("    "));
    let g = &summary.gaze;
    let missing: Vec<String> = g.missing.iter().map(|(r, n)| format!("{r} {n}")).collect();
    out.push_str(&format!(
        "  gaze: {} samples, {} solved (median sigma: optic axis {:.4}°, tumour {:.4} mm); without a pose: {}\n",
        g.samples,
        g.solved,
        g.optic_axis_sigma_deg_p50,
        g.tumour_displacement_sigma_mm_p50,
        if missing.is_empty() { "none".to_owned() } else { missing.join(", ") }
    ));
    for (camera, m) in &summary.motion {
        let events: Vec<String> = m.events.iter().map(|(e, n)| format!("{e} {n}")).collect();
        out.push_str(&format!(
            "  watchdog {camera}: {} verdicts, onsets: {}\n",
            m.verdicts,
            if events.is_empty() {
                "none".to_owned()
            } else {
                events.join(", ")
            }
        ));
        for after in &m.stall_reported_after_ms {
            out.push_str(&format!(
                "    stall reported {after:.1} ms after the last frame\n"
            ));
        }
    }
    out.push_str(&format!("  dropped frames: {}\n", summary.dropped_frames));
    for exit in &summary.node_exits {
        out.push_str(&format!(
            "  node {} {} after {:.1} s{}\n",
            exit.node,
            exit.status,
            exit.after_s,
            if exit.restarted { " (restarted)" } else { "" }
        ));
    }
    out
}
