//! Corneal reflections near the pupil: compact spots far brighter than their surroundings,
//! located to sub-pixel precision by a Gaussian fit on the unsaturated rim (the log of a
//! Gaussian is a quadratic, so the fit is linear), then told apart by LED.

use nalgebra::{SMatrix, SVector};

use crate::image::{Image, Window};

/// Values at or above this are taken as clipped by the sensor.
const SATURATED: u8 = 250;
/// Half-size of the fit box around a spot.
const FIT_REACH: i64 = 4;
/// A spot larger than this (px) is a broad highlight, not a corneal reflection.
const MAX_AREA: usize = 150;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spot {
    pub centre: [f64; 2],
    /// Covariance of the centre: xx, xy, yy, px².
    pub cov: [f64; 3],
    pub peak: f64,
    /// Fitted Gaussian width, px (0 when only the saturated core was usable).
    pub sigma: f64,
    pub area: usize,
}

pub struct GlintFinder {
    mask: Vec<bool>,
    stack: Vec<(usize, usize)>,
}

impl Default for GlintFinder {
    fn default() -> Self {
        Self::new()
    }
}

impl GlintFinder {
    pub fn new() -> GlintFinder {
        GlintFinder {
            mask: Vec::new(),
            stack: Vec::new(),
        }
    }

    /// Bright compact spots inside the disc `centre`/`reach`, brightest first. `floor` is
    /// the level of the brightest ordinary surface there (the iris); a reflection must
    /// stand well above it.
    pub fn find(&mut self, image: &Image, centre: [f64; 2], reach: f64, floor: f64) -> Vec<Spot> {
        let window = Window::around(image, centre, reach);
        let (w, h) = (window.width(), window.height());
        if w < 2 * FIT_REACH as usize + 3 || h < 2 * FIT_REACH as usize + 3 {
            return Vec::new();
        }
        let threshold = (floor + 0.5 * (255.0 - floor)).clamp(0.0, 254.0) as u8;
        self.mask.clear();
        self.mask.resize(w * h, false);
        let mut spots = Vec::new();
        // The saturated core of a reflection is wider than two pixels: a sparse scan finds it.
        for y in (window.y0..window.y1).step_by(2) {
            let row = image.row(y);
            for x in (window.x0..window.x1).step_by(2) {
                if row[x] < threshold || self.mask[(y - window.y0) * w + (x - window.x0)] {
                    continue;
                }
                let (dx, dy) = (x as f64 - centre[0], y as f64 - centre[1]);
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                if let Some(spot) = self.spot_at(image, window, threshold, (x, y)) {
                    spots.push(spot);
                }
            }
        }
        spots.sort_by(|a, b| b.peak.total_cmp(&a.peak));
        spots
    }

    fn spot_at(
        &mut self,
        image: &Image,
        window: Window,
        threshold: u8,
        seed: (usize, usize),
    ) -> Option<Spot> {
        let w = window.width();
        let index = |x: usize, y: usize| (y - window.y0) * w + (x - window.x0);
        self.stack.clear();
        self.stack.push(seed);
        self.mask[index(seed.0, seed.1)] = true;
        let (mut n, mut sx, mut sy, mut peak) = (0usize, 0f64, 0f64, 0u8);
        let mut touches = false;
        while let Some((x, y)) = self.stack.pop() {
            n += 1;
            let v = image.at(x, y);
            peak = peak.max(v);
            sx += x as f64;
            sy += y as f64;
            touches |= x == window.x0 || y == window.y0 || x + 1 == window.x1 || y + 1 == window.y1;
            for (nx, ny) in [
                (x.wrapping_sub(1), y),
                (x + 1, y),
                (x, y.wrapping_sub(1)),
                (x, y + 1),
            ] {
                if nx < window.x0 || ny < window.y0 || nx >= window.x1 || ny >= window.y1 {
                    continue;
                }
                let i = index(nx, ny);
                if !self.mask[i] && image.at(nx, ny) >= threshold {
                    self.mask[i] = true;
                    self.stack.push((nx, ny));
                }
            }
        }
        // The whole region is marked, so the scan does not restart inside a broad highlight.
        if n > MAX_AREA || touches {
            return None;
        }
        let centroid = [sx / n as f64, sy / n as f64];
        let spot = fit_spot(image, centroid, n, f64::from(peak))?;
        // A reflection is a spot of the optics' width; noise on a bright surface is a pixel.
        let shaped = if spot.sigma > 0.0 {
            (0.5..=4.0).contains(&spot.sigma)
        } else {
            n >= 4
        };
        shaped.then_some(spot)
    }
}

/// Gaussian fit on the pixels around a spot: ln(v - background) = c0 + c1 x + c2 y +
/// c3 x² + c4 xy + c5 y², weighted by (v - background)² (so each equation carries equal
/// noise), over the unsaturated pixels clearly above the background. Falls back to the
/// centroid of the core when the rim has too few pixels.
fn fit_spot(image: &Image, centroid: [f64; 2], area: usize, peak: f64) -> Option<Spot> {
    let (cx, cy) = (centroid[0].round() as i64, centroid[1].round() as i64);
    let inside = |x: i64, y: i64| {
        x >= 0 && y >= 0 && (x as usize) < image.width && (y as usize) < image.height
    };
    // Background: the median of the box's border.
    let mut border = Vec::with_capacity(8 * FIT_REACH as usize + 8);
    let r = FIT_REACH + 1;
    for k in -r..=r {
        for (x, y) in [
            (cx + k, cy - r),
            (cx + k, cy + r),
            (cx - r, cy + k),
            (cx + r, cy + k),
        ] {
            if inside(x, y) {
                border.push(image.at(x as usize, y as usize));
            }
        }
    }
    border.sort_unstable();
    let background = border.get(border.len() / 2).map_or(0.0, |&b| f64::from(b));
    // Far brighter than its own surroundings, not just than the iris.
    if peak - background < 0.4 * (255.0 - background) {
        return None;
    }
    let fallback = Some(Spot {
        centre: centroid,
        cov: [0.25, 0.0, 0.25],
        peak,
        sigma: 0.0,
        area,
    });
    let mut ata = SMatrix::<f64, 6, 6>::zeros();
    let mut atb = SVector::<f64, 6>::zeros();
    let mut used = 0;
    let contrast = peak - background;
    for y in cy - FIT_REACH..=cy + FIT_REACH {
        for x in cx - FIT_REACH..=cx + FIT_REACH {
            if !inside(x, y) {
                continue;
            }
            let v = image.at(x as usize, y as usize);
            let above = f64::from(v) - background;
            if v >= SATURATED || above < 0.08 * contrast.max(1.0) {
                continue;
            }
            let (dx, dy) = ((x - cx) as f64, (y - cy) as f64);
            let row = SVector::<f64, 6>::from([1.0, dx, dy, dx * dx, dx * dy, dy * dy]);
            let weight = above * above;
            ata += row * row.transpose() * weight;
            atb += row * (above.ln() * weight);
            used += 1;
        }
    }
    if used < 8 {
        return fallback;
    }
    let Some(c) = ata.lu().solve(&atb) else {
        return fallback;
    };
    // Centre where the quadratic's gradient vanishes; it must be a maximum.
    let (a, b, d) = (c[3], c[4], c[5]);
    let det = 4.0 * a * d - b * b;
    if !(a < 0.0 && d < 0.0 && det > 0.0) {
        return fallback;
    }
    let ox = (b * c[2] - 2.0 * d * c[1]) / det;
    let oy = (b * c[1] - 2.0 * a * c[2]) / det;
    if ox.hypot(oy) > 2.0 {
        return fallback;
    }
    let sigma = (-1.0 / (a + d)).sqrt();
    // Centre variance ~ sigma² / (effective photons): here from the fit's normal matrix.
    let cov = ata.try_inverse().map_or([0.01, 0.0, 0.01], |m| {
        let s = sigma * sigma;
        [m[(1, 1)] * s, m[(1, 2)] * s, m[(2, 2)] * s]
    });
    Some(Spot {
        centre: [cx as f64 + ox, cy as f64 + oy],
        cov,
        peak,
        sigma,
        area,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clipped_gaussian_is_located_from_its_rim() {
        let (w, h) = (64usize, 64usize);
        let (gx, gy) = (30.37, 33.71);
        let pixels: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let d2 = (x - gx).powi(2) + (y - gy).powi(2);
                (20.0 + 1100.0 * (-d2 / (2.0 * 1.1 * 1.1)).exp())
                    .min(255.0)
                    .round() as u8
            })
            .collect();
        let image = Image::new(&pixels, w, h).unwrap();
        let spots = GlintFinder::new().find(&image, [32.0, 32.0], 28.0, 90.0);
        assert_eq!(spots.len(), 1);
        let s = spots[0];
        assert!(
            (s.centre[0] - gx).abs() < 0.03 && (s.centre[1] - gy).abs() < 0.03,
            "{s:?}"
        );
        assert!((s.sigma - 1.1).abs() < 0.1, "{s:?}");
    }
}
