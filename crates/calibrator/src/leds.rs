//! `eyegate calibrate leds`: the thesis's mirror method, done as a reflection. A flat mirror
//! shows both cameras the virtual rig: the virtual corners of a small board of known pose on
//! a camera housing give the mirror plane, and the LED's virtual image reflected in that plane
//! is the real LED.

use std::path::Path;

use nalgebra::{Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use calibration::Cameras;

use crate::CalibrateError;
use crate::board::BoardSpec;
use crate::geometry::triangulate;
use crate::image::Gray;

/// Where the housing board is: x_world = rotation · x_board + origin_mm (board z = 0).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardPose {
    pub rotation: [[f64; 3]; 3],
    pub origin_mm: [f64; 3],
}

impl BoardPose {
    fn world(&self, p: [f64; 3]) -> Point3<f64> {
        let r = self.rotation;
        let t = self.origin_mm;
        Point3::from([0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i]))
    }
}

/// A mirror fit worse than this means a wrong board, pose or calibration, not noise (the
/// rig's fits leave about 0.01 mm).
pub const MAX_MIRROR_FIT_MM: f64 = 0.1;

/// One mirror pose: the image pair that shows an LED and the housing board.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MirrorViewSpec {
    /// The LED's name in the calibration file.
    pub led: String,
    /// The image's file name in the left and the right folder.
    pub image: String,
    pub board: BoardSpec,
    pub board_pose: BoardPose,
}

/// The mirror scene file: the mechanical facts the images cannot tell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MirrorScene {
    #[serde(rename = "view")]
    pub views: Vec<MirrorViewSpec>,
}

impl MirrorScene {
    pub fn load(path: &Path) -> Result<MirrorScene, CalibrateError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| CalibrateError::Input(format!("{file}: cannot read: {e}")))?;
        let scene: MirrorScene = toml::from_str(&text).map_err(|e| {
            let (line, message) = calibration::toml_error_at(&text, &e);
            CalibrateError::Input(format!("{file}:{line}: {message}"))
        })?;
        if scene.views.is_empty() {
            return Err(CalibrateError::Input(format!(
                "{file}: no [[view]] entries"
            )));
        }
        Ok(scene)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

/// The measurements of one mirror view: corners and the LED's spot in both images.
#[derive(Clone, Debug)]
pub struct MirrorMeasurement {
    pub spec: MirrorViewSpec,
    pub corners: [Vec<[f64; 2]>; 2],
    pub led_px: [[f64; 2]; 2],
}

/// A flat mirror: the points x with normal · x = offset_mm.
#[derive(Clone, Copy, Debug)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset_mm: f64,
}

impl Plane {
    pub fn reflect(&self, x: &Point3<f64>) -> Point3<f64> {
        x - self.normal * (2.0 * (self.normal.dot(&x.coords) - self.offset_mm))
    }
}

#[derive(Clone, Debug)]
pub struct LedResult {
    pub led: String,
    pub position_mm: [f64; 3],
    /// One standard deviation per axis, from the pixel noise (Monte Carlo).
    pub sigma_mm: [f64; 3],
    pub mirror: Plane,
    /// RMS distance of held-out virtual corners from their predicted reflection (mm).
    pub held_out_rms_mm: f64,
    /// RMS distance of the fitted corners from the reflection (mm).
    pub fit_rms_mm: f64,
    /// The pixel noise the uncertainty assumes (from the corners' reprojection), px.
    pub pixel_sigma_px: f64,
}

/// The LED's spot: the largest region of pixels near the brightest, its centroid weighted by
/// brightness above the surroundings.
pub fn find_led(image: &Gray) -> Option<[f64; 2]> {
    let max = *image.pixels.iter().max()?;
    // A lit LED outshines any diffuse surface in the scene (white paper included): its peak
    // stands well above the image's brightest percent.
    let mut histogram = [0usize; 256];
    for &p in &image.pixels {
        histogram[usize::from(p)] += 1;
    }
    let mut above = 0;
    let mut p99 = 255u8;
    for v in (0..256).rev() {
        above += histogram[v];
        if above * 100 >= image.pixels.len() {
            p99 = v as u8;
            break;
        }
    }
    if f64::from(max) < 1.25 * f64::from(p99).max(40.0) {
        return None;
    }
    let threshold = (f64::from(max) * 0.9) as u8;
    let (w, h) = (image.width, image.height);
    let mut label = vec![0u32; w * h];
    let mut best: Option<(usize, [usize; 4])> = None;
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..w * h {
        if image.pixels[start] < threshold || label[start] != 0 {
            continue;
        }
        next += 1;
        label[start] = next;
        stack.push(start);
        let (mut count, mut bbox) = (0usize, [w, h, 0usize, 0usize]);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            count += 1;
            bbox = [
                bbox[0].min(x),
                bbox[1].min(y),
                bbox[2].max(x),
                bbox[3].max(y),
            ];
            let mut visit = |j: usize| {
                if image.pixels[j] >= threshold && label[j] == 0 {
                    label[j] = next;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, bbox));
        }
    }
    let (count, bbox) = best?;
    // A round spot fills about π/4 of its box; a streak or a lit edge does not.
    let box_area = (bbox[2] - bbox[0] + 1) * (bbox[3] - bbox[1] + 1);
    if count < 4 || (count as f64) < 0.5 * box_area as f64 || count * 50 > w * h {
        return None;
    }
    // A window around the spot with its blurred rim; the background is the window's border.
    let pad = 4;
    let x0 = bbox[0].saturating_sub(pad);
    let y0 = bbox[1].saturating_sub(pad);
    let x1 = (bbox[2] + pad).min(w - 1);
    let y1 = (bbox[3] + pad).min(h - 1);
    let mut border: Vec<u8> = Vec::new();
    for x in x0..=x1 {
        border.push(image.pixels[y0 * w + x]);
        border.push(image.pixels[y1 * w + x]);
    }
    for y in y0..=y1 {
        border.push(image.pixels[y * w + x0]);
        border.push(image.pixels[y * w + x1]);
    }
    border.sort_unstable();
    let background = f64::from(border[border.len() / 2]);
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let v = (f64::from(image.pixels[y * w + x]) - background).max(0.0);
            sw += v;
            sx += v * x as f64;
            sy += v * y as f64;
        }
    }
    (sw > 0.0).then(|| [sx / sw, sy / sw])
}

/// Least-squares mirror from real points and their virtual images: the reflection that
/// carries each real point closest to its image. Starts from the mean direction and midpoint,
/// then Gauss-Newton on (two tilts, offset).
pub fn fit_plane(real: &[Point3<f64>], virt: &[Point3<f64>]) -> Option<Plane> {
    if real.len() < 3 || real.len() != virt.len() {
        return None;
    }
    let sum: Vector3<f64> = real.iter().zip(virt).map(|(r, v)| r - v).sum();
    let mut normal = sum.try_normalize(1e-12)?;
    let mut offset = real
        .iter()
        .zip(virt)
        .map(|(r, v)| normal.dot(&((r.coords + v.coords) / 2.0)))
        .sum::<f64>()
        / real.len() as f64;
    let residuals = |n: &Vector3<f64>, d: f64| -> Vec<f64> {
        let plane = Plane {
            normal: *n,
            offset_mm: d,
        };
        real.iter()
            .zip(virt)
            .flat_map(|(r, v)| {
                let e = plane.reflect(r) - v;
                [e.x, e.y, e.z]
            })
            .collect()
    };
    for _ in 0..10 {
        // Tilts about two axes perpendicular to the current normal.
        let a = normal
            .cross(&Vector3::x())
            .try_normalize(1e-6)
            .unwrap_or_else(|| normal.cross(&Vector3::y()).normalize());
        let b = normal.cross(&a);
        let params = |p: [f64; 3]| ((normal + a * p[0] + b * p[1]).normalize(), offset + p[2]);
        let r0 = residuals(&normal, offset);
        let h = [1e-7, 1e-7, 1e-5];
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        let cols: Vec<Vec<f64>> = (0..3)
            .map(|k| {
                let mut p = [0.0; 3];
                p[k] = h[k];
                let (n, d) = params(p);
                residuals(&n, d)
                    .iter()
                    .zip(&r0)
                    .map(|(x, y)| (x - y) / h[k])
                    .collect()
            })
            .collect();
        for i in 0..3 {
            for j in 0..3 {
                jtj[(i, j)] = cols[i].iter().zip(&cols[j]).map(|(x, y)| x * y).sum();
            }
            jtr[i] = cols[i].iter().zip(&r0).map(|(x, y)| x * y).sum();
        }
        let step = jtj.try_inverse()? * -jtr;
        let (n, d) = params([step[0], step[1], step[2]]);
        normal = n;
        offset = d;
        if step.norm() < 1e-12 {
            break;
        }
    }
    Some(Plane {
        normal,
        offset_mm: offset,
    })
}

fn rms(errors: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0.0);
    for e in errors {
        s += e * e;
        n += 1.0;
    }
    if n > 0.0 { (s / n).sqrt() } else { f64::NAN }
}

fn triangulate_all(
    cameras: &Cameras,
    left: &[[f64; 2]],
    right: &[[f64; 2]],
) -> Result<Vec<Point3<f64>>, CalibrateError> {
    left.iter()
        .zip(right)
        .map(|(l, r)| {
            triangulate(cameras, *l, *r).map(|(p, _)| p).ok_or_else(|| {
                CalibrateError::Failed(
                    "a corner's rays are parallel: is the calibration right?".into(),
                )
            })
        })
        .collect()
}

/// The LED reflected, the mirror, and the housing board's real and virtual corners.
type Solved = (Point3<f64>, Plane, Vec<Point3<f64>>, Vec<Point3<f64>>);

/// The virtual rig's points and the LED reflected, for one set of measurements.
fn solve_view(
    cameras: &Cameras,
    spec: &MirrorViewSpec,
    corners: &[Vec<[f64; 2]>; 2],
    led_px: &[[f64; 2]; 2],
) -> Result<Solved, CalibrateError> {
    let virt = triangulate_all(cameras, &corners[0], &corners[1])?;
    let real: Vec<Point3<f64>> = (0..spec.board.count())
        .map(|k| spec.board_pose.world(spec.board.object_point(k)))
        .collect();
    let plane = fit_plane(&real, &virt).ok_or_else(|| {
        CalibrateError::Failed(format!("{}: the mirror plane cannot be fitted", spec.image))
    })?;
    let (virtual_led, _) = triangulate(cameras, led_px[0], led_px[1]).ok_or_else(|| {
        CalibrateError::Failed(format!("{}: the LED's rays are parallel", spec.image))
    })?;
    Ok((plane.reflect(&virtual_led), plane, real, virt))
}

/// The LED position of one mirror view, its uncertainty and the mirror's validation.
pub fn locate(
    cameras: &Cameras,
    m: &MirrorMeasurement,
    trials: usize,
) -> Result<LedResult, CalibrateError> {
    let (led, plane, real, virt) = solve_view(cameras, &m.spec, &m.corners, &m.led_px)?;
    let fit_rms_mm = rms(real
        .iter()
        .zip(&virt)
        .map(|(r, v)| (plane.reflect(r) - v).norm()));
    if !(fit_rms_mm <= MAX_MIRROR_FIT_MM) {
        return Err(CalibrateError::Failed(format!(
            "{}: no flat mirror carries the housing board onto what the cameras saw ({fit_rms_mm:.3} \
             mm RMS, limit {MAX_MIRROR_FIT_MM} mm): is the board found really the housing board, \
             its pose in the scene file right, and the camera calibration the rig's?",
            m.spec.image
        )));
    }
    // Held out: fit on every other corner, predict the rest.
    let (even, odd): (Vec<usize>, Vec<usize>) = (0..real.len()).partition(|k| k % 2 == 0);
    let pick = |ix: &[usize], v: &[Point3<f64>]| ix.iter().map(|&k| v[k]).collect::<Vec<_>>();
    let half = fit_plane(&pick(&even, &real), &pick(&even, &virt)).ok_or_else(|| {
        CalibrateError::Failed(format!(
            "{}: too few corners to hold some out",
            m.spec.image
        ))
    })?;
    let held_out_rms_mm = rms(odd
        .iter()
        .map(|&k| (half.reflect(&real[k]) - virt[k]).norm()));

    // Pixel noise from the corners' reprojection through the triangulated points.
    let mut residuals = Vec::new();
    for (k, p) in virt.iter().enumerate() {
        for (camera, cal) in [&cameras.left, &cameras.right].iter().enumerate() {
            if let Some(px) = cal.project_world([p.x, p.y, p.z]) {
                let seen = m.corners[camera][k];
                residuals.push((px[0] - seen[0]).hypot(px[1] - seen[1]));
            }
        }
    }
    // Per coordinate; the two rays' closest point halves the disagreement, so scale back up.
    let pixel_sigma_px = (rms(residuals.into_iter()) * std::f64::consts::SQRT_2).max(0.01);

    let mut rng = crate::noise::Normal::new(0x1ED5 ^ m.spec.image.len() as u64);
    let mut samples = Vec::with_capacity(trials);
    for _ in 0..trials {
        let mut jitter = |p: &[f64; 2]| {
            [
                p[0] + pixel_sigma_px * rng.next(),
                p[1] + pixel_sigma_px * rng.next(),
            ]
        };
        let corners = [
            m.corners[0].iter().map(&mut jitter).collect::<Vec<_>>(),
            m.corners[1].iter().map(&mut jitter).collect::<Vec<_>>(),
        ];
        let led_px = [jitter(&m.led_px[0]), jitter(&m.led_px[1])];
        if let Ok((p, ..)) = solve_view(cameras, &m.spec, &corners, &led_px) {
            samples.push(p);
        }
    }
    let n = samples.len().max(1) as f64;
    let mean: Vector3<f64> = samples.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let sigma_mm = [0, 1, 2].map(|i| {
        (samples
            .iter()
            .map(|p| (p[i] - mean[i]).powi(2))
            .sum::<f64>()
            / (n - 1.0).max(1.0))
        .sqrt()
    });
    Ok(LedResult {
        led: m.spec.led.clone(),
        position_mm: [led.x, led.y, led.z],
        sigma_mm,
        mirror: plane,
        held_out_rms_mm,
        fit_rms_mm,
        pixel_sigma_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fitted_mirror_is_the_one_that_made_the_images() {
        let normal = Vector3::new(0.1, -0.2, 1.0).normalize();
        let mirror = Plane {
            normal,
            offset_mm: 400.0,
        };
        let real: Vec<Point3<f64>> = (0..12)
            .map(|k| {
                Point3::new(
                    -5.0 + (k % 4) as f64 * 2.0,
                    10.0 + (k / 4) as f64 * 2.0,
                    2.0,
                )
            })
            .collect();
        let virt: Vec<Point3<f64>> = real.iter().map(|p| mirror.reflect(p)).collect();
        let fitted = fit_plane(&real, &virt).unwrap_or_else(|| panic!("no plane"));
        // (n, d) and (-n, -d) are the same plane.
        let sign = fitted.normal.dot(&normal).signum();
        assert!(
            (fitted.normal * sign - normal).norm() < 1e-9,
            "{:?}",
            fitted.normal
        );
        assert!(
            (fitted.offset_mm * sign - 400.0).abs() < 1e-9,
            "{}",
            fitted.offset_mm
        );
        // Reflecting a virtual LED gives back the real one.
        let led = Point3::new(-5.7, 28.4, 0.0);
        assert!((fitted.reflect(&mirror.reflect(&led)) - led).norm() < 1e-9);
    }

    #[test]
    fn the_led_spot_is_found_at_its_centre_and_paper_is_not_an_led() {
        let (w, h) = (200, 150);
        let mut pixels = vec![30u8; w * h];
        // A bright disc of radius 6 at (120.3, 70.6) and a large white (not saturated) square.
        for y in 0..h {
            for x in 0..w {
                let r = ((x as f64 - 120.3).powi(2) + (y as f64 - 70.6).powi(2)).sqrt();
                if r < 6.0 {
                    pixels[y * w + x] = 255;
                }
                if (10..60).contains(&x) && (10..60).contains(&y) {
                    pixels[y * w + x] = 180;
                }
            }
        }
        let image = Gray {
            width: w,
            height: h,
            pixels: pixels.clone(),
        };
        let spot = find_led(&image).unwrap_or_else(|| panic!("no spot"));
        assert!(
            (spot[0] - 120.3).abs() < 0.2 && (spot[1] - 70.6).abs() < 0.2,
            "{spot:?}"
        );
        // Without the LED the white square alone is no LED.
        let paper = Gray {
            width: w,
            height: h,
            pixels: pixels
                .iter()
                .map(|&p| if p == 255 { 30 } else { p })
                .collect(),
        };
        assert_eq!(find_led(&paper), None);
    }
}
