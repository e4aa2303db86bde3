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
/// Rings over the inner iris: six sample it as well as ten did for the torsion bounds (rig
/// treatment scenario: error median 0.0042°, max 0.021°; ±10°: median 0.042°, max 0.16°;
/// with ten 0.0044°/0.017° and 0.039°/0.15°) at six tenths of the unwrap and correlation.
pub const RINGS: usize = 6;
const BIN_DEG: f64 = 360.0 / ANGLES as f64;
/// Search half-range when a previous torsion is known, and when not, in bins.
const TRACK_BINS: i64 = 3;
const ACQUIRE_BINS: i64 = 60;
/// The error the texture's noise does not explain: the iris seen through the cornea is not
/// just turned but warped as the eye rotates and the masks change. Against the rig's image
/// truth over the treatment scenario it is 0.004–0.017° median, 0.009–0.07° p90 per camera
/// and layout, where the noise alone predicts about 0.007° sigma.
const UNMODELLED_DEG: f64 = 0.015;
/// Consecutive hidden boundary rays that make a lid sector.
const MIN_LID_RAYS: usize = 4;
/// Correlation length of the iris texture, in samples (for the uncertainty estimate).
const CORRELATION_SAMPLES: f64 = 4.0;

/// An unwrapped annulus: z-scored samples per ring (0 where masked), their weights (0 or
/// 1) and squares, laid out so the correlation is four multiply-adds per sample.
#[derive(Clone)]
pub struct Signature {
    values: Vec<f32>,
    weights: Vec<f32>,
    squares: Vec<f32>,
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

impl Default for Signature {
    /// An empty signature; [`Signature::unwrap_into`] sizes it.
    fn default() -> Self {
        Signature {
            values: Vec::new(),
            weights: Vec::new(),
            squares: Vec::new(),
        }
    }
}

impl Signature {
    pub fn unwrap(image: &Image, annulus: &Annulus) -> Signature {
        let mut signature = Signature::default();
        signature.unwrap_into(image, annulus);
        signature
    }

    /// Unwraps into this signature's buffers (no allocation per frame).
    pub fn unwrap_into(&mut self, image: &Image, annulus: &Annulus) {
        for buffer in [&mut self.values, &mut self.weights, &mut self.squares] {
            buffer.resize(RINGS * ANGLES, 0.0);
        }
        let e = annulus.ellipse;
        let (a, b) = (e.semi_axes[0], e.semi_axes[1]);
        let (se, ce) = e.angle.sin_cos();
        // Rings from just outside the pupil edge over the inner iris.
        let inner = a + 4.0;
        let outer = a + (0.9 * a).min(60.0);
        let bright = annulus.iris_level + 0.5 * (255.0 - annulus.iris_level);
        let dark = annulus.pupil_level + 0.3 * (annulus.iris_level - annulus.pupil_level);
        let hidden = hidden_sectors(annulus.hidden_angles, annulus.ray_spacing);
        let mut lid = [false; ANGLES];
        // Each angle's step per unit of `k` (the ring's radius over `a`): the direction psi
        // in the circle frame aligned with the image axes, rotated into the ellipse frame,
        // scaled by the axes and rotated back. The same for every ring, so taken once.
        let mut steps = [(0.0f64, 0.0f64); ANGLES];
        for (step, &(s, c)) in steps.iter_mut().zip(ANGLE_TABLE.get()) {
            let (u, v) = (c * ce + s * se, -c * se + s * ce);
            let (u, v) = (u * a, v * b);
            *step = (u * ce - v * se, u * se + v * ce);
        }
        let (mut xs, mut ys) = ([0f64; ANGLES], [0f64; ANGLES]);
        let (mut px, mut py, mut sampled) = ([0f32; ANGLES], [0f32; ANGLES], [0f32; ANGLES]);
        for ring in 0..RINGS {
            let radius = inner + (outer - inner) * ring as f64 / (RINGS - 1) as f64;
            let k = radius / a;
            // A straight lid margin hiding the pupil within `half` of `centre` hides this
            // ring within a wider angle.
            lid.fill(false);
            for &(centre, half) in &hidden {
                let wide = (a * half.cos() / radius).clamp(-1.0, 1.0).acos() + 0.02;
                let (from, to) = (
                    ((centre - wide).to_degrees() / BIN_DEG).floor() as i64,
                    ((centre + wide).to_degrees() / BIN_DEG).ceil() as i64,
                );
                for m in from..=to {
                    lid[wrap(m)] = true;
                }
            }
            // The ring's points, then their samples in one pass (a point outside the image
            // is sampled at the origin and not used).
            for ((&(dx, dy), x), y) in steps.iter().zip(xs.iter_mut()).zip(ys.iter_mut()) {
                (*x, *y) = (e.centre[0] + k * dx, e.centre[1] + k * dy);
            }
            for (((p, q), &x), &y) in px.iter_mut().zip(py.iter_mut()).zip(&xs).zip(&ys) {
                let inside = image.contains(x as f32, y as f32);
                (*p, *q) = if inside {
                    (x as f32, y as f32)
                } else {
                    (0.0, 0.0)
                };
            }
            image.bilinear_many(&px, &py, &mut sampled);
            for (m, &hidden) in lid.iter().enumerate() {
                let i = ring * ANGLES + m;
                self.values[i] = 0.0;
                self.weights[i] = 0.0;
                let (x, y) = (xs[m], ys[m]);
                if hidden || !image.contains(x as f32, y as f32) {
                    continue;
                }
                let value = sampled[m];
                if value > bright || value < dark {
                    continue;
                }
                let near_glint = annulus.glints.iter().any(|g| {
                    let (dx, dy) = (g[0] - x, g[1] - y);
                    dx * dx + dy * dy < 16.0
                });
                if near_glint {
                    continue;
                }
                self.values[i] = value;
                self.weights[i] = 1.0;
            }
        }
        self.standardise();
    }

    /// Zero mean and unit variance per ring over the unmasked samples.
    fn standardise(&mut self) {
        for ring in 0..RINGS {
            let range = ring * ANGLES..(ring + 1) * ANGLES;
            let (v, w) = (
                &mut self.values[range.clone()],
                &self.weights[range.clone()],
            );
            let n: f32 = w.iter().sum();
            if n < 16.0 {
                v.iter_mut().for_each(|x| *x = 0.0);
                self.weights[ring * ANGLES..(ring + 1) * ANGLES].fill(0.0);
                continue;
            }
            let mean = lane_sum(v, w, |x, w| x * w) / n;
            let var = lane_sum(v, w, |x, w| w * (x - mean) * (x - mean)) / n;
            let sd = var.sqrt().max(1e-3);
            for (x, w) in v.iter_mut().zip(w) {
                *x = if *w > 0.0 { (*x - mean) / sd } else { 0.0 };
            }
        }
        for ((q, v), w) in self.squares.iter_mut().zip(&self.values).zip(&self.weights) {
            *q = v * v * w;
        }
    }

    /// Fraction of samples not masked.
    pub fn coverage(&self) -> f64 {
        f64::from(self.weights.iter().sum::<f32>()) / (RINGS * ANGLES) as f64
    }

    /// Normalised correlation of `self` (the current frame) shifted by `shift` bins against
    /// `reference`, and the number of samples both have.
    fn correlation(&self, reference: &Signature, shift: i64) -> (f64, f64) {
        let (mut xy, mut xx, mut yy, mut n) = (0f32, 0f32, 0f32, 0f32);
        let s = wrap(shift);
        for ring in 0..RINGS {
            let base = ring * ANGLES;
            // cur[m + shift] against ref[m], in the two contiguous runs of the wrap.
            for (from, to, j0) in [(0, ANGLES - s, s), (ANGLES - s, ANGLES, 0)] {
                let len = to - from;
                let r = base + from..base + to;
                let c = base + j0..base + j0 + len;
                let (rv, rw, rq) = (
                    &reference.values[r.clone()],
                    &reference.weights[r.clone()],
                    &reference.squares[r],
                );
                let (cv, cw, cq) = (
                    &self.values[c.clone()],
                    &self.weights[c.clone()],
                    &self.squares[c],
                );
                // Equal lengths, said once: the loops below then need no bounds checks.
                assert!([rv, rw, rq, cv, cw, cq].iter().all(|v| v.len() == len));
                let whole = len - len % LANES;
                let [lxy, lxx, lyy, ln] = lane_sums([rv, rw, rq, cv, cw, cq].map(|v| &v[..whole]));
                for k in whole..len {
                    xy += rv[k] * cv[k];
                    xx += rq[k] * cw[k];
                    yy += cq[k] * rw[k];
                    n += rw[k] * cw[k];
                }
                xy += lxy.iter().sum::<f32>();
                xx += lxx.iter().sum::<f32>();
                yy += lyy.iter().sum::<f32>();
                n += ln.iter().sum::<f32>();
            }
        }
        let denom = (xx * yy).sqrt();
        if !(denom > 0.0) {
            return (0.0, 0.0);
        }
        (f64::from(xy / denom), f64::from(n))
    }

    /// A copy without the angles whose `keep` is 0.
    fn masked(&self, keep: &[f32]) -> Signature {
        let mut out = self.clone();
        for ring in 0..RINGS {
            for (m, k) in keep.iter().enumerate() {
                let i = ring * ANGLES + m;
                out.values[i] *= k;
                out.weights[i] *= k;
                out.squares[i] *= k;
            }
        }
        out
    }
}

/// The sum of `f` over `a` and `b` in eight lanes: one long chain of dependent adds is
/// what made these sums slow.
fn lane_sum(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let whole = a.len() - a.len() % LANES;
    let mut lanes = [0f32; LANES];
    for (ca, cb) in a[..whole]
        .chunks_exact(LANES)
        .zip(b[..whole].chunks_exact(LANES))
    {
        for l in 0..LANES {
            lanes[l] += f(ca[l], cb[l]);
        }
    }
    let tail: f32 = a[whole..]
        .iter()
        .zip(&b[whole..])
        .map(|(&x, &y)| f(x, y))
        .sum();
    lanes.iter().sum::<f32>() + tail
}

/// Lanes of the correlation's sums.
const LANES: usize = 8;

/// The correlation's four sums over `[rv, rw, rq, cv, cw, cq]` (lengths a multiple of
/// [`LANES`]), lane by lane. Masked samples are zero, so products need no weights.
fn lane_sums(v: [&[f32]; 6]) -> [[f32; LANES]; 4] {
    let len = v[0].len();
    assert!(len.is_multiple_of(LANES) && v.iter().all(|s| s.len() == len));
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above; the lengths are asserted.
        return unsafe { avx2::lane_sums(v) };
    }
    scalar_lane_sums(v)
}

fn scalar_lane_sums(v: [&[f32]; 6]) -> [[f32; LANES]; 4] {
    let len = v[0].len();
    let [rv, rw, rq, cv, cw, cq] = v;
    let mut sums = [[0f32; LANES]; 4];
    for k0 in (0..len).step_by(LANES) {
        // Lane by lane, as the vector version adds them.
        #[allow(clippy::needless_range_loop)]
        for l in 0..LANES {
            let k = k0 + l;
            sums[0][l] += rv[k] * cv[k];
            sums[1][l] += rq[k] * cw[k];
            sums[2][l] += cq[k] * rw[k];
            sums[3][l] += rw[k] * cw[k];
        }
    }
    sums
}

/// [`lane_sums`] in AVX registers: the compiler left the lanes in SSE halves with scalar
/// loads. The same multiplies and adds per lane, so the same sums.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::LANES;

    /// # Safety
    /// The CPU must have AVX2; the six slices must have one length, a multiple of 8.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn lane_sums(v: [&[f32]; 6]) -> [[f32; LANES]; 4] {
        let len = v[0].len();
        let [rv, rw, rq, cv, cw, cq] = v.map(<[f32]>::as_ptr);
        let mut acc = [_mm256_setzero_ps(); 4];
        for k in (0..len).step_by(LANES) {
            // SAFETY: k + 8 <= len, the length of every slice.
            let load = |p: *const f32| unsafe { _mm256_loadu_ps(p.add(k)) };
            let (a, b, c, d, e, f) = (load(rv), load(rw), load(rq), load(cv), load(cw), load(cq));
            acc[0] = _mm256_add_ps(acc[0], _mm256_mul_ps(a, d));
            acc[1] = _mm256_add_ps(acc[1], _mm256_mul_ps(c, e));
            acc[2] = _mm256_add_ps(acc[2], _mm256_mul_ps(f, b));
            acc[3] = _mm256_add_ps(acc[3], _mm256_mul_ps(b, e));
        }
        let mut out = [[0f32; LANES]; 4];
        for (o, a) in out.iter_mut().zip(acc) {
            // SAFETY: `o` holds eight f32.
            unsafe { _mm256_storeu_ps(o.as_mut_ptr(), a) };
        }
        out
    }
}

struct AngleTable(std::sync::OnceLock<Vec<(f64, f64)>>);

impl AngleTable {
    fn get(&self) -> &[(f64, f64)] {
        self.0.get_or_init(|| {
            (0..ANGLES)
                .map(|m| (m as f64 * BIN_DEG).to_radians().sin_cos())
                .collect()
        })
    }
}

static ANGLE_TABLE: AngleTable = AngleTable(std::sync::OnceLock::new());

/// Runs of hidden rays as (centre angle, half width), radians.
fn hidden_sectors(angles: &[f64], spacing: f64) -> Vec<(f64, f64)> {
    if angles.is_empty() {
        return Vec::new();
    }
    let mut sorted: Vec<f64> = angles
        .iter()
        .map(|a| a.rem_euclid(std::f64::consts::TAU))
        .collect();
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
    // A lid hides a run of rays; single rays are lost to glints and noise.
    runs.into_iter()
        .filter(|(s, e)| e - s >= (MIN_LID_RAYS - 1) as f64 * spacing - 1e-9)
        .map(|(s, e)| ((s + e) / 2.0, (e - s) / 2.0 + spacing))
        .collect()
}

#[cfg(test)]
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

/// Correlation lost since the previous frame that makes tracking search the whole range: a
/// wrong local peak of the iris texture matches far worse than the true one (noise and blur
/// cost a few hundredths from frame to frame).
const PEAK_DROP: f64 = 0.2;

/// The rotation of `current` against `reference`, searched around the previous estimate
/// when known.
pub fn measure(
    reference: &Signature,
    current: &Signature,
    previous: Option<&TorsionEstimate>,
) -> Option<TorsionEstimate> {
    let previous_deg = previous.map(|p| p.torsion_deg);
    // The image shows the iris mirrored (its frame faces the camera): a torsion of +t moves
    // the pattern by -t in image angle.
    let (centre, reach) = match previous_deg {
        Some(t) => ((-t / BIN_DEG).round() as i64, TRACK_BINS),
        None => (0, ACQUIRE_BINS),
    };
    let scan = |reference: &Signature, from: i64, to: i64| {
        let mut best: Option<(i64, f64, f64)> = None;
        let mut values = Vec::with_capacity((to - from + 1) as usize);
        for s in from..=to {
            let (c, n) = current.correlation(reference, s);
            values.push(c);
            if best.is_none_or(|(_, b, _)| c > b) {
                best = Some((s, c, n));
            }
        }
        best.map(|b| (b, values))
    };
    let ((mut peak_shift, tracked, _), _) = scan(reference, centre - reach, centre + reach)?;
    // A best match on the tracking window's edge is no peak, and one far worse than the
    // previous frame's is another: the iris turned (or the image jumped, after a saccade)
    // further than tracking follows. Search the whole range again.
    if let Some(previous) = previous
        && ((peak_shift - centre).abs() >= reach || tracked < previous.peak - PEAK_DROP)
    {
        let ((shift, best, _), _) = scan(reference, -ACQUIRE_BINS, ACQUIRE_BINS)?;
        if best > tracked {
            peak_shift = shift;
        }
    }
    // Second pass: mask the angles that disagree at the peak (lids over the iris, lashes).
    let agreeing = reference.masked(&disagreement_mask(reference, current, peak_shift));
    let ((shift, peak, n), values) = scan(&agreeing, peak_shift - 2, peak_shift + 2)?;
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
    let independent = (n / CORRELATION_SAMPLES).max(1.0);
    let sigma_bins = ((1.0 - peak).max(1e-4) / (independent * -curvature)).sqrt();
    Some(TorsionEstimate {
        torsion_deg: -(shift as f64 + offset) * BIN_DEG,
        sigma_deg: (sigma_bins * BIN_DEG).hypot(UNMODELLED_DEG),
        peak,
    })
}

/// Per-angle weights for the reference's angles: 0 where the two signatures, aligned at
/// `shift`, differ far more than elsewhere.
fn disagreement_mask(reference: &Signature, current: &Signature, shift: i64) -> Vec<f32> {
    let (mut error, mut count) = ([0f32; ANGLES], [0f32; ANGLES]);
    let s = wrap(shift);
    for ring in 0..RINGS {
        let base = ring * ANGLES;
        // ref[m] against cur[m + shift], in the two contiguous runs of the wrap.
        for (from, to, j0) in [(0, ANGLES - s, s), (ANGLES - s, ANGLES, 0)] {
            let r = base + from..base + to;
            let c = base + j0..base + j0 + (to - from);
            let (rv, rw) = (&reference.values[r.clone()], &reference.weights[r]);
            let (cv, cw) = (&current.values[c.clone()], &current.weights[c]);
            let out = error[from..to].iter_mut().zip(&mut count[from..to]);
            for ((((e, n), rv), rw), (cv, cw)) in out.zip(rv).zip(rw).zip(cv.iter().zip(cw)) {
                let w = rw * cw;
                let d = rv - cv;
                *e += w * d * d;
                *n += w;
            }
        }
    }
    // The rms per angle, with four more on each side for the smoothing's wrap.
    const SMOOTH: usize = 4;
    let mut rms = [0f32; ANGLES + 2 * SMOOTH];
    for (k, v) in rms.iter_mut().enumerate() {
        let m = (k + ANGLES - SMOOTH) % ANGLES;
        *v = if count[m] > 0.0 {
            (error[m] / count[m]).sqrt()
        } else {
            f32::NAN
        };
    }
    // Smooth over ±4 bins: a lid hides a sector, not single angles.
    let smooth: Vec<f32> = rms
        .windows(2 * SMOOTH + 1)
        .map(|window| {
            let (mut s, mut n) = (0.0, 0.0);
            for &v in window {
                if v.is_finite() {
                    s += v;
                    n += 1.0;
                }
            }
            if n > 0.0 { s / n } else { f32::NAN }
        })
        .collect();
    let mut finite: Vec<f32> = smooth.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return vec![1.0; ANGLES];
    }
    let middle = finite.len() / 2;
    let median = *finite.select_nth_unstable_by(middle, f32::total_cmp).1;
    let mad = {
        let mut dev: Vec<f32> = finite.iter().map(|v| (v - median).abs()).collect();
        *dev.select_nth_unstable_by(middle, f32::total_cmp).1
    };
    let limit = median + 4.0 * 1.4826 * mad.max(0.02);
    smooth
        .iter()
        .map(|v| {
            if v.is_finite() && *v > limit {
                0.0
            } else {
                1.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vector_sums_equal_the_scalar_ones_to_the_bit() {
        let data: Vec<Vec<f32>> = (0..6)
            .map(|k| {
                (0..720)
                    .map(|i| ((i * 37 + k * 11) % 97) as f32 / 9.7 - 5.0)
                    .collect()
            })
            .collect();
        let v = [0, 1, 2, 3, 4, 5].map(|k| &data[k][..]);
        assert_eq!(lane_sums(v), scalar_lane_sums(v));
    }

    /// A textured signature turned by `bins` samples (a torsion of bins x 0.5°): smoothed
    /// pseudo-random values, as an iris's texture, correlated over a few samples.
    fn textured(bins: usize) -> Signature {
        let n = RINGS * ANGLES;
        let noise = |i: usize| {
            let mut x = (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x5bd1_e995;
            x ^= x >> 29;
            x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
            x ^= x >> 32;
            (x % 2001) as f32 / 1000.0 - 1.0
        };
        let mut values = vec![0f32; n];
        for ring in 0..RINGS {
            for m in 0..ANGLES {
                let at = |k: usize| noise(ring * ANGLES + (m + bins + k) % ANGLES);
                values[ring * ANGLES + m] = (at(0) + 2.0 * at(1) + at(2)) / 4.0;
            }
        }
        let squares = values.iter().map(|v| v * v).collect();
        Signature {
            values,
            weights: vec![1.0; n],
            squares,
        }
    }

    #[test]
    fn a_turn_beyond_the_tracking_window_is_found_again() {
        let reference = textured(0);
        // 10° from the previous value: outside the ±3° that tracking searches.
        let current = textured(20);
        let steady = measure(&reference, &reference, None).unwrap();
        let found = measure(&reference, &current, Some(&steady)).unwrap();
        assert!((found.torsion_deg - 10.0).abs() < 0.05, "{found:?}");
        let near = measure(&reference, &textured(2), Some(&steady)).unwrap();
        assert!((near.torsion_deg - 1.0).abs() < 0.05, "{near:?}");
    }

    #[test]
    fn hidden_rays_form_sectors_across_zero() {
        let spacing = std::f64::consts::TAU / 100.0;
        let angles: Vec<f64> = [98, 99, 0, 1, 2, 50, 51, 52, 53, 70]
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
        // The single ray at 70 is no lid.
        assert!(
            sectors
                .iter()
                .all(|(c, _)| angle_between(*c, 70.0 * spacing) > 0.1)
        );
    }
}
