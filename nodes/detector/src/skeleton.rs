//! The walking skeleton's detector: dark-pixel centroid for the pupil and bright-pixel
//! centroids for the glints. Honest about what it did not see; the detector issue replaces it.

use messages::{Ellipse, Glint, Missing, MissingReason, Pupil, TorsionSample};
use transport::FrameGeometry;

/// Pupil pixels are ~10 DN on the rig; the darkest iris crypts ~28.
const DARK: u8 = 25;
const BRIGHT: u8 = 250;
const COARSE_STEP: usize = 4;

pub struct Found {
    pub pupil: Missing<Pupil>,
    pub glints: Vec<Glint>,
    pub glints_missing: Option<MissingReason>,
    pub torsion: Missing<TorsionSample>,
}

impl Found {
    /// Moves every image position by `offset` (area-of-interest to full-sensor pixels).
    pub fn shift(&mut self, offset: [f64; 2]) {
        let add = |p: &mut [f64; 2]| {
            p[0] += offset[0];
            p[1] += offset[1];
        };
        if let Missing::Found(pupil) = &mut self.pupil {
            add(&mut pupil.ellipse.centre_px);
            add(&mut pupil.undistorted_centre_px);
        }
        for glint in &mut self.glints {
            add(&mut glint.centre_px);
            add(&mut glint.undistorted_centre_px);
        }
    }
}

pub struct Detector {
    width: usize,
    height: usize,
}

impl Detector {
    pub fn new(geometry: FrameGeometry) -> Detector {
        Detector {
            width: geometry.width_px as usize,
            height: geometry.height_px as usize,
        }
    }

    pub fn step(&mut self, pixels: &[u8]) -> Found {
        let missing = |reason| Found {
            pupil: Missing::Missing(reason),
            glints: Vec::new(),
            glints_missing: Some(MissingReason::NoGlints),
            torsion: Missing::Missing(MissingReason::NoReference),
        };
        if pixels.len() != self.width * self.height {
            return missing(MissingReason::BadFrame);
        }
        // Coarse: bounding box of dark pixels on a sparse grid.
        let (mut x0, mut y0, mut x1, mut y1, mut n) = (usize::MAX, usize::MAX, 0, 0, 0usize);
        for y in (0..self.height).step_by(COARSE_STEP) {
            let row = &pixels[y * self.width..(y + 1) * self.width];
            for x in (0..self.width).step_by(COARSE_STEP) {
                if row[x] < DARK {
                    x0 = x0.min(x);
                    x1 = x1.max(x);
                    y0 = y0.min(y);
                    y1 = y1.max(y);
                    n += 1;
                }
            }
        }
        if n < 20 {
            return missing(MissingReason::NoPupil);
        }
        // Fine: centroid of all dark pixels in the box, with a margin.
        let m = COARSE_STEP;
        let (x0, y0) = (x0.saturating_sub(m), y0.saturating_sub(m));
        let (x1, y1) = ((x1 + m).min(self.width - 1), (y1 + m).min(self.height - 1));
        let (mut sx, mut sy, mut count) = (0f64, 0f64, 0f64);
        for y in y0..=y1 {
            let row = &pixels[y * self.width..(y + 1) * self.width];
            for (x, &p) in row.iter().enumerate().take(x1 + 1).skip(x0) {
                if p < DARK {
                    sx += x as f64;
                    sy += y as f64;
                    count += 1.0;
                }
            }
        }
        let centre = [sx / count, sy / count];
        let radius = (count / std::f64::consts::PI).sqrt();
        let pupil = Pupil {
            ellipse: Ellipse {
                centre_px: centre,
                semi_axes_px: [radius, radius],
                angle_deg: 0.0,
            },
            centre_cov_px2: [0.01, 0.0, 0.01],
            undistorted_centre_px: centre,
            boundary_px: Vec::new(),
            confidence: 0.5,
        };
        let glints = self.glints(pixels, centre, radius);
        let glints_missing = match glints.len() {
            0 => Some(MissingReason::NoGlints),
            1 => Some(MissingReason::OneGlint),
            _ => None,
        };
        Found {
            pupil: Missing::Found(pupil),
            glints,
            glints_missing,
            torsion: Missing::Missing(MissingReason::NoReference),
        }
    }

    /// Saturated pixels within three pupil radii, split into a left and a right spot.
    fn glints(&self, pixels: &[u8], centre: [f64; 2], radius: f64) -> Vec<Glint> {
        let reach = 3.0 * radius;
        let x0 = (centre[0] - reach).max(0.0) as usize;
        let x1 = ((centre[0] + reach) as usize).min(self.width - 1);
        let y0 = (centre[1] - reach).max(0.0) as usize;
        let y1 = ((centre[1] + reach) as usize).min(self.height - 1);
        let mut sums = [[0f64; 3]; 2];
        for y in y0..=y1 {
            let row = &pixels[y * self.width..(y + 1) * self.width];
            for (x, &p) in row.iter().enumerate().take(x1 + 1).skip(x0) {
                if p >= BRIGHT {
                    let side = usize::from(x as f64 >= centre[0]);
                    sums[side][0] += x as f64;
                    sums[side][1] += y as f64;
                    sums[side][2] += 1.0;
                }
            }
        }
        sums.iter()
            .enumerate()
            .filter(|(_, s)| s[2] >= 3.0)
            .map(|(led, s)| {
                let c = [s[0] / s[2], s[1] / s[2]];
                Glint {
                    led: led as u8,
                    centre_px: c,
                    undistorted_centre_px: c,
                    centre_cov_px2: [0.05, 0.0, 0.05],
                    confidence: 0.5,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_with_pupil(cx: usize, cy: usize) -> Vec<u8> {
        let (w, h) = (1280usize, 1024usize);
        let mut pixels = vec![150u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cx as f64, y as f64 - cy as f64);
                if dx * dx + dy * dy <= 50.0 * 50.0 {
                    pixels[y * w + x] = 20;
                }
                for gx in [cx - 18, cx + 18] {
                    let (gx, gy) = (x as f64 - gx as f64, y as f64 - (cy + 30) as f64);
                    if gx * gx + gy * gy <= 9.0 {
                        pixels[y * w + x] = 255;
                    }
                }
            }
        }
        pixels
    }

    #[test]
    fn finds_the_pupil_and_both_glints() {
        let mut d = Detector::new(FrameGeometry::FULL);
        let found = d.step(&frame_with_pupil(600, 500));
        let pupil = found.pupil.found().unwrap();
        assert!((pupil.ellipse.centre_px[0] - 600.0).abs() < 1.0);
        assert!((pupil.ellipse.centre_px[1] - 500.0).abs() < 1.0);
        assert_eq!(found.glints.len(), 2);
        assert_eq!(found.glints_missing, None);
    }

    #[test]
    fn reports_no_pupil_instead_of_guessing() {
        let mut d = Detector::new(FrameGeometry::FULL);
        let found = d.step(&vec![150u8; 1280 * 1024]);
        assert_eq!(found.pupil, Missing::Missing(MissingReason::NoPupil));
        assert!(found.glints.is_empty());
    }
}
