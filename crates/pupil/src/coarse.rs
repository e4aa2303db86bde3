//! Coarse pupil localisation: the window is averaged into 4x4 cells, the dark threshold is
//! taken from the cells' own histogram (Otsu's split of the darker half), and the dark
//! connected regions are scored for being pupil-like.

use crate::image::{Image, Window};

/// Cell size in pixels.
pub const CELL: usize = 4;

/// A pupil candidate, in image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blob {
    pub centre: [f64; 2],
    /// Semi-axes and major-axis angle (radians) of the region's moment ellipse.
    pub semi_axes: [f64; 2],
    pub angle: f64,
    /// Mean of the region's cells, DN.
    pub dark_level: f64,
    /// The threshold that separated it, DN.
    pub threshold: f64,
    /// The region touches the window's edge.
    pub touches_edge: bool,
}

/// Limits on what can be a pupil, in pixels.
#[derive(Clone, Copy, Debug)]
pub struct PupilLimits {
    pub min_radius_px: f64,
    pub max_radius_px: f64,
}

/// Cells of the smallest pupil worth reporting: a pupil half hidden by a lid still has a
/// third of its area.
fn min_cells(limits: PupilLimits) -> f64 {
    (std::f64::consts::PI * (limits.min_radius_px / CELL as f64).powi(2) / 3.0).max(4.0)
}

pub struct Coarse {
    cells: Vec<u16>,
    labels: Vec<u32>,
    stack: Vec<usize>,
}

impl Default for Coarse {
    fn default() -> Self {
        Self::new()
    }
}

impl Coarse {
    pub fn new() -> Coarse {
        Coarse {
            cells: Vec::new(),
            labels: Vec::new(),
            stack: Vec::new(),
        }
    }

    /// Pupil-like dark regions of `window`, best first; `near` prefers the one closest to a
    /// predicted centre (tracking).
    pub fn find(
        &mut self,
        image: &Image,
        window: Window,
        limits: PupilLimits,
        near: Option<[f64; 2]>,
    ) -> Vec<Blob> {
        let (cw, ch) = (window.width() / CELL, window.height() / CELL);
        if cw < 3 || ch < 3 {
            return Vec::new();
        }
        self.average(image, window, cw, ch);
        let Some(threshold) = dark_threshold(&self.cells, min_cells(limits)) else {
            return Vec::new();
        };
        let mut blobs = self.regions(cw, ch, threshold, limits, window);
        match near {
            Some(p) => blobs.sort_by(|a, b| {
                let d = |blob: &Blob| (blob.centre[0] - p[0]).hypot(blob.centre[1] - p[1]);
                d(a).total_cmp(&d(b))
            }),
            None => blobs.sort_by(|a, b| {
                (b.semi_axes[0] * b.semi_axes[1]).total_cmp(&(a.semi_axes[0] * a.semi_axes[1]))
            }),
        }
        blobs
    }

    /// Sums of 4x4 pixel cells (0..4080).
    fn average(&mut self, image: &Image, window: Window, cw: usize, ch: usize) {
        self.cells.clear();
        self.cells.resize(cw * ch, 0);
        for cy in 0..ch {
            // The rows two cells on, asked for now: the frame is new in memory.
            if cy + 2 < ch {
                for dy in 0..CELL {
                    let row = window.y0 + (cy + 2) * CELL + dy;
                    crate::image::prefetch(&image.row(row)[window.x0..window.x0 + cw * CELL]);
                }
            }
            let out = &mut self.cells[cy * cw..(cy + 1) * cw];
            for dy in 0..CELL {
                let row = &image.row(window.y0 + cy * CELL + dy)[window.x0..window.x0 + cw * CELL];
                for (cell, chunk) in out.iter_mut().zip(row.chunks_exact(CELL)) {
                    *cell += chunk.iter().map(|&p| u16::from(p)).sum::<u16>();
                }
            }
        }
    }

    fn regions(
        &mut self,
        cw: usize,
        ch: usize,
        threshold: u16,
        limits: PupilLimits,
        window: Window,
    ) -> Vec<Blob> {
        let cell_px = CELL as f64;
        let min_cells = min_cells(limits);
        let max_cells = std::f64::consts::PI * (limits.max_radius_px / cell_px + 1.0).powi(2);
        self.labels.clear();
        self.labels.resize(cw * ch, 0);
        let mut blobs = Vec::new();
        let mut label = 0;
        for start in 0..cw * ch {
            if self.labels[start] != 0 || self.cells[start] >= threshold {
                continue;
            }
            label += 1;
            let (mut n, mut sx, mut sy, mut sxx, mut sxy, mut syy, mut sum) =
                (0f64, 0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
            let mut edge = false;
            self.stack.clear();
            self.stack.push(start);
            self.labels[start] = label;
            while let Some(i) = self.stack.pop() {
                let (x, y) = (i % cw, i / cw);
                let (fx, fy) = (x as f64, y as f64);
                n += 1.0;
                sx += fx;
                sy += fy;
                sxx += fx * fx;
                sxy += fx * fy;
                syy += fy * fy;
                sum += f64::from(self.cells[i]);
                edge |= x == 0 || y == 0 || x + 1 == cw || y + 1 == ch;
                let mut visit = |j: usize| {
                    if self.labels[j] == 0 && self.cells[j] < threshold {
                        self.labels[j] = label;
                        self.stack.push(j);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < cw {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - cw);
                }
                if y + 1 < ch {
                    visit(i + cw);
                }
            }
            if n < min_cells || n > max_cells {
                continue;
            }
            let (mx, my) = (sx / n, sy / n);
            // Moments of the cells as unit squares (+1/12 each).
            let (cxx, cxy, cyy) = (
                sxx / n - mx * mx + 1.0 / 12.0,
                sxy / n - mx * my,
                syy / n - my * my + 1.0 / 12.0,
            );
            let half = (cxx + cyy) / 2.0;
            let root = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
            let (l1, l2) = (half + root, (half - root).max(1e-9));
            let (a, b) = (2.0 * l1.sqrt() * cell_px, 2.0 * l2.sqrt() * cell_px);
            // A filled ellipse has area pi a b; a lash line or a crease is thin or hollow.
            let fill = n * cell_px * cell_px / (std::f64::consts::PI * a * b);
            if b < limits.min_radius_px * 0.4 || a > limits.max_radius_px * 1.3 || b / a < 0.3 {
                continue;
            }
            if !(0.75..=1.3).contains(&fill) {
                continue;
            }
            blobs.push(Blob {
                centre: [
                    window.x0 as f64 + (mx + 0.5) * cell_px - 0.5,
                    window.y0 as f64 + (my + 0.5) * cell_px - 0.5,
                ],
                semi_axes: [a, b],
                angle: 0.5 * (2.0 * cxy).atan2(cxx - cyy),
                dark_level: sum / n / (CELL * CELL) as f64,
                threshold: f64::from(threshold) / (CELL * CELL) as f64,
                touches_edge: edge,
            });
        }
        blobs
    }
}

/// The threshold below which cells are dark: the middle of the histogram's valley after
/// its darkest substantial mode (the pupil), whatever the exposure. `None` when the window
/// has no contrast at all.
fn dark_threshold(cells: &[u16], min_cells: f64) -> Option<u16> {
    // Four counts interleaved, summed after: neighbouring cells share a level, and counting
    // into one made every increment wait for the last.
    let mut partial = [[0u32; 256]; 4];
    let mut chunks = cells.chunks_exact(4);
    for chunk in &mut chunks {
        for (h, &c) in partial.iter_mut().zip(chunk) {
            h[usize::from(c / 16)] += 1;
        }
    }
    for &c in chunks.remainder() {
        partial[0][usize::from(c / 16)] += 1;
    }
    let histogram: [f64; 256] =
        std::array::from_fn(|k| f64::from(partial.iter().map(|h| h[k]).sum::<u32>()));
    // The dark level: where the darkest min_cells/2 cells end.
    let mut seen = 0.0;
    let mut dark = 0;
    for (v, &h) in histogram.iter().enumerate() {
        seen += h;
        if seen >= min_cells / 2.0 {
            dark = v;
            break;
        }
    }
    let smooth: Vec<f64> = (0..256usize)
        .map(|v| {
            let lo = v.saturating_sub(1);
            let hi = (v + 1).min(255);
            histogram[lo..=hi].iter().sum::<f64>() / (hi - lo + 1) as f64
        })
        .collect();
    let end = (dark + 64).min(255);
    if end <= dark + 2 {
        return None;
    }
    let lowest = smooth[dark + 1..=end]
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    // The middle of the first run of the lowest value.
    let first = (dark + 1..=end).find(|&v| smooth[v] <= lowest)?;
    let last = (first..=end).take_while(|&v| smooth[v] <= lowest).last()?;
    // Nothing brighter than the valley: a uniform window.
    if !smooth[last + 1..].iter().any(|&h| h > lowest) {
        return None;
    }
    Some((((first + last) / 2 + 1) * 16) as u16)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(cx: f64, cy: f64, r: f64) -> Vec<u8> {
        let (w, h) = (320, 256);
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let iris = 80 + ((x * 0.7).sin() * 20.0) as i32;
                if (x - cx).hypot(y - cy) < r {
                    12
                } else {
                    iris as u8
                }
            })
            .collect()
    }

    #[test]
    fn finds_a_dark_disc_among_texture() {
        let pixels = disc(150.3, 120.6, 40.0);
        let image = Image::new(&pixels, 320, 256).unwrap();
        let limits = PupilLimits {
            min_radius_px: 20.0,
            max_radius_px: 100.0,
        };
        let blobs = Coarse::new().find(&image, Window::full(&image), limits, None);
        assert_eq!(blobs.len(), 1, "{blobs:?}");
        let b = blobs[0];
        assert!(
            (b.centre[0] - 150.3).abs() < 1.5 && (b.centre[1] - 120.6).abs() < 1.5,
            "{b:?}"
        );
        assert!((b.semi_axes[0] - 40.0).abs() < 3.0, "{b:?}");
        assert!(!b.touches_edge);
    }

    #[test]
    fn a_uniform_window_has_no_pupil() {
        let pixels = vec![90u8; 320 * 256];
        let image = Image::new(&pixels, 320, 256).unwrap();
        let limits = PupilLimits {
            min_radius_px: 20.0,
            max_radius_px: 100.0,
        };
        assert!(
            Coarse::new()
                .find(&image, Window::full(&image), limits, None)
                .is_empty()
        );
    }
}
