//! The report's time plot: one measure over the fraction against its tolerance, the beam-on
//! intervals shaded and the blinks and saccades marked, as inline SVG. Every sample counts:
//! each pixel column draws the lowest and highest sample in it.

/// What one panel shows.
pub struct Panel<'a> {
    pub title: &'a str,
    pub unit: &'a str,
    /// (time ns, value) in time order.
    pub points: &'a [(i64, f64)],
    pub tolerance: Option<f64>,
}

/// Marks drawn along the top: (label, colour, intervals in ns).
pub type Marks<'a> = [(&'a str, &'a str, &'a [(i64, i64)])];

const WIDTH: f64 = 900.0;
const HEIGHT: f64 = 220.0;
const LEFT: f64 = 60.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 30.0;
const BOTTOM: f64 = 35.0;

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A round step for about `count` ticks over `range`.
fn tick_step(range: f64, count: f64) -> f64 {
    let raw = (range / count).max(f64::MIN_POSITIVE);
    let magnitude = 10f64.powf(raw.log10().floor());
    let fraction = raw / magnitude;
    let nice = if fraction <= 1.0 {
        1.0
    } else if fraction <= 2.0 {
        2.0
    } else if fraction <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * magnitude
}

pub fn svg(
    panel: &Panel<'_>,
    span_ns: (i64, i64),
    beam_on: &[(i64, i64)],
    marks: &Marks<'_>,
) -> String {
    let (t0, t1) = span_ns;
    let duration = ((t1 - t0).max(1)) as f64;
    let (x0, x1) = (LEFT, WIDTH - RIGHT);
    let (y0, y1) = (TOP, HEIGHT - BOTTOM);
    let x_of = |t: i64| x0 + (t - t0) as f64 / duration * (x1 - x0);
    let top = panel
        .points
        .iter()
        .map(|p| p.1)
        .chain(panel.tolerance.map(|t| t * 1.25))
        .fold(0.0f64, f64::max)
        .max(1e-6);
    let y_of = |v: f64| y1 - (v / top).clamp(0.0, 1.0) * (y1 - y0);
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {WIDTH} {HEIGHT}\" width=\"{WIDTH}\" height=\"{HEIGHT}\" role=\"img\" aria-label=\"{}\">\n",
        escape(panel.title)
    );
    out.push_str(&format!(
        "<text x=\"{LEFT}\" y=\"18\" font-size=\"13\" font-weight=\"bold\">{} ({})</text>\n",
        escape(panel.title),
        escape(panel.unit)
    ));
    for (a, b) in beam_on {
        let (xa, xb) = (x_of(*a), x_of(*b));
        out.push_str(&format!(
            "<rect x=\"{xa:.1}\" y=\"{y0}\" width=\"{:.2}\" height=\"{:.1}\" fill=\"#c8ecc8\"/>\n",
            (xb - xa).max(0.3),
            y1 - y0
        ));
    }
    for (row, (_, colour, intervals)) in marks.iter().enumerate() {
        let y = y0 + 2.0 + row as f64 * 5.0;
        for (a, b) in intervals.iter() {
            let (xa, xb) = (x_of(*a), x_of(*b));
            out.push_str(&format!(
                "<rect x=\"{xa:.1}\" y=\"{y:.1}\" width=\"{:.2}\" height=\"4\" fill=\"{colour}\"/>\n",
                (xb - xa).max(1.0)
            ));
        }
    }
    // The axes and their ticks.
    let step = tick_step(top, 4.0);
    let mut v = 0.0;
    while v <= top * 1.0001 {
        let y = y_of(v);
        out.push_str(&format!(
            "<line x1=\"{x0}\" x2=\"{x1}\" y1=\"{y:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"end\">{}</text>\n",
            x0 - 5.0,
            y + 4.0,
            trim(v)
        ));
        v += step;
    }
    let seconds = duration / 1e9;
    let step_s = tick_step(seconds, 8.0);
    let mut s = 0.0;
    while s <= seconds * 1.0001 {
        let x = x0 + s / seconds * (x1 - x0);
        out.push_str(&format!(
            "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{y1}\" y2=\"{:.1}\" stroke=\"#999\"/><text x=\"{x:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\">{}</text>\n",
            y1 + 4.0,
            y1 + 16.0,
            trim(s)
        ));
        s += step_s;
    }
    out.push_str(&format!(
        "<text x=\"{x1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"end\">time (s)</text>\n",
        HEIGHT - 4.0
    ));
    out.push_str(&format!(
        "<rect x=\"{x0}\" y=\"{y0}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#666\"/>\n",
        x1 - x0,
        y1 - y0
    ));
    if let Some(t) = panel.tolerance {
        let y = y_of(t);
        out.push_str(&format!(
            "<line x1=\"{x0}\" x2=\"{x1}\" y1=\"{y:.1}\" y2=\"{y:.1}\" stroke=\"#c00\" stroke-dasharray=\"6 3\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" fill=\"#c00\" text-anchor=\"end\">tolerance {}</text>\n",
            x1 - 4.0,
            y - 4.0,
            trim(t)
        ));
    }
    // Per pixel column, the lowest and highest sample: a spike is never averaged away.
    let columns = (x1 - x0).ceil() as usize;
    let mut lows = vec![f64::INFINITY; columns + 1];
    let mut highs = vec![f64::NEG_INFINITY; columns + 1];
    for (t, v) in panel.points {
        let c = ((x_of(*t) - x0).round().max(0.0) as usize).min(columns);
        lows[c] = lows[c].min(*v);
        highs[c] = highs[c].max(*v);
    }
    let mut path = String::new();
    for c in 0..=columns {
        if highs[c].is_finite() {
            let x = x0 + c as f64;
            path.push_str(&format!(
                "M{x:.1} {:.1}V{:.1}",
                y_of(lows[c]) + 0.5,
                y_of(highs[c]) - 0.5
            ));
        }
    }
    out.push_str(&format!(
        "<path d=\"{path}\" stroke=\"#1f4e9c\" stroke-width=\"1.2\" fill=\"none\"/>\n"
    ));
    // The legend.
    let mut x = LEFT + 420.0;
    for (label, colour) in
        std::iter::once(("beam on", "#c8ecc8")).chain(marks.iter().map(|(l, c, _)| (*l, *c)))
    {
        out.push_str(&format!(
            "<rect x=\"{x:.1}\" y=\"9\" width=\"12\" height=\"10\" fill=\"{colour}\"/><text x=\"{:.1}\" y=\"18\" font-size=\"11\">{}</text>\n",
            x + 16.0,
            escape(label)
        ));
        x += 24.0 + 7.0 * label.len() as f64;
    }
    out.push_str("</svg>\n");
    out
}

fn trim(v: f64) -> String {
    let text = format!("{v:.3}");
    text.trim_end_matches('0').trim_end_matches('.').to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_sample_draws_and_a_spike_survives_the_columns() {
        // 100 000 samples at zero but one spike of 5: the drawn path reaches the top.
        let mut points: Vec<(i64, f64)> = (0..100_000).map(|i| (i * 1_000, 0.0)).collect();
        points[50_000].1 = 5.0;
        let panel = Panel {
            title: "tumour displacement",
            unit: "mm",
            points: &points,
            tolerance: Some(1.0),
        };
        let svg = svg(&panel, (0, 100_000_000), &[(0, 50_000_000)], &[]);
        // The top of the plot (y = TOP) is 5 mm: the spike's column goes up to it.
        assert!(svg.contains(&format!("V{:.1}", TOP - 0.5)), "{svg}");
        assert!(svg.contains("tolerance 1"));
        assert!(svg.contains("#c8ecc8"));
        assert!((tick_step(5.0, 4.0) - 2.0).abs() < 1e-12);
        assert!((tick_step(0.3, 4.0) - 0.1).abs() < 1e-12);
    }
}
