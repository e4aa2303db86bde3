//! Which LED made which glint. From the calibration the detector predicts where each LED's
//! reflection falls on a cornea at the cameras' convergence point; the detected spots are
//! matched to that pattern (relative positions, which do not depend on where the eye
//! looks), so LED indices agree between the two cameras by construction.

use calibration::Calibration;

const CORNEA_RADIUS_MM: f64 = 7.8;
const PUPIL_TO_CORNEA_CENTRE_MM: f64 = 4.2;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    a.map(|v| v * s)
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn unit(a: V3) -> V3 {
    scale(a, 1.0 / dot(a, a).sqrt())
}

/// The predicted glint pattern of one camera.
#[derive(Clone, Debug)]
pub struct LedPattern {
    /// Predicted glint offsets from the predicted pupil centre, px, per LED.
    pub offsets: Vec<[f64; 2]>,
}

impl LedPattern {
    pub fn from_calibration(calibration: &Calibration, camera: usize) -> Option<LedPattern> {
        let cams = [&calibration.cameras.left, &calibration.cameras.right];
        let this = cams[camera.min(1)];
        // Where the rig expects the eye; 400 mm ahead for parallel axes.
        let eye = calibration
            .axes_meet_mm(camera)
            .filter(|e| dot(sub(*e, this.centre_mm()), sub(*e, this.centre_mm())) > 2500.0)
            .unwrap_or_else(|| {
                let k = this.camera_matrix;
                add(
                    this.centre_mm(),
                    scale(this.ray_world([k[0][2], k[1][2]]), 400.0),
                )
            });
        let o = this.centre_mm();
        let (radius, k) = calibration
            .eye
            .map_or((CORNEA_RADIUS_MM, PUPIL_TO_CORNEA_CENTRE_MM), |e| {
                (e.cornea_radius_mm, e.pupil_to_cornea_centre_mm)
            });
        let to_camera = unit(sub(o, eye));
        let pupil = this.project_world(add(eye, scale(to_camera, k)))?;
        let offsets = calibration
            .leds
            .iter()
            .map(|led| {
                let to_led = unit(sub(led.position_mm, eye));
                let normal = unit(add(to_camera, to_led));
                let glint = this.project_world(add(eye, scale(normal, radius)))?;
                Some([glint[0] - pupil[0], glint[1] - pupil[1]])
            })
            .collect::<Option<Vec<_>>>()?;
        Some(LedPattern { offsets })
    }

    /// LED index per spot. Two or more spots are matched by their positions relative to
    /// each other; a single spot by its offset from the pupil centre.
    pub fn assign(&self, spots: &[[f64; 2]], pupil: [f64; 2]) -> Vec<u8> {
        let n = self.offsets.len();
        if spots.is_empty() || n == 0 {
            return Vec::new();
        }
        if spots.len() == 1 {
            let d = [spots[0][0] - pupil[0], spots[0][1] - pupil[1]];
            let best = (0..n)
                .min_by(|&a, &b| {
                    let e = |i: usize| (d[0] - self.offsets[i][0]).hypot(d[1] - self.offsets[i][1]);
                    e(a).total_cmp(&e(b))
                })
                .unwrap_or(0);
            return vec![best as u8];
        }
        // Smallest total mismatch over the injective assignments of spots to LEDs,
        // comparing positions relative to their means.
        let mean = |points: &[[f64; 2]]| {
            let k = points.len() as f64;
            [
                points.iter().map(|p| p[0]).sum::<f64>() / k,
                points.iter().map(|p| p[1]).sum::<f64>() / k,
            ]
        };
        let mut best: Option<(f64, Vec<u8>)> = None;
        let mut chosen = Vec::with_capacity(spots.len());
        permutations(n, spots.len(), &mut chosen, &mut |leds: &[usize]| {
            let predicted: Vec<[f64; 2]> = leds.iter().map(|&i| self.offsets[i]).collect();
            let (ms, mp) = (mean(spots), mean(&predicted));
            let cost: f64 = spots
                .iter()
                .zip(&predicted)
                .map(|(s, p)| {
                    ((s[0] - ms[0]) - (p[0] - mp[0])).hypot((s[1] - ms[1]) - (p[1] - mp[1]))
                })
                .sum();
            if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((cost, leds.iter().map(|&i| i as u8).collect()));
            }
        });
        best.map(|(_, leds)| leds).unwrap_or_default()
    }

    /// Predicted distance between the first two LEDs' glints, px.
    pub fn spacing(&self) -> f64 {
        match self.offsets.as_slice() {
            [a, b, ..] => (a[0] - b[0]).hypot(a[1] - b[1]),
            _ => 0.0,
        }
    }
}

fn permutations(n: usize, k: usize, chosen: &mut Vec<usize>, visit: &mut dyn FnMut(&[usize])) {
    if chosen.len() == k {
        visit(chosen);
        return;
    }
    for i in 0..n {
        if !chosen.contains(&i) {
            chosen.push(i);
            permutations(n, k, chosen, visit);
            chosen.pop();
        }
    }
}
