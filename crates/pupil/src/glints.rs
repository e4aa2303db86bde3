//! Corneal reflections near the pupil: compact spots far brighter than their surroundings,
//! located to sub-pixel precision by a Gaussian fit on the unsaturated rim (the log of a
//! Gaussian is a quadratic, so the fit is linear), then told apart by LED.

use nalgebra::{SMatrix, SVector};

use crate::fit::EllipseParams;
use crate::image::{Image, Window};

/// Values at or above this are taken as clipped by the sensor.
const SATURATED: u8 = 250;
/// Half-size of the fit box around a spot.
const FIT_REACH: i64 = 4;
/// A spot larger than this (px) is a broad highlight, not a corneal reflection.
const MAX_AREA: usize = 150;
/// Blur of the imaged pupil edge (sigma of its step, px).
const EDGE_SIGMA_PX: f64 = 0.8;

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
    /// stand well above it. `pupil`, when known, is the edge a glint may sit on.
    pub fn find(
        &mut self,
        image: &Image,
        centre: [f64; 2],
        reach: f64,
        floor: f64,
        pupil: Option<&EllipseParams>,
    ) -> Vec<Spot> {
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
            // Most rows hold nothing that bright: one pass the compiler vectorises says so.
            if row[window.x0..window.x1].iter().fold(0, |m, &v| m.max(v)) < threshold {
                continue;
            }
            for x in (window.x0..window.x1).step_by(2) {
                if row[x] < threshold || self.mask[(y - window.y0) * w + (x - window.x0)] {
                    continue;
                }
                let (dx, dy) = (x as f64 - centre[0], y as f64 - centre[1]);
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                if let Some(spot) = self.spot_at(image, window, threshold, (x, y), pupil) {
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
        pupil: Option<&EllipseParams>,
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
        let spot = fit_spot(image, centroid, n, f64::from(peak), pupil)?;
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
fn fit_spot(
    image: &Image,
    centroid: [f64; 2],
    area: usize,
    peak: f64,
    pupil: Option<&EllipseParams>,
) -> Option<Spot> {
    let (cx, cy) = (centroid[0].round() as i64, centroid[1].round() as i64);
    let inside = |x: i64, y: i64| {
        x >= 0 && y >= 0 && (x as usize) < image.width && (y as usize) < image.height
    };
    // Background: the median of the box's border on flat surroundings; over a gradient
    // (iris texture, the limbus) the border's transfinite (Coons) interpolation per pixel;
    // on the pupil's edge (a step from pupil to iris under the glint) the step itself.
    let r = FIT_REACH + 1;
    let ring = |x: i64, y: i64| -> Option<f64> {
        // Three-pixel mean along the ring against the noise of single pixels.
        let along = if y == cy - r || y == cy + r {
            (1, 0)
        } else {
            (0, 1)
        };
        let mut sum = 0.0;
        for k in -1..=1 {
            let (px, py) = (x + k * along.0, y + k * along.1);
            if !inside(px, py) {
                return None;
            }
            sum += f64::from(image.at(px as usize, py as usize));
        }
        Some(sum / 3.0)
    };
    let mut border = Vec::with_capacity(8 * r as usize + 4);
    let (mut top, mut bottom, mut left, mut right) = (vec![], vec![], vec![], vec![]);
    for k in -r..=r {
        for (x, y) in [
            (cx + k, cy - r),
            (cx + k, cy + r),
            (cx - r, cy + k),
            (cx + r, cy + k),
        ] {
            if inside(x, y) {
                border.push(f64::from(image.at(x as usize, y as usize)));
            }
        }
        let sides = [
            ring(cx + k, cy - r),
            ring(cx + k, cy + r),
            ring(cx - r, cy + k),
            ring(cx + r, cy + k),
        ];
        for (side, v) in [&mut top, &mut bottom, &mut left, &mut right]
            .into_iter()
            .zip(sides)
        {
            side.push(v);
        }
    }
    border.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        border
            .get((border.len() as f64 * q) as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let median = quantile(0.5);
    // Sensor noise alone spreads the quartiles by a few levels.
    let flat = quantile(0.75) - quantile(0.25) < 6.0;
    let complete = [&top, &bottom, &left, &right]
        .iter()
        .all(|side| side.iter().all(Option::is_some));
    let side = |s: &[Option<f64>], k: i64| s[(k + r) as usize].unwrap_or(median);
    // A glint on the pupil's edge: pupil level inside, iris level outside, blended across
    // the blurred edge; both levels from the ring's pixels well away from the edge.
    let edge = pupil.and_then(|e| {
        let (mut inner, mut outer) = (Vec::new(), Vec::new());
        for k in -r..=r {
            for (x, y) in [
                (cx + k, cy - r),
                (cx + k, cy + r),
                (cx - r, cy + k),
                (cx + r, cy + k),
            ] {
                if !inside(x, y) {
                    continue;
                }
                let d = edge_distance(e, [x as f64, y as f64]);
                let v = f64::from(image.at(x as usize, y as usize));
                if d < -1.5 {
                    inner.push(v);
                } else if d > 1.5 {
                    outer.push(v);
                }
            }
        }
        if inner.len() < 4 || outer.len() < 4 {
            return None;
        }
        let mid = |v: &mut Vec<f64>| {
            let middle = v.len() / 2;
            *v.select_nth_unstable_by(middle, f64::total_cmp).1
        };
        Some((e, mid(&mut inner), mid(&mut outer)))
    });
    let background_at = |dx: i64, dy: i64| -> f64 {
        if let Some((e, inner, outer)) = edge {
            let d = edge_distance(e, [(cx + dx) as f64, (cy + dy) as f64]);
            // The normal CDF by its logistic approximation.
            let out = 1.0 / (1.0 + (-1.702 * d / EDGE_SIGMA_PX).exp());
            return inner + (outer - inner) * out;
        }
        if flat || !complete {
            return median;
        }
        let u = (dx + r) as f64 / (2 * r) as f64;
        let v = (dy + r) as f64 / (2 * r) as f64;
        let corners = (1.0 - u) * (1.0 - v) * side(&top, -r)
            + u * (1.0 - v) * side(&top, r)
            + (1.0 - u) * v * side(&bottom, -r)
            + u * v * side(&bottom, r);
        (1.0 - v) * side(&top, dx)
            + v * side(&bottom, dx)
            + (1.0 - u) * side(&left, dy)
            + u * side(&right, dy)
            - corners
    };
    let background = median;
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
    let contrast = peak - background;
    // (row, ln value, weight) of every pixel used, for the residuals afterwards.
    let mut rows: Vec<(SVector<f64, 6>, f64, f64)> = Vec::with_capacity(81);
    for y in cy - FIT_REACH..=cy + FIT_REACH {
        for x in cx - FIT_REACH..=cx + FIT_REACH {
            if !inside(x, y) {
                continue;
            }
            let v = image.at(x as usize, y as usize);
            let above = f64::from(v) - background_at(x - cx, y - cy);
            if v >= SATURATED || above < 0.08 * contrast.max(1.0) {
                continue;
            }
            let (dx, dy) = ((x - cx) as f64, (y - cy) as f64);
            let row = SVector::<f64, 6>::from([1.0, dx, dy, dx * dx, dx * dy, dy * dy]);
            let weight = above * above;
            ata += row * row.transpose() * weight;
            atb += row * (above.ln() * weight);
            rows.push((row, above.ln(), weight));
        }
    }
    let used = rows.len();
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
    // Centre covariance: the coefficients' (the normal matrix's inverse times the weighted
    // residual variance, i.e. the pixels' own noise) through the centre's Jacobian in them.
    let residual: f64 = rows
        .iter()
        .map(|(row, ln, w)| w * (ln - row.dot(&c)).powi(2))
        .sum::<f64>()
        / (used - 6) as f64;
    let mut jacobian = SMatrix::<f64, 2, 6>::zeros();
    // ox = (b c2 - 2 d c1) / det, oy = (b c1 - 2 a c2) / det, det = 4 a d - b².
    jacobian[(0, 1)] = -2.0 * d / det;
    jacobian[(0, 2)] = b / det;
    jacobian[(1, 1)] = b / det;
    jacobian[(1, 2)] = -2.0 * a / det;
    jacobian[(0, 3)] = -4.0 * d * ox / det;
    jacobian[(0, 4)] = (c[2] + 2.0 * b * ox) / det;
    jacobian[(0, 5)] = (-2.0 * c[1] - 4.0 * a * ox) / det;
    jacobian[(1, 3)] = (-2.0 * c[2] - 4.0 * d * oy) / det;
    jacobian[(1, 4)] = (c[1] + 2.0 * b * oy) / det;
    jacobian[(1, 5)] = -4.0 * a * oy / det;
    let cov = ata.try_inverse().map_or([0.01, 0.0, 0.01], |m| {
        let centre = jacobian * m * jacobian.transpose() * residual * UNMODELLED_VARIANCE;
        [centre[(0, 0)], centre[(0, 1)], centre[(1, 1)]]
    });
    Some(Spot {
        centre: [cx as f64 + ox, cy as f64 + oy],
        cov,
        peak,
        sigma,
        area,
    })
}

/// The fit treats its pixels' residuals as independent, but neighbours share the background
/// estimate and the spot's departure from a Gaussian, so its centre variance is too small:
/// on the rig the squared error over the reported variance averages 1.41 (default layout)
/// and 1.49 (thesis layout) over 360 glints each.
const UNMODELLED_VARIANCE: f64 = 1.45;

/// Signed distance (px, positive outside) from `p` to the ellipse, along its ray from the
/// centre: exact for a circle, close for a pupil's mild ellipticity.
fn edge_distance(e: &EllipseParams, p: [f64; 2]) -> f64 {
    let (dx, dy) = (p[0] - e.centre[0], p[1] - e.centre[1]);
    let (s, c) = e.angle.sin_cos();
    let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
    let rho = ((u / e.semi_axes[0]).powi(2) + (v / e.semi_axes[1]).powi(2)).sqrt();
    let distance = dx.hypot(dy);
    if rho < 1e-9 {
        return -e.semi_axes[1];
    }
    distance - distance / rho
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
        let spots = GlintFinder::new().find(&image, [32.0, 32.0], 28.0, 90.0, None);
        assert_eq!(spots.len(), 1);
        let s = spots[0];
        assert!(
            (s.centre[0] - gx).abs() < 0.03 && (s.centre[1] - gy).abs() < 0.03,
            "{s:?}"
        );
        assert!((s.sigma - 1.1).abs() < 0.1, "{s:?}");
    }

    #[test]
    fn a_glint_on_the_pupil_edge_is_located_above_the_step() {
        let (w, h) = (96usize, 96usize);
        let pupil = EllipseParams {
            centre: [30.0, 48.0],
            semi_axes: [40.0, 38.0],
            angle: 0.2,
        };
        let (gx, gy) = (69.4, 49.3);
        let pixels: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let d = edge_distance(&pupil, [x, y]);
                let step = 20.0 + 80.0 / (1.0 + (-1.702 * d / EDGE_SIGMA_PX).exp());
                let d2 = (x - gx).powi(2) + (y - gy).powi(2);
                (step + 1100.0 * (-d2 / (2.0 * 1.1 * 1.1)).exp())
                    .min(255.0)
                    .round() as u8
            })
            .collect();
        let image = Image::new(&pixels, w, h).unwrap();
        for (edge, bound) in [(None, f64::INFINITY), (Some(&pupil), 0.03)] {
            let spots = GlintFinder::new().find(&image, [60.0, 48.0], 30.0, 100.0, edge);
            assert_eq!(spots.len(), 1);
            let error = (spots[0].centre[0] - gx).hypot(spots[0].centre[1] - gy);
            eprintln!("edge known: {}, error {error:.3} px", edge.is_some());
            assert!(error < bound, "{:?}", spots[0]);
        }
    }
}
