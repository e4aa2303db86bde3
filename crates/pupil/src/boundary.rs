//! Sub-pixel pupil boundary points along rays from a coarse centre.
//!
//! Each ray's profile is sampled every half pixel; the edge is located first at the
//! steepest rise, then exactly by the area of the dark part of the step between the pupil
//! level and the iris level just outside (an integral edge estimate: unbiased for a blurred
//! step whatever its sub-pixel phase, and it averages the noise over the window). Rays
//! that cross a glint, leave the image, or find no pupil-to-iris step are dropped.

use crate::coarse::Blob;
use crate::image::Image;

/// Half-pixel steps along each ray.
const STEP: f32 = 0.5;
/// Samples inside and outside the coarse edge that the area estimate integrates: the
/// window must hold the blurred step, and no more iris texture than needed.
const INSIDE: usize = 8;
const HALF_WINDOW: usize = 4;
/// Samples past the window where the iris level is read.
const OUTSIDE: usize = 4;

pub struct BoundaryPoints {
    /// Sub-pixel edge points, one per kept ray.
    pub points: Vec<[f64; 2]>,
    /// The ray angle of each point (radians).
    pub angles: Vec<f64>,
    /// The unit intensity gradient at each point: across a pupil edge it is the ellipse's
    /// normal, across a lid margin it is not.
    pub normals: Vec<[f64; 2]>,
    /// Rays cast.
    pub rays: usize,
    /// Pupil level, DN.
    pub pupil_level: f32,
    /// Median iris level just outside the edge, DN.
    pub iris_level: f32,
}

impl BoundaryPoints {
    /// Drops the points within `reach` rays of a ray that found no edge: where a lid
    /// margin meets the pupil, the step is a corner, not an edge.
    fn drop_arc_ends(&mut self, reach: usize) {
        let spacing = std::f64::consts::TAU / self.rays as f64;
        let mut found = vec![false; self.rays];
        let index = |angle: f64| ((angle / spacing).round() as usize) % self.rays;
        for &a in &self.angles {
            found[index(a)] = true;
        }
        let keep: Vec<bool> = self
            .angles
            .iter()
            .map(|&a| {
                let k = index(a);
                (1..=reach)
                    .all(|d| found[(k + d) % self.rays] && found[(k + self.rays - d) % self.rays])
            })
            .collect();
        let mut k = keep.iter();
        self.points.retain(|_| k.next() == Some(&true));
        let mut k = keep.iter();
        self.normals.retain(|_| k.next() == Some(&true));
        let mut k = keep.iter();
        self.angles.retain(|_| k.next() == Some(&true));
    }
}

/// Casts `rays` rays from the blob's centre across its expected edge.
pub fn trace(image: &Image, blob: &Blob, rays: usize) -> BoundaryPoints {
    let (cx, cy) = (blob.centre[0] as f32, blob.centre[1] as f32);
    let (a, b) = (blob.semi_axes[0] as f32, blob.semi_axes[1] as f32);
    let (sa, ca) = (blob.angle as f32).sin_cos();
    let mut out = BoundaryPoints {
        points: Vec::with_capacity(rays),
        angles: Vec::with_capacity(rays),
        normals: Vec::with_capacity(rays),
        rays,
        pupil_level: 0.0,
        iris_level: 0.0,
    };
    let ray = |k: usize| {
        let theta = k as f32 / rays as f32 * std::f32::consts::TAU;
        let (dy, dx) = theta.sin_cos();
        // Expected edge radius along this direction on the coarse ellipse.
        let (u, v) = (dx * ca + dy * sa, -dx * sa + dy * ca);
        let r_e = 1.0 / ((u / a).powi(2) + (v / b).powi(2)).sqrt();
        (theta, dx, dy, (0.6 * r_e).max(2.0), 1.35 * r_e + 6.0)
    };
    // The pupil level: the median of the inner ends of the rays (glints excluded by it).
    let mut inner = Vec::with_capacity(rays * 4);
    for k in 0..rays {
        let (_, dx, dy, r0, _) = ray(k);
        for i in 0..4 {
            let r = r0 + i as f32 * STEP;
            let (x, y) = (cx + r * dx, cy + r * dy);
            if image.contains(x, y) {
                inner.push(image.bilinear(x, y));
            }
        }
    }
    if inner.is_empty() {
        return out;
    }
    let middle = inner.len() / 2;
    let pupil = *inner.select_nth_unstable_by(middle, f32::total_cmp).1;
    out.pupil_level = pupil;
    let mut iris_levels = Vec::with_capacity(rays);
    let mut profile = Vec::with_capacity(256);
    let (mut xs, mut ys) = (Vec::with_capacity(256), Vec::with_capacity(256));
    for k in 0..rays {
        let (theta, dx, dy, r0, r1) = ray(k);
        profile.clear();
        let n = ((r1 - r0) / STEP) as usize;
        let at = |i: usize| {
            let r = r0 + i as f32 * STEP;
            (cx + r * dx, cy + r * dy)
        };
        // The samples lie on a segment and the image is convex: both ends inside, every
        // sample is, and the loop needs no test per sample.
        let (first, last) = (at(0), at(n.saturating_sub(1)));
        if n > 0 && image.contains(first.0, first.1) && image.contains(last.0, last.1) {
            xs.resize(n, 0.0);
            ys.resize(n, 0.0);
            // `at`, in a loop the compiler vectorises.
            for (i, (x, y)) in xs.iter_mut().zip(ys.iter_mut()).enumerate() {
                let r = r0 + i as f32 * STEP;
                (*x, *y) = (cx + r * dx, cy + r * dy);
            }
            profile.resize(n, 0.0);
            image.bilinear_many(&xs, &ys, &mut profile);
        } else {
            for i in 0..n {
                let (x, y) = at(i);
                if !image.contains(x, y) {
                    break;
                }
                profile.push(image.bilinear(x, y));
            }
        }
        let Some((edge, iris)) = edge_in(&profile, pupil) else {
            continue;
        };
        let r = r0 + edge * STEP;
        let (x, y) = (cx + r * dx, cy + r * dy);
        if !(image.contains(x - 1.5, y - 1.5) && image.contains(x + 1.5, y + 1.5)) {
            continue;
        }
        let gx = image.bilinear(x + 1.0, y) - image.bilinear(x - 1.0, y);
        let gy = image.bilinear(x, y + 1.0) - image.bilinear(x, y - 1.0);
        let g = gx.hypot(gy).max(1e-6);
        out.points.push([f64::from(x), f64::from(y)]);
        out.angles.push(f64::from(theta));
        out.normals.push([f64::from(gx / g), f64::from(gy / g)]);
        iris_levels.push(iris);
    }
    out.drop_arc_ends(2);
    if !iris_levels.is_empty() {
        let middle = iris_levels.len() / 2;
        out.iris_level = *iris_levels.select_nth_unstable_by(middle, f32::total_cmp).1;
    }
    out
}

/// The sub-sample position of the pupil-to-iris step in `profile`, and the iris level.
fn edge_in(profile: &[f32], pupil: f32) -> Option<(f32, f32)> {
    let n = profile.len();
    if n < INSIDE + HALF_WINDOW + OUTSIDE + 4 {
        return None;
    }
    // Steepest rise over one pixel (two samples), from the pupil side.
    let (mut best, mut at) = (0.0f32, 0usize);
    for i in INSIDE..n - HALF_WINDOW - OUTSIDE {
        let rise = profile[i + 1] - profile[i - 1];
        if rise > best {
            best = rise;
            at = i;
        }
    }
    if at == 0 {
        return None;
    }
    let lo = at - INSIDE;
    let hi = at + HALF_WINDOW;
    let iris = profile[hi..hi + OUTSIDE].iter().sum::<f32>() / OUTSIDE as f32;
    let contrast = iris - pupil;
    // No step (the lid or lashes), or a glint in the window.
    if !(contrast > 12.0) || best < 0.25 * contrast {
        return None;
    }
    let top = iris + 0.6 * contrast;
    if profile[lo..hi + OUTSIDE].iter().any(|&v| v > top) {
        return None;
    }
    // The inside of the window must be pupil.
    if profile[lo] > pupil + 0.25 * contrast {
        return None;
    }
    // Dark length: the area between the iris level and the profile, in samples.
    let mut dark = 0.0;
    for (k, &v) in profile[lo..=hi].iter().enumerate() {
        let w = if k == 0 || k == INSIDE + HALF_WINDOW {
            0.5
        } else {
            1.0
        };
        dark += w * (iris - v) / contrast;
    }
    Some((lo as f32 + dark, iris))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blurred_step_is_located_at_its_half_area_point() {
        // A step at sample 20.3 blurred over two samples.
        let profile: Vec<f32> = (0..40)
            .map(|i| {
                let t = ((i as f32 - 20.3) / 2.0 + 0.5).clamp(0.0, 1.0);
                10.0 + 80.0 * t
            })
            .collect();
        let (edge, iris) = edge_in(&profile, 10.0).unwrap();
        assert!((edge - 20.3).abs() < 1e-3, "{edge}");
        assert!((iris - 90.0).abs() < 1e-3);
    }

    #[test]
    fn no_step_no_edge() {
        assert!(edge_in(&[40.0; 40], 10.0).is_none());
    }
}
