//! The sensor: exposure and gain scale the irradiance, shot noise (Poisson, as a Gaussian of
//! the signal's variance) and read noise are added, then 8-bit quantisation with saturation.

use crate::noise::mix;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorSettings {
    /// Multiplies the rendered irradiance (exposure time x gain relative to nominal).
    pub gain: f64,
    /// Electrons per DN: shot-noise variance in DN² is signal / this.
    pub electrons_per_dn: f64,
    /// Read noise, DN (rms).
    pub read_noise_dn: f64,
    /// Relative irradiance at the image corners (1 = no vignetting).
    pub corner_vignetting: f64,
}

impl Default for SensorSettings {
    fn default() -> Self {
        SensorSettings {
            gain: 1.0,
            electrons_per_dn: 40.0,
            read_noise_dn: 2.0,
            corner_vignetting: 1.0,
        }
    }
}

impl SensorSettings {
    pub fn noiseless() -> SensorSettings {
        SensorSettings {
            electrons_per_dn: f64::INFINITY,
            read_noise_dn: 0.0,
            ..SensorSettings::default()
        }
    }
}

/// Noisy outputs per irradiance level: a pixel draws one of them at random, which is the
/// noise model's distribution quantised, at a table lookup per pixel.
const DRAWS: usize = 256;
const LEVELS: usize = 1024;

pub struct Sensor {
    settings: SensorSettings,
    /// LEVELS x DRAWS quantised outputs.
    outcomes: Vec<u8>,
    noisy: bool,
    vignette: Option<Vec<f32>>,
}

impl Sensor {
    pub fn new(settings: SensorSettings, width: usize, height: usize) -> Sensor {
        let noisy = settings.read_noise_dn > 0.0 || settings.electrons_per_dn.is_finite();
        let mut outcomes = Vec::with_capacity(LEVELS * DRAWS);
        for level in 0..LEVELS {
            let dn = level as f64;
            let sigma = (dn / settings.electrons_per_dn + settings.read_noise_dn.powi(2)).sqrt();
            for k in 0..DRAWS {
                // Stratified quantiles of the normal distribution: exact moments, no outliers
                // from a short table.
                let q = normal_quantile((k as f64 + 0.5) / DRAWS as f64);
                let v = if noisy { dn + sigma * q } else { dn };
                outcomes.push((v + 0.5).clamp(0.0, 255.0) as u8);
            }
        }
        let vignette = (settings.corner_vignetting < 1.0).then(|| {
            let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
            let corner = cx.hypot(cy);
            let mut v = Vec::with_capacity(width * height);
            for y in 0..height {
                for x in 0..width {
                    let r = (x as f64 - cx).hypot(y as f64 - cy) / corner;
                    v.push((1.0 - (1.0 - settings.corner_vignetting) * r * r) as f32);
                }
            }
            v
        });
        Sensor {
            settings,
            outcomes,
            noisy,
            vignette,
        }
    }

    pub fn settings(&self) -> &SensorSettings {
        &self.settings
    }

    /// Converts one row of irradiance (DN at nominal exposure) into pixels.
    /// `stream` seeds the noise: (seed, camera, frame) so every frame is reproducible.
    pub fn expose_row(&self, irradiance: &[f32], row_start: usize, stream: u64, out: &mut [u8]) {
        let gain = self.settings.gain as f32;
        let mut state = mix(stream ^ (row_start as u64).wrapping_mul(0x9E37_79B9)) | 1;
        for (i, (e, o)) in irradiance.iter().zip(out.iter_mut()).enumerate() {
            let mut v = e * gain;
            if let Some(vig) = &self.vignette {
                v *= vig[row_start + i];
            }
            // Sub-DN irradiance is kept by dithering between the two nearest levels.
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let level = v.max(0.0);
            let low = (level as usize).min(LEVELS - 2);
            let frac = level - low as f32;
            let pick = (state >> 56) as usize;
            let up = ((state >> 32) as u16 as f32) < frac * 65536.0;
            let row = if up { low + 1 } else { low };
            *o = if self.noisy {
                self.outcomes[row * DRAWS + pick]
            } else {
                (v + 0.5).clamp(0.0, 255.0) as u8
            };
        }
    }
}

/// Inverse of the standard normal CDF (Acklam's rational approximation, |error| < 1.2e-9).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383_577_518_672_69e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let low = 0.02425;
    if p < low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_modelled_variance() {
        let sensor = Sensor::new(SensorSettings::default(), 1280, 1);
        let row = vec![120.0f32; 1280];
        let mut out = vec![0u8; 1280];
        let (mut n, mut s, mut s2) = (0.0, 0.0, 0.0);
        for frame in 0..200u64 {
            sensor.expose_row(&row, 0, frame, &mut out);
            for v in &out {
                let v = f64::from(*v);
                n += 1.0;
                s += v;
                s2 += v * v;
            }
        }
        let mean = s / n;
        let var = s2 / n - mean * mean;
        // 120 / 40 + 2² = 7 DN², plus 1/12 from quantisation.
        assert!((mean - 120.0).abs() < 0.05, "{mean}");
        assert!((var - 7.08).abs() < 0.4, "{var}");
    }

    #[test]
    fn saturation_and_noiseless_quantisation() {
        let sensor = Sensor::new(SensorSettings::noiseless(), 4, 1);
        let mut out = [0u8; 4];
        sensor.expose_row(&[-3.0, 10.4, 254.6, 900.0], 0, 1, &mut out);
        assert_eq!(out, [0, 10, 255, 255]);
    }
}
