//! A procedural iris: radial fibres, crypts and a collarette, stored as a polar table in the
//! eye's frame so it turns exactly with torsion.

use crate::noise::{Rng, lattice};

const RADIAL: usize = 128;
const ANGULAR: usize = 1024;

pub struct Iris {
    /// Reflectance 0..1, RADIAL rows (pupil edge .. iris edge) by ANGULAR columns.
    table: Vec<f32>,
    inner_mm: f64,
    outer_mm: f64,
}

impl Iris {
    /// `inner_mm` is the smallest pupil radius the table must cover.
    pub fn new(seed: u64, inner_mm: f64, outer_mm: f64) -> Iris {
        let mut rng = Rng::new(seed);
        // Fibres: many angular sinusoids whose phase drifts slowly with radius.
        let fibres: Vec<(f64, f64, f64, f64)> = (0..48)
            .map(|_| {
                (
                    1.0 + (rng.uniform() * 90.0).floor(),
                    rng.uniform() * std::f64::consts::TAU,
                    0.5 + rng.uniform(),
                    rng.uniform() * 3.0,
                )
            })
            .collect();
        let crypts: Vec<(f64, f64, f64)> = (0..14)
            .map(|_| {
                (
                    0.25 + 0.6 * rng.uniform(),
                    rng.uniform() * std::f64::consts::TAU,
                    0.03 + 0.05 * rng.uniform(),
                )
            })
            .collect();
        let mut table = vec![0f32; RADIAL * ANGULAR];
        for i in 0..RADIAL {
            let u = i as f64 / (RADIAL - 1) as f64; // 0 at pupil edge, 1 at iris edge
            for j in 0..ANGULAR {
                let phi = j as f64 / ANGULAR as f64 * std::f64::consts::TAU;
                let mut v = 0.0;
                for (k, phase, amp, twist) in &fibres {
                    v += amp * (k * phi + phase + twist * u).sin();
                }
                v /= 48f64.sqrt() * 0.8;
                let mut r = 0.42 + 0.07 * v.tanh();
                // Collarette: a brighter ring about a third of the way out.
                r += 0.08 * (-((u - 0.32) / 0.05).powi(2)).exp();
                for (cu, cphi, size) in &crypts {
                    let dphi = ((phi - cphi + std::f64::consts::PI)
                        .rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI)
                        * (inner_mm + u * (outer_mm - inner_mm));
                    let du = (u - cu) * (outer_mm - inner_mm);
                    let d2 =
                        (dphi * dphi + du * du) / (size * size * (outer_mm - inner_mm).powi(2));
                    r -= 0.12 * (-d2).exp();
                }
                // Darker towards the limbus, with fine grain.
                r -= 0.10 * u.powi(3);
                r += 0.02 * lattice(seed ^ 0xA5, (i * ANGULAR + j) as i64);
                table[i * ANGULAR + j] = r.clamp(0.05, 0.95) as f32;
            }
        }
        Iris {
            table,
            inner_mm,
            outer_mm,
        }
    }

    /// Reflectance at radius `rho_mm` and angle `phi` (radians) in the eye frame.
    pub fn sample(&self, rho_mm: f64, phi: f64) -> f64 {
        let u = ((rho_mm - self.inner_mm) / (self.outer_mm - self.inner_mm)).clamp(0.0, 1.0)
            * (RADIAL - 1) as f64;
        let w = phi.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * ANGULAR as f64;
        let (i0, j0) = (u.floor() as usize, w.floor() as usize);
        let (fu, fw) = (u - i0 as f64, w - j0 as f64);
        let i1 = (i0 + 1).min(RADIAL - 1);
        let (j0, j1) = (j0 % ANGULAR, (j0 + 1) % ANGULAR);
        let t = |i: usize, j: usize| f64::from(self.table[i * ANGULAR + j]);
        let a = t(i0, j0) + (t(i0, j1) - t(i0, j0)) * fw;
        let b = t(i1, j0) + (t(i1, j1) - t(i1, j0)) * fw;
        a + (b - a) * fu
    }
}
