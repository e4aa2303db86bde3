//! The gating path's latency stage by stage, from the messages' own stamps: frame published
//! -> features (per camera), features -> gaze, gaze -> gate, gate -> the beam interface's
//! switch, and the whole path frame published -> gate. One accumulator for a live run (the
//! launcher's summary) and a recording (`eyegate recording latency`), fed in arrival order.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use messages::{CameraId, Event, EventKind, Features, FrameStamp, Gate, GateState, Gaze};

/// Frames whose answers are still awaited; older ones are forgotten (a frame whose features
/// never paired does not hold memory).
const PENDING_FRAMES: usize = 4096;
/// Whole-path samples kept as they came, for a live status line.
const RECENT: usize = 2000;

/// Counts of positive values in logarithmic bins, 200 per decade (each within 0.6 % of its
/// centre), with the exact extremes: fixed memory however long a run is, so a soak's
/// summary does not grow, and percentiles to better than 1 %.
#[derive(Clone, Debug)]
pub struct Histogram {
    /// log10 of the lowest edge.
    low: f64,
    counts: Vec<u64>,
    /// Values below the lowest edge (and zero or negative ones), above the highest.
    under: u64,
    over: u64,
    total: u64,
    min: f64,
    max: f64,
}

const PER_DECADE: f64 = 200.0;

impl Histogram {
    /// Bins from 10^low to 10^high.
    pub fn new(low: i32, high: i32) -> Histogram {
        Histogram {
            low: f64::from(low),
            counts: vec![0; ((high - low) as f64 * PER_DECADE) as usize],
            under: 0,
            over: 0,
            total: 0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
        }
    }

    /// For latencies in ns: 100 ns to 100 s.
    pub fn of_ns() -> Histogram {
        Histogram::new(2, 11)
    }

    pub fn add(&mut self, value: f64) {
        self.total += 1;
        self.min = self.min.min(value);
        self.max = self.max.max(value);
        if !(value > 0.0) {
            self.under += 1;
            return;
        }
        let bin = ((value.log10() - self.low) * PER_DECADE).floor();
        if bin < 0.0 {
            self.under += 1;
        } else if bin as usize >= self.counts.len() {
            self.over += 1;
        } else {
            self.counts[bin as usize] += 1;
        }
    }

    pub fn len(&self) -> u64 {
        self.total
    }

    /// Nearest rank: the centre of the bin holding it, within the exact extremes.
    pub fn percentile(&self, p: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((p / 100.0) * (self.total - 1) as f64).round() as u64;
        if rank < self.under {
            return self.min;
        }
        let mut seen = self.under;
        for (i, count) in self.counts.iter().enumerate() {
            seen += count;
            if seen > rank {
                let centre = 10f64.powf(self.low + (i as f64 + 0.5) / PER_DECADE);
                return centre.clamp(self.min, self.max);
            }
        }
        self.max
    }

    /// Counts in coarser bins, `per_decade` to a decade (a divisor of 200): (low edge,
    /// high edge, count), from the lowest edge up.
    pub fn coarse(&self, per_decade: usize) -> Vec<(f64, f64, u64)> {
        let merge = PER_DECADE as usize / per_decade;
        self.counts
            .chunks(merge)
            .enumerate()
            .map(|(j, chunk)| {
                let edge = |k: usize| 10f64.powf(self.low + k as f64 / per_decade as f64);
                (edge(j), edge(j + 1), chunk.iter().sum())
            })
            .collect()
    }
}

impl Default for Histogram {
    fn default() -> Histogram {
        Histogram::of_ns()
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Latency {
    pub samples: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StageLatencies {
    /// Frame published -> the detector's features published, per camera.
    pub frame_to_features: BTreeMap<String, Latency>,
    /// The later of a frame's features -> the solver's gaze sample for it.
    pub features_to_gaze: Latency,
    /// Gaze sample -> the first gate message that used it.
    pub gaze_to_gate: Latency,
    /// The first gate message of a new state -> the beam interface's switch to it.
    pub gate_to_beam: Latency,
    /// Beam switches with no gate message of the new state before them (the held ENABLE
    /// expired, or the beam interface refused its input): not in `gate_to_beam`.
    pub beam_switches_without_gate: u64,
    /// Frame published -> the first gate message that used it: the whole path.
    pub frame_to_gate: Latency,
}

fn remember(pending: &mut BTreeMap<u64, i64>, frame_id: u64, ns: i64) {
    pending.insert(frame_id, ns);
    while pending.len() > PENDING_FRAMES {
        pending.pop_first();
    }
}

fn latency(h: &Histogram) -> Latency {
    let ms = |ns: f64| ns / 1e6;
    Latency {
        samples: h.len() as usize,
        p50_ms: ms(h.percentile(50.0)),
        p99_ms: ms(h.percentile(99.0)),
        p999_ms: ms(h.percentile(99.9)),
        max_ms: if h.len() == 0 { 0.0 } else { ms(h.max) },
    }
}

#[derive(Default)]
pub struct Stages {
    frame_to_features: [Histogram; 2],
    features_to_gaze: Histogram,
    gaze_to_gate: Histogram,
    gate_to_beam: Histogram,
    frame_to_gate: Histogram,
    /// The newest whole-path samples, ns, oldest first once full.
    recent: std::collections::VecDeque<i64>,
    beam_switches_without_gate: u64,
    /// Per frame: the latest of its features' production.
    features_done: BTreeMap<u64, i64>,
    /// Per frame: its gaze sample's production.
    gaze_done: BTreeMap<u64, i64>,
    last_gate_frame: Option<u64>,
    last_gate_state: Option<GateState>,
    /// The first gate message of the current state, until a beam switch to it used it.
    state_since: Option<(GateState, i64)>,
}

impl Stages {
    pub fn features(&mut self, camera: CameraId, stamp: FrameStamp, produced_ns: i64) {
        self.frame_to_features[camera.index()].add((produced_ns - stamp.frame_published_ns) as f64);
        let latest = self
            .features_done
            .get(&stamp.frame_id)
            .map_or(produced_ns, |t| (*t).max(produced_ns));
        remember(&mut self.features_done, stamp.frame_id, latest);
    }

    pub fn gaze(&mut self, stamp: FrameStamp, produced_ns: i64) {
        if let Some(features) = self.features_done.remove(&stamp.frame_id) {
            self.features_to_gaze.add((produced_ns - features) as f64);
        }
        remember(&mut self.gaze_done, stamp.frame_id, produced_ns);
    }

    pub fn gate(&mut self, state: GateState, stamp: Option<FrameStamp>, produced_ns: i64) {
        if let Some(stamp) = stamp
            && self.last_gate_frame != Some(stamp.frame_id)
        {
            self.last_gate_frame = Some(stamp.frame_id);
            let whole = produced_ns - stamp.frame_published_ns;
            self.frame_to_gate.add(whole as f64);
            if self.recent.len() == RECENT {
                self.recent.pop_front();
            }
            self.recent.push_back(whole);
            if let Some(gaze) = self.gaze_done.remove(&stamp.frame_id) {
                self.gaze_to_gate.add((produced_ns - gaze) as f64);
            }
        }
        if self.last_gate_state != Some(state) {
            self.last_gate_state = Some(state);
            self.state_since = Some((state, produced_ns));
        }
    }

    pub fn beam_switch(&mut self, on: bool, produced_ns: i64) {
        let to = if on {
            GateState::Enable
        } else {
            GateState::Inhibit
        };
        match self.state_since {
            Some((state, since)) if state == to && since <= produced_ns => {
                self.gate_to_beam.add((produced_ns - since) as f64);
                self.state_since = None;
            }
            _ => self.beam_switches_without_gate += 1,
        }
    }

    pub fn on_features(&mut self, f: &Features) {
        self.features(f.camera, f.stamp, f.produced_ns);
    }

    pub fn on_gaze(&mut self, g: &Gaze) {
        self.gaze(g.stamp, g.produced_ns);
    }

    pub fn on_gate(&mut self, g: &Gate) {
        self.gate(g.state, g.stamp, g.produced_ns);
    }

    pub fn on_event(&mut self, e: &Event) {
        if let EventKind::BeamTransition { beam_on, .. } = e.kind {
            self.beam_switch(beam_on, e.produced_ns);
        }
    }

    /// The newest whole-path samples, ns (for a live status line).
    pub fn recent_frame_to_gate(&self) -> Vec<i64> {
        self.recent.iter().copied().collect()
    }

    pub fn frame_to_gate(&self) -> &Histogram {
        &self.frame_to_gate
    }

    pub fn summary(&self) -> StageLatencies {
        StageLatencies {
            frame_to_features: CameraId::BOTH
                .into_iter()
                .map(|c| (c.to_string(), latency(&self.frame_to_features[c.index()])))
                .collect(),
            features_to_gaze: latency(&self.features_to_gaze),
            gaze_to_gate: latency(&self.gaze_to_gate),
            gate_to_beam: latency(&self.gate_to_beam),
            beam_switches_without_gate: self.beam_switches_without_gate,
            frame_to_gate: latency(&self.frame_to_gate),
        }
    }
}

impl StageLatencies {
    /// One line per stage, ms.
    pub fn table(&self, indent: &str) -> String {
        let mut rows: Vec<(String, &Latency)> = self
            .frame_to_features
            .iter()
            .map(|(camera, l)| (format!("frame -> features ({camera})"), l))
            .collect();
        rows.push(("features -> gaze".into(), &self.features_to_gaze));
        rows.push(("gaze -> gate".into(), &self.gaze_to_gate));
        rows.push(("gate -> beam interface".into(), &self.gate_to_beam));
        rows.push(("frame -> gate (whole path)".into(), &self.frame_to_gate));
        let mut out = format!(
            "{indent}{:<28} {:>8} {:>8} {:>8} {:>8} {:>8}  (ms)\n",
            "stage", "samples", "p50", "p99", "p99.9", "max"
        );
        for (name, l) in rows {
            out.push_str(&format!(
                "{indent}{name:<28} {:>8} {:>8.3} {:>8.3} {:>8.3} {:>8.3}\n",
                l.samples, l.p50_ms, l.p99_ms, l.p999_ms, l.max_ms
            ));
        }
        if self.beam_switches_without_gate > 0 {
            out.push_str(&format!(
                "{indent}({} beam switches without a gate message of their state before them: \
                 the held ENABLE expired or the input was refused)\n",
                self.beam_switches_without_gate
            ));
        }
        out
    }
}

/// A histogram of the whole path (log time, log count) with its percentiles marked, as a
/// self-contained SVG.
pub fn histogram_svg(title: &str, frame_to_gate: &Histogram, latency: &Latency) -> String {
    // 20 bins per decade, in ms, from 10 µs (the histogram's bins start at 100 ns).
    let bins: Vec<(f64, f64, u64)> = frame_to_gate
        .coarse(20)
        .into_iter()
        .skip(40)
        .map(|(lo, hi, n)| (lo / 1e6, hi / 1e6, n))
        .collect();
    let counts: Vec<u64> = bins.iter().map(|b| b.2).collect();
    // Only the decades that hold samples, at least 0.1 to 10 ms.
    let first = counts.iter().position(|c| *c > 0).unwrap_or(20).min(20) / 20 * 20;
    let last = ((counts.iter().rposition(|c| *c > 0).unwrap_or(59).max(59) / 20 + 1) * 20)
        .min(counts.len());
    let (x0, x1, y0, y1) = (70.0, 770.0, 40.0, 340.0);
    let decades_x = ((last - first) / 20) as f64;
    let x_of = |ms: f64| x0 + (ms.log10() - (-2.0 + first as f64 / 20.0)) / decades_x * (x1 - x0);
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let decades_y = (top + 1.0).log10().ceil().max(1.0);
    let y_of = |count: f64| y1 - (count + 1.0).log10() / decades_y * (y1 - y0);
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"800\" height=\"400\" \
         font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"800\" height=\"400\" fill=\"white\"/>\n\
         <text x=\"400\" y=\"22\" text-anchor=\"middle\" font-size=\"14\">{}</text>\n",
        escape(title)
    );
    for (i, count) in counts.iter().enumerate().take(last).skip(first) {
        if *count == 0 {
            continue;
        }
        let (a, b) = (x_of(bins[i].0), x_of(bins[i].1));
        let y = y_of(*count as f64);
        svg.push_str(&format!(
            "<rect x=\"{a:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#4a78b5\"><title>{:.3}-{:.3} ms: {count}</title></rect>\n",
            (b - a - 0.5).max(0.5),
            y1 - y,
            bins[i].0,
            bins[i].1
        ));
    }
    svg.push_str(&format!(
        "<line x1=\"{x0}\" y1=\"{y1}\" x2=\"{x1}\" y2=\"{y1}\" stroke=\"black\"/>\n\
         <line x1=\"{x0}\" y1=\"{y0}\" x2=\"{x0}\" y2=\"{y1}\" stroke=\"black\"/>\n"
    ));
    for decade in (first / 20)..=(last / 20) {
        for step in [1.0, 2.0, 5.0] {
            let ms = step * 10f64.powi(decade as i32 - 2);
            let x = x_of(ms);
            if x > x1 + 0.5 {
                break;
            }
            svg.push_str(&format!(
                "<line x1=\"{x:.1}\" y1=\"{y1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"black\"/>\
                 <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n",
                y1 + 5.0,
                y1 + 18.0,
                trim(ms)
            ));
        }
    }
    let mut ticks = vec![0.0];
    ticks.extend((0..decades_y as i32).map(|p| 10f64.powi(p)));
    for count in ticks {
        let y = y_of(count);
        let label = match count {
            c if c < 1e3 => format!("{c}"),
            c => format!("1e{}", c.log10().round()),
        };
        svg.push_str(&format!(
            "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{x0}\" y2=\"{y:.1}\" stroke=\"black\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{label}</text>\n",
            x0 - 5.0,
            x0 - 8.0,
            y + 4.0,
        ));
    }
    svg.push_str(&format!(
        "<text x=\"{:.1}\" y=\"385\" text-anchor=\"middle\">frame published -> gate published, ms ({} samples)</text>\n\
         <text x=\"18\" y=\"{:.1}\" text-anchor=\"middle\" transform=\"rotate(-90 18 {:.1})\">frames per bin</text>\n",
        (x0 + x1) / 2.0,
        latency.samples,
        (y0 + y1) / 2.0,
        (y0 + y1) / 2.0
    ));
    for (i, (name, ms, colour)) in [
        ("p50", latency.p50_ms, "#2a9d3f"),
        ("p99", latency.p99_ms, "#e08a00"),
        ("p99.9", latency.p999_ms, "#c8402a"),
        ("max", latency.max_ms, "#7a1fa2"),
    ]
    .into_iter()
    .enumerate()
    {
        if latency.samples == 0 || ms <= 0.0 {
            continue;
        }
        let x = x_of(ms).clamp(x0, x1);
        svg.push_str(&format!(
            "<line x1=\"{x:.1}\" y1=\"{y0}\" x2=\"{x:.1}\" y2=\"{y1}\" stroke=\"{colour}\" stroke-dasharray=\"4 3\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" fill=\"{colour}\">{name} {ms:.2} ms</text>\n",
            x + 3.0,
            y0 + 12.0 + 14.0 * i as f64
        ));
    }
    svg.push_str("</svg>\n");
    svg
}

fn trim(ms: f64) -> String {
    let text = format!("{ms:.2}");
    text.trim_end_matches('0').trim_end_matches('.').to_owned()
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn stamp(frame_id: u64) -> FrameStamp {
        FrameStamp {
            frame_id,
            capture_ns: frame_id as i64 * 10 * MS,
            frame_published_ns: frame_id as i64 * 10 * MS + MS,
        }
    }

    #[test]
    fn each_stage_is_measured_from_its_own_inputs() {
        let mut s = Stages::default();
        for id in 1..=100u64 {
            let published = stamp(id).frame_published_ns;
            // Left after 1 ms, right after 2 ms (the later one starts the solver's stage).
            s.features(CameraId::Left, stamp(id), published + MS);
            s.features(CameraId::Right, stamp(id), published + 2 * MS);
            s.gaze(stamp(id), published + 2 * MS + MS / 2);
            // Two gate messages per sample: only the first counts for the path.
            s.gate(GateState::Enable, Some(stamp(id)), published + 3 * MS);
            s.gate(GateState::Enable, Some(stamp(id)), published + 4 * MS);
        }
        let l = s.summary();
        assert_eq!(l.frame_to_features["left"].samples, 100);
        assert_eq!(l.frame_to_features["left"].p50_ms, 1.0);
        assert_eq!(l.frame_to_features["right"].max_ms, 2.0);
        assert_eq!(l.features_to_gaze.samples, 100);
        assert_eq!(l.features_to_gaze.p99_ms, 0.5);
        assert_eq!(l.gaze_to_gate.p50_ms, 0.5);
        assert_eq!(l.frame_to_gate.samples, 100);
        assert_eq!(l.frame_to_gate.max_ms, 3.0);
    }

    #[test]
    fn a_beam_switch_counts_from_the_first_gate_of_its_state() {
        let mut s = Stages::default();
        s.gate(GateState::Inhibit, None, 0);
        s.gate(GateState::Enable, None, 10 * MS);
        s.gate(GateState::Enable, None, 15 * MS);
        s.beam_switch(true, 11 * MS);
        s.gate(GateState::Inhibit, None, 20 * MS);
        s.beam_switch(false, 23 * MS);
        // Off with no inhibiting gate message since: the ENABLE expired.
        s.gate(GateState::Enable, None, 30 * MS);
        s.beam_switch(true, 31 * MS);
        s.beam_switch(false, 40 * MS);
        let l = s.summary();
        assert_eq!(l.gate_to_beam.samples, 3);
        assert!((l.gate_to_beam.p50_ms - 1.0).abs() < 0.01, "{l:?}");
        assert_eq!(l.gate_to_beam.max_ms, 3.0);
        assert_eq!(l.beam_switches_without_gate, 1);
    }

    fn of(samples: &[i64]) -> Histogram {
        let mut h = Histogram::of_ns();
        for ns in samples {
            h.add(*ns as f64);
        }
        h
    }

    #[test]
    fn the_percentiles_of_a_known_spread_within_a_percent() {
        let samples: Vec<i64> = (1..=1000).map(|i| i * MS / 100).collect();
        let l = latency(&of(&samples));
        assert_eq!(l.samples, 1000);
        for (got, want) in [(l.p50_ms, 5.0), (l.p99_ms, 9.9), (l.p999_ms, 9.99)] {
            assert!((got / want - 1.0).abs() < 0.01, "{got} for {want}: {l:?}");
        }
        assert_eq!(l.max_ms, 10.0);
        // Out of range and negative values count, at the extremes.
        let h = of(&[-5, 0, 10, 1_000 * 1_000 * MS]);
        assert_eq!(h.len(), 4);
        assert_eq!(h.percentile(0.0), -5.0);
        assert_eq!(h.percentile(100.0), 1e12);
    }

    #[test]
    fn a_histogram_has_the_same_size_after_a_million_samples() {
        let mut h = Histogram::of_ns();
        let before = h.counts.len();
        for i in 0..1_000_000i64 {
            h.add((MS + (i % 5000) * 1000) as f64);
        }
        assert_eq!(h.counts.len(), before);
        assert_eq!(h.len(), 1_000_000);
        assert!((h.percentile(50.0) / (3.5 * MS as f64) - 1.0).abs() < 0.01);
    }

    #[test]
    fn the_picture_counts_every_sample_once() {
        let samples: Vec<i64> = (0..500).map(|i| MS + i * 10_000).collect();
        let h = of(&samples);
        let svg = histogram_svg("room <1>", &h, &latency(&h));
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert!(svg.contains("room &lt;1&gt;"));
        let counted: u64 = svg
            .split("ms: ")
            .skip(1)
            .map(|rest| rest.split('<').next().unwrap().parse::<u64>().unwrap())
            .sum();
        assert_eq!(counted, 500);
        for mark in ["p50", "p99", "p99.9", "max"] {
            assert!(svg.contains(&format!(">{mark} ")), "{mark}");
        }
    }
}
