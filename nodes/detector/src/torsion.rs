//! Iris torsion: the iris annulus is unwrapped in polar coordinates around the pupil
//! (corrected for the ellipse, so a turned eye samples the same iris points), and the
//! signature is compared with the reference one by circular normalised cross-correlation;
//! a parabola through the peak gives the sub-sample shift. Lids and glints are masked: the
//! sectors where the pupil boundary was hidden, widened with radius as a straight lid
//! margin would be, the glints' surroundings, and on a second pass every angle that still
//! disagrees with the reference at the peak.

use crate::fit::EllipseParams;
use crate::image::Image;

/// Angular samples (0.5° each).
pub const ANGLES: usize = 720;
pub const RINGS: usize = 10;
const BIN_DEG: f64 = 360.0 / ANGLES as f64;
/// Search half-range when a previous torsion is known, and when not, in bins.
const TRACK_BINS: i64 = 24;
const ACQUIRE_BINS: i64 = 60;
/// Correlation length of the iris texture, in samples (for the uncertainty estimate).
const CORRELATION_SAMPLES: f64 = 4.0;

/// An unwrapped annulus: z-scored samples per ring and their weights (0 = masked).
#[derive(Clone)]
pub struct Signature {
    values: Vec<f32>,
    weights: Vec<f32>,
}

/// What is known of the frame to unwrap it.
pub struct Annulus<'a> {
    pub ellipse: &'a EllipseParams,
    /// Glint centres to mask.
    pub glints: &'a [[f64; 2]],
    /// Ray angles (radians, image frame) where the pupil boundary was hidden.
    pub hidden_angles: &'a [f64],
    /// Angular spacing of the rays.
    pub ray_spacing: f64,
    pub pupil_level: f32,
    pub iris_level: f32,
}

fn wrap(i: i64) -> usize {
    i.rem_euclid(ANGLES as i64) as usize
}

impl Signature {
    pub fn unwrap(image: &Image, annulus: &Annulus) -> Signature {
        let e = annulus.ellipse;
        let (a, b) = (e.semi_axes[0], e.semi_axes[1]);
        let (se, ce) = e.angle.sin_cos();
        // Rings from just outside the pupil edge over the inner iris.
        let inner = a + 4.0;
        let outer = a + (0.9 * a).min(60.0);
        let bright = annulus.iris_level + 0.5 * (255.0 - annulus.iris_level);
        let dark = annulus.pupil_level + 0.3 * (annulus.iris_level - annulus.pupil_level);
        let hidden = hidden_sectors(annulus.hidden_angles, annulus.ray_spacing);
        let mut values = vec![0f32; RINGS * ANGLES];
        let mut weights = vec![0f32; RINGS * ANGLES];
        let (cos_t, sin_t): (Vec<f64>, Vec<f64>) = (0..ANGLES)
            .map(|m| {
                let psi = m as f64 * BIN_DEG.to_radians();
                (psi.cos(), psi.sin())
            })
            .unzip();
        for ring in 0..RINGS {
            let radius = inner + (outer - inner) * ring as f64 / (RINGS - 1) as f64;
            let k = radius / a;
            let masked_sector = |psi: f64| {
                hidden.iter().any(|&(centre, half)| {
                    // A straight lid margin hiding the pupil within `half` of `centre`
                    // hides this ring within a wider angle.
                    let d = a * half.cos();
                    let wide = (d / radius).clamp(-1.0, 1.0).acos();
                    angle_between(psi, centre) <= wide + 0.02
                })
            };
            for m in 0..ANGLES {
                let (c, s) = (cos_t[m], sin_t[m]);
                // Direction psi in the circle frame aligned with the image axes: rotate
                // into the ellipse frame, scale by the axes, rotate back.
                let (u, v) = (c * ce + s * se, -c * se + s * ce);
                let (u, v) = (u * k * a, v * k * b);
                let x = e.centre[0] + u * ce - v * se;
                let y = e.centre[1] + u * se + v * ce;
                let i = ring * ANGLES + m;
                if !image.contains(x as f32, y as f32) {
                    continue;
                }
                let value = image.bilinear(x as f32, y as f32);
                values[i] = value;
                let near_glint = annulus
                    .glints
                    .iter()
                    .any(|g| (g[0] - x).hypot(g[1] - y) < 4.0);
                let psi = m as f64 * BIN_DEG.to_radians();
                if value > bright || value < dark || near_glint || masked_sector(psi) {
                    continue;
                }
                weights[i] = 1.0;
            }
        }
        let mut signature = Signature { values, weights };
        signature.standardise();
        signature
    }

    /// Zero mean and unit variance per ring over the unmasked samples.
    fn standardise(&mut self) {
        for ring in 0..RINGS {
            let range = ring * ANGLES..(ring + 1) * ANGLES;
            let (v, w) = (&mut self.values[range.clone()], &self.weights[range]);
            let n: f32 = w.iter().sum();
            if n < 16.0 {
                v.iter_mut().for_each(|x| *x = 0.0);
                continue;
            }
            let mean = v.iter().zip(w).map(|(x, w)| x * w).sum::<f32>() / n;
            let var = v
                .iter()
                .zip(w)
                .map(|(x, w)| w * (x - mean) * (x - mean))
                .sum::<f32>()
                / n;
            let sd = var.sqrt().max(1e-3);
            for (x, w) in v.iter_mut().zip(w) {
                *x = if *w > 0.0 { (*x - mean) / sd } else { 0.0 };
            }
        }
    }

    /// Fraction of samples not masked.
    pub fn coverage(&self) -> f64 {
        f64::from(self.weights.iter().sum::<f32>()) / (RINGS * ANGLES) as f64
    }

    /// Normalised correlation of `self` (the current frame) shifted by `shift` bins against
    /// `reference`, with the per-sample weights.
    fn correlation(&self, reference: &Signature, shift: i64, weights: Option<&[f32]>) -> (f64, f64) {
        let (mut xy, mut xx, mut yy, mut n) = (0f32, 0f32, 0f32, 0f32);
        for ring in 0..RINGS {
            let base = ring * ANGLES;
            let r_v = &reference.values[base..base + ANGLES];
            let r_w = &reference.weights[base..base + ANGLES];
            let c_v = &self.values[base..base + ANGLES];
            let c_w = &self.weights[base..base + ANGLES];
            let s = wrap(shift);
            // cur[m + shift] against ref[m], in the two contiguous runs of the wrap.
            for (from, to, j0) in [(0, ANGLES - s, s), (ANGLES - s, ANGLES, 0)] {
                let len = to - from;
                let extra = weights.map(|w| &w[from..to]);
                for k in 0..len {
                    let (m, j) = (from + k, j0 + k);
                    let w = r_w[m] * c_w[j] * extra.map_or(1.0, |e| e[k]);
                    xy += w * r_v[m] * c_v[j];
                    xx += w * r_v[m] * r_v[m];
                    yy += w * c_v[j] * c_v[j];
                    n += w;
                }
            }
        }
        let denom = (xx * yy).sqrt();
        if !(denom > 0.0) {
            return (0.0, 0.0);
        }
        (f64::from(xy / denom), f64::from(n))
    }
}

/// Runs of hidden rays as (centre angle, half width), radians.
fn hidden_sectors(angles: &[f64], spacing: f64) -> Vec<(f64, f64)> {
    if angles.is_empty() {
        return Vec::new();
    }
    let mut sorted: Vec<f64> = angles.iter().map(|a| a.rem_euclid(std::f64::consts::TAU)).collect();
    sorted.sort_by(f64::total_cmp);
    let mut runs: Vec<(f64, f64)> = Vec::new(); // (start, end)
    for &a in &sorted {
        match runs.last_mut() {
            Some((_, end)) if a - *end <= 1.5 * spacing => *end = a,
            _ => runs.push((a, a)),
        }
    }
    // Join the run that wraps through zero.
    if runs.len() > 1 {
        let (first_start, _) = runs[0];
        let last = runs[runs.len() - 1];
        if first_start + std::f64::consts::TAU - last.1 <= 1.5 * spacing {
            runs[0].0 = last.0 - std::f64::consts::TAU;
            runs.pop();
        }
    }
    runs.into_iter()
        .map(|(s, e)| ((s + e) / 2.0, (e - s) / 2.0 + spacing))
        .collect()
}

fn angle_between(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorsionEstimate {
    pub torsion_deg: f64,
    pub sigma_deg: f64,
    /// The correlation at the peak (0..1).
    pub peak: f64,
}

/// The rotation of `current` against `reference`, searched around `previous_deg` when known.
pub fn measure(
    reference: &Signature,
    current: &Signature,
    previous_deg: Option<f64>,
) -> Option<TorsionEstimate> {
    // The image shows the iris mirrored (its frame faces the camera): a torsion of +t moves
    // the pattern by -t in image angle.
    let (centre, reach) = match previous_deg {
        Some(t) => ((-t / BIN_DEG).round() as i64, TRACK_BINS),
        None => (0, ACQUIRE_BINS),
    };
    let scan = |weights: Option<&[f32]>, from: i64, to: i64| {
        let mut best: Option<(i64, f64)> = None;
        let mut values = Vec::with_capacity((to - from + 1) as usize);
        for s in from..=to {
            let (c, _) = current.correlation(reference, s, weights);
            values.push(c);
            if best.is_none_or(|(_, b)| c > b) {
                best = Some((s, c));
            }
        }
        best.map(|b| (b, values))
    };
    let ((peak_shift, _), _) = scan(None, centre - reach, centre + reach)?;
    // Second pass: mask the angles that disagree at the peak (lids over the iris, lashes).
    let weights = disagreement_mask(reference, current, peak_shift);
    let ((shift, peak), values) = scan(Some(&weights), peak_shift - 2, peak_shift + 2)?;
    let k = (shift - (peak_shift - 2)) as usize;
    if k == 0 || k + 1 >= values.len() {
        return None;
    }
    let (l, c, r) = (values[k - 1], values[k], values[k + 1]);
    let curvature = l - 2.0 * c + r;
    if !(curvature < 0.0) || !(peak > 0.2) {
        return None;
    }
    let offset = 0.5 * (l - r) / curvature;
    let (_, n) = current.correlation(reference, shift, Some(&weights));
    let independent = (n / CORRELATION_SAMPLES).max(1.0);
    let sigma_bins = ((1.0 - peak).max(1e-4) / (independent * -curvature)).sqrt();
    Some(TorsionEstimate {
        torsion_deg: -(shift as f64 + offset) * BIN_DEG,
        sigma_deg: sigma_bins * BIN_DEG,
        peak,
    })
}

/// Per-angle weights for the reference's angles: 0 where the two signatures, aligned at
/// `shift`, differ far more than elsewhere.
fn disagreement_mask(reference: &Signature, current: &Signature, shift: i64) -> Vec<f32> {
    let mut error = vec![0f32; ANGLES];
    let mut count = vec![0f32; ANGLES];
    for ring in 0..RINGS {
        let base = ring * ANGLES;
        for m in 0..ANGLES {
            let j = base + wrap(m as i64 + shift);
            let w = reference.weights[base + m] * current.weights[j];
            let d = reference.values[base + m] - current.values[j];
            error[m] += w * d * d;
            count[m] += w;
        }
    }
    let rms: Vec<f32> = error
        .iter()
        .zip(&count)
        .map(|(e, n)| if *n > 0.0 { (e / n).sqrt() } else { f32::NAN })
        .collect();
    // Smooth over ±4 bins: a lid hides a sector, not single angles.
    let smooth: Vec<f32> = (0..ANGLES)
        .map(|m| {
            let (mut s, mut n) = (0.0, 0.0);
            for d in -4i64..=4 {
                let v = rms[wrap(m as i64 + d)];
                if v.is_finite() {
                    s += v;
                    n += 1.0;
                }
            }
            if n > 0.0 { s / n } else { f32::NAN }
        })
        .collect();
    let mut sorted: Vec<f32> = smooth.iter().copied().filter(|v| v.is_finite()).collect();
    if sorted.is_empty() {
        return vec![1.0; ANGLES];
    }
    sorted.sort_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    let mad = {
        let mut dev: Vec<f32> = sorted.iter().map(|v| (v - median).abs()).collect();
        dev.sort_by(f32::total_cmp);
        dev[dev.len() / 2]
    };
    let limit = median + 4.0 * 1.4826 * mad.max(0.02);
    smooth
        .iter()
        .map(|v| if v.is_finite() && *v > limit { 0.0 } else { 1.0 })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hidden_rays_form_sectors_across_zero() {
        let spacing = std::f64::consts::TAU / 100.0;
        let angles: Vec<f64> = [98, 99, 0, 1, 2, 50, 51]
            .iter()
            .map(|k| *k as f64 * spacing)
            .collect();
        let sectors = hidden_sectors(&angles, spacing);
        assert_eq!(sectors.len(), 2, "{sectors:?}");
        let wrapped = sectors
            .iter()
            .find(|(c, _)| angle_between(*c, 0.0) < 1e-9)
            .unwrap();
        assert!((wrapped.1 - 3.0 * spacing).abs() < 1e-9, "{sectors:?}");
    }
}
