//! The per-camera detector: tracking or full-frame search for the pupil, then glints and
//! torsion, with the reason whenever something is not reported.

use calibration::{Calibration, CameraCalibration};
use messages::{Ellipse, Glint, Missing, MissingReason, Pupil, TorsionSample};

use crate::boundary;
use crate::coarse::{Blob, Coarse, PupilLimits};
use crate::fit::{self, EllipseFit};
use crate::glints::GlintFinder;
use crate::image::{Image, Window};
use crate::leds::LedPattern;
use crate::torsion::{self, Annulus, Signature};

/// Rays cast across the pupil boundary.
const RAYS: usize = 128;
/// A pupil needs this fraction of its boundary seen; less is reported as occluded.
const MIN_VISIBLE: f64 = 0.3;
/// Frames with a steady, fully visible pupil before the torsion reference is taken.
const STABLE_FRAMES: u32 = 8;
/// Frames a whole pupil's shape stays a prior for partly hidden ones (a blink is ~70).
const PRIOR_FRAMES: u32 = 150;
/// A lost pupil is "eye closed" for this many frames, then just "no pupil".
const CLOSED_MEMORY_FRAMES: u32 = 200;

#[derive(Clone, Debug)]
pub struct Settings {
    pub pupil: PupilLimits,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            // The thesis's 40–95 px, with room for small and dilated pupils.
            pupil: PupilLimits {
                min_radius_px: 20.0,
                max_radius_px: 130.0,
            },
        }
    }
}

/// How the pupil was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// In a window around the last pupil.
    Tracking,
    /// Over the whole frame.
    Search,
}

/// One frame's result; positions in full-sensor pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub pupil: Missing<Pupil>,
    pub glints: Vec<Glint>,
    pub glints_missing: Option<MissingReason>,
    pub torsion: Missing<TorsionSample>,
    pub mode: Mode,
}

impl Detection {
    /// The message of this detection for offline use (tools and tests that feed a solver
    /// without the graph): no timing and no calibration id, only the frame id.
    pub fn offline_features(
        &self,
        camera: messages::CameraId,
        frame_id: u64,
    ) -> messages::Features {
        messages::Features {
            camera,
            stamp: messages::FrameStamp {
                frame_id,
                ..messages::FrameStamp::default()
            },
            produced_ns: 0,
            processing_ns: 0,
            calibration_id: Default::default(),
            pupil: self.pupil.clone(),
            glints: self.glints.clone(),
            glints_missing: self.glints_missing,
            torsion: self.torsion.clone(),
            // Offline, the first frame's torsion reference is the only one.
            reference_epoch: 0,
        }
    }
}

/// What is known of a frame besides its pixels, for its features message.
#[derive(Clone, Copy, Debug)]
pub struct Origin {
    pub camera: messages::CameraId,
    pub stamp: messages::FrameStamp,
    pub calibration_id: messages::CalibrationId,
    /// The reference epoch the torsion is measured against.
    pub reference_epoch: u64,
}

/// The features message of one frame: its detection, or (`None`) a frame that was no image
/// of the size expected, every value then missing as a bad frame.
pub fn features(
    origin: &Origin,
    detection: Option<Detection>,
    produced_ns: i64,
    processing_ns: u32,
) -> messages::Features {
    let (pupil, glints, glints_missing, torsion) = match detection {
        Some(d) => (d.pupil, d.glints, d.glints_missing, d.torsion),
        None => {
            let bad = MissingReason::BadFrame;
            (
                Missing::Missing(bad),
                Vec::new(),
                Some(bad),
                Missing::Missing(bad),
            )
        }
    };
    messages::Features {
        camera: origin.camera,
        stamp: origin.stamp,
        produced_ns,
        processing_ns,
        calibration_id: origin.calibration_id,
        pupil,
        glints,
        glints_missing,
        torsion,
        reference_epoch: origin.reference_epoch,
    }
}

struct Track {
    ellipse: fit::EllipseParams,
    glints: Vec<([f64; 2], u8)>,
}

pub struct Detector {
    settings: Settings,
    lens: Option<CameraCalibration>,
    leds: Option<LedPattern>,
    coarse: Coarse,
    glint_finder: GlintFinder,
    last: Option<Track>,
    last_centre_near_edge: bool,
    frames_since_seen: u32,
    ever_seen: bool,
    stable_frames: u32,
    reference: Option<Signature>,
    reference_requested: bool,
    last_torsion: Option<torsion::TorsionEstimate>,
    frames: u64,
    scratch: Signature,
    /// Each LED's glint offset from the pupil centre when last all were seen: where a lone
    /// glint is expected for this subject and gaze, better than the calibration's guess.
    learned_offsets: Option<Vec<[f64; 2]>>,
    /// The pupil's shape when last seen whole, and the frames since.
    shape: Option<(fit::EllipseParams, u32)>,
}

impl Detector {
    /// A detector for camera `camera` (0 left, 1 right) of `calibration`; without a
    /// calibration, undistorted positions equal the measured ones and LEDs are numbered
    /// left to right in the image.
    pub fn new(settings: Settings, calibration: Option<&Calibration>, camera: usize) -> Detector {
        let lens = calibration.map(|c| {
            if camera == 0 {
                c.cameras.left.clone()
            } else {
                c.cameras.right.clone()
            }
        });
        Detector {
            settings,
            leds: calibration.and_then(|c| LedPattern::from_calibration(c, camera)),
            lens,
            coarse: Coarse::new(),
            glint_finder: GlintFinder::new(),
            last: None,
            last_centre_near_edge: false,
            frames_since_seen: 0,
            ever_seen: false,
            stable_frames: 0,
            reference: None,
            reference_requested: false,
            last_torsion: None,
            frames: 0,
            scratch: Signature::default(),
            shape: None,
            learned_offsets: None,
        }
    }

    /// The operator's "set reference": the next good frame becomes the torsion reference.
    pub fn set_reference(&mut self) {
        self.reference_requested = true;
    }

    /// Forgets where the pupil was: the next frame is searched whole (re-acquisition).
    pub fn lose_track(&mut self) {
        self.frames_since_seen = self.frames_since_seen.max(1);
    }

    pub fn has_reference(&self) -> bool {
        self.reference.is_some()
    }

    /// Detects in `image`, an area of interest whose top-left pixel is `offset` on the
    /// sensor.
    pub fn detect(&mut self, image: &Image, offset: [f64; 2]) -> Detection {
        self.frames += 1;
        let limits = self.settings.pupil;
        let mut mode = Mode::Search;
        let mut found = None;
        let mut occluded = false;
        if let Some(last) = self.last.as_ref().filter(|_| self.frames_since_seen == 0) {
            let reach = 2.2 * last.ellipse.semi_axes[0] + 16.0;
            let window = Window::around(image, last.ellipse.centre, reach);
            let blobs = self
                .coarse
                .find(image, window, limits, Some(last.ellipse.centre));
            if let Some(blob) = blobs.first().filter(|b| !b.touches_edge) {
                match self.pupil_from(image, blob) {
                    Ok(f) => {
                        found = Some(f);
                        mode = Mode::Tracking;
                    }
                    Err(hidden) => occluded |= hidden,
                }
            }
        }
        if found.is_none() {
            let blobs = self.coarse.find(image, Window::full(image), limits, None);
            for blob in blobs.iter().take(3) {
                match self.pupil_from(image, blob) {
                    Ok(f) => {
                        found = Some(f);
                        break;
                    }
                    Err(hidden) => occluded |= hidden,
                }
            }
        }
        let Some((fit, trace)) = found else {
            let reason = if occluded {
                MissingReason::Occluded
            } else if self.ever_seen && self.last_centre_near_edge {
                MissingReason::OutOfFrame
            } else if self.ever_seen && self.frames_since_seen < CLOSED_MEMORY_FRAMES {
                MissingReason::EyeClosed
            } else {
                MissingReason::NoPupil
            };
            self.frames_since_seen = self.frames_since_seen.saturating_add(1);
            self.stable_frames = 0;
            if let Some((_, age)) = &mut self.shape {
                *age = age.saturating_add(1);
            }
            return Detection {
                pupil: Missing::Missing(reason),
                glints: Vec::new(),
                glints_missing: Some(MissingReason::NoPupil),
                torsion: Missing::Missing(MissingReason::NoPupil),
                mode,
            };
        };
        let e = fit.ellipse;
        let visible = fit.inlier_count as f64 / RAYS as f64;
        self.shape = match self.shape {
            _ if visible > 0.8 => Some((e, 0)),
            Some((shape, age)) => Some((shape, age.saturating_add(1))),
            None => None,
        };
        let steady = self.last.as_ref().is_some_and(|l| {
            (l.ellipse.centre[0] - e.centre[0]).hypot(l.ellipse.centre[1] - e.centre[1]) < 1.0
        });
        self.stable_frames = if steady && visible > 0.9 {
            self.stable_frames + 1
        } else {
            0
        };
        let margin = 2.0 * e.semi_axes[0];
        self.last_centre_near_edge = e.centre[0] < margin
            || e.centre[1] < margin
            || e.centre[0] > image.width as f64 - margin
            || e.centre[1] > image.height as f64 - margin;
        self.frames_since_seen = 0;
        self.ever_seen = true;

        let (glints, glints_missing) = self.glints(image, &e, trace.iris_level, offset);
        let hidden: Vec<f64> = hidden_angles(&trace, &fit);
        let glint_px: Vec<[f64; 2]> = glints
            .iter()
            .map(|g| [g.centre_px[0] - offset[0], g.centre_px[1] - offset[1]])
            .collect();
        let torsion = self.torsion(image, &e, &glint_px, &hidden, &trace, visible);
        self.last = Some(Track {
            ellipse: e,
            glints: glints
                .iter()
                .map(|g| {
                    (
                        [g.centre_px[0] - offset[0], g.centre_px[1] - offset[1]],
                        g.led,
                    )
                })
                .collect(),
        });

        let centre = [e.centre[0] + offset[0], e.centre[1] + offset[1]];
        let boundary: Vec<[f32; 2]> = trace
            .points
            .iter()
            .zip(&fit.inliers)
            .filter(|(_, keep)| **keep)
            .map(|(p, _)| [(p[0] + offset[0]) as f32, (p[1] + offset[1]) as f32])
            .collect();
        let confidence = (visible * (-fit.sigma / 0.5).exp()).clamp(0.0, 1.0) as f32;
        let pupil = Pupil {
            ellipse: Ellipse {
                centre_px: centre,
                semi_axes_px: e.semi_axes,
                angle_deg: e.angle.to_degrees(),
            },
            centre_cov_px2: fit.centre_cov,
            undistorted_centre_px: self.undistort(centre),
            boundary_px: boundary,
            confidence,
        };
        Detection {
            pupil: Missing::Found(pupil),
            glints,
            glints_missing,
            torsion,
            mode,
        }
    }

    fn undistort(&self, pixel: [f64; 2]) -> [f64; 2] {
        self.lens
            .as_ref()
            .map_or(pixel, |lens| lens.undistort_pixel(pixel))
    }

    /// Boundary and fit for one candidate; `Err(true)` when it looks like a pupil mostly
    /// hidden (too little boundary), `Err(false)` when it is no pupil.
    fn pupil_from(
        &mut self,
        image: &Image,
        blob: &Blob,
    ) -> Result<(EllipseFit, boundary::BoundaryPoints), bool> {
        let trace = boundary::trace(image, blob, RAYS);
        let min_inliers = (MIN_VISIBLE * RAYS as f64).ceil() as usize;
        if trace.points.len() < min_inliers {
            return Err(trace.points.len() >= 8);
        }
        let seed = self.frames.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        // Only for a partly hidden pupil, and only a recent shape of a pupil where this one
        // is: not across a jump of the eye.
        let partial = trace.points.len() < (0.8 * RAYS as f64) as usize;
        let prior = self
            .shape
            .filter(|(e, age)| {
                partial
                    && *age <= PRIOR_FRAMES
                    && (e.centre[0] - blob.centre[0]).hypot(e.centre[1] - blob.centre[1])
                        < 0.8 * e.semi_axes[0]
            })
            .map(|(e, age)| fit::ShapePrior {
                semi_axes: e.semi_axes,
                angle: e.angle,
                sigma_axes_px: (0.1 + 0.05 * f64::from(age)).min(5.0),
                sigma_angle: (2.0 + 0.5 * f64::from(age)).min(30.0).to_radians(),
            });
        let fit =
            fit::robust_fit(&trace.points, &trace.normals, min_inliers, seed, prior).ok_or(true)?;
        let e = fit.ellipse;
        let limits = self.settings.pupil;
        let plausible = e.semi_axes[1] >= limits.min_radius_px * 0.5
            && e.semi_axes[0] <= limits.max_radius_px
            && e.semi_axes[1] / e.semi_axes[0] > 0.4
            && (e.centre[0] - blob.centre[0]).hypot(e.centre[1] - blob.centre[1])
                < blob.semi_axes[0];
        if !plausible {
            return Err(false);
        }
        Ok((fit, trace))
    }

    fn glints(
        &mut self,
        image: &Image,
        e: &fit::EllipseParams,
        iris_level: f32,
        offset: [f64; 2],
    ) -> (Vec<Glint>, Option<MissingReason>) {
        let reach = 3.0 * e.semi_axes[0];
        let mut spots =
            self.glint_finder
                .find(image, e.centre, reach, f64::from(iris_level), Some(e));
        let wanted = self.leds.as_ref().map_or(2, |p| p.offsets.len());
        // Spurious reflections: keep the spots that best fit the LED pattern's spacing.
        if spots.len() > wanted {
            if let (Some(pattern), 2) = (&self.leds, wanted) {
                let target = pattern.spacing();
                let mut best: Option<(f64, usize, usize)> = None;
                for i in 0..spots.len() {
                    for j in i + 1..spots.len() {
                        let d = (spots[i].centre[0] - spots[j].centre[0])
                            .hypot(spots[i].centre[1] - spots[j].centre[1]);
                        // The LEDs' reflections lie close to the pupil, a stray one anywhere.
                        let from_pupil = |s: &crate::glints::Spot| {
                            (s.centre[0] - e.centre[0]).hypot(s.centre[1] - e.centre[1])
                                / e.semi_axes[0]
                        };
                        let cost = (d / target).ln().abs()
                            + 0.5 * (from_pupil(&spots[i]) + from_pupil(&spots[j]));
                        if best.is_none_or(|(c, _, _)| cost < c) {
                            best = Some((cost, i, j));
                        }
                    }
                }
                if let Some((_, i, j)) = best {
                    spots = vec![spots[i], spots[j]];
                }
            }
            spots.truncate(wanted);
        }
        let centres: Vec<[f64; 2]> = spots.iter().map(|s| s.centre).collect();
        let leds = match &self.leds {
            Some(pattern) => self.identify(pattern, &centres, e.centre),
            None => {
                // Left to right in the image.
                let mut order: Vec<usize> = (0..centres.len()).collect();
                order.sort_by(|&a, &b| centres[a][0].total_cmp(&centres[b][0]));
                let mut leds = vec![0u8; centres.len()];
                for (rank, &i) in order.iter().enumerate() {
                    leds[i] = rank as u8;
                }
                leds
            }
        };
        let mut glints: Vec<Glint> = spots
            .iter()
            .zip(&leds)
            .map(|(s, &led)| {
                let centre = [s.centre[0] + offset[0], s.centre[1] + offset[1]];
                Glint {
                    led,
                    centre_px: centre,
                    undistorted_centre_px: self.undistort(centre),
                    centre_cov_px2: s.cov,
                    confidence: if s.sigma > 0.0 { 0.9 } else { 0.4 },
                }
            })
            .collect();
        glints.sort_by_key(|g| g.led);
        if glints.len() == wanted && wanted > 0 {
            let c = [e.centre[0] + offset[0], e.centre[1] + offset[1]];
            self.learned_offsets = Some(
                glints
                    .iter()
                    .map(|g| [g.centre_px[0] - c[0], g.centre_px[1] - c[1]])
                    .collect(),
            );
        }
        let missing = match glints.len() {
            0 => Some(MissingReason::NoGlints),
            n if n < wanted => Some(MissingReason::OneGlint),
            _ => None,
        };
        (glints, missing)
    }

    /// LED indices for the spots: from the last frame's glints when one spot is alone and
    /// close to where a known glint was, else from the calibration's pattern.
    fn identify(&self, pattern: &LedPattern, spots: &[[f64; 2]], pupil: [f64; 2]) -> Vec<u8> {
        if let ([spot], Some(last)) = (spots, &self.last) {
            // Glints move with the eye's translation, much less than the pupil with rotation.
            let nearest = last
                .glints
                .iter()
                .map(|(g, led)| ((g[0] - spot[0]).hypot(g[1] - spot[1]), *led))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((d, led)) = nearest
                && d < 0.25 * pattern.spacing().max(8.0)
            {
                return vec![led];
            }
        }
        match (&self.learned_offsets, spots) {
            (Some(offsets), [_]) => LedPattern {
                offsets: offsets.clone(),
            }
            .assign(spots, pupil),
            _ => pattern.assign(spots, pupil),
        }
    }

    fn torsion(
        &mut self,
        image: &Image,
        e: &fit::EllipseParams,
        glints: &[[f64; 2]],
        hidden: &[f64],
        trace: &boundary::BoundaryPoints,
        visible: f64,
    ) -> Missing<TorsionSample> {
        let annulus = Annulus {
            ellipse: e,
            glints,
            hidden_angles: hidden,
            ray_spacing: std::f64::consts::TAU / RAYS as f64,
            pupil_level: trace.pupil_level,
            iris_level: trace.iris_level,
        };
        let mut signature = std::mem::take(&mut self.scratch);
        signature.unwrap_into(image, &annulus);
        let result = self.torsion_of(&signature, visible);
        self.scratch = signature;
        result
    }

    fn torsion_of(&mut self, signature: &Signature, visible: f64) -> Missing<TorsionSample> {
        let good_for_reference = visible > 0.9 && signature.coverage() > 0.8;
        if good_for_reference
            && (self.reference_requested
                || (self.reference.is_none() && self.stable_frames >= STABLE_FRAMES))
        {
            self.reference = Some(signature.clone());
            self.reference_requested = false;
            self.last_torsion = None;
        }
        let Some(reference) = &self.reference else {
            return Missing::Missing(MissingReason::NoReference);
        };
        if signature.coverage() < 0.2 {
            return Missing::Missing(MissingReason::Occluded);
        }
        match torsion::measure(reference, signature, self.last_torsion.as_ref()) {
            Some(t) => {
                self.last_torsion = Some(t);
                Missing::Found(TorsionSample {
                    torsion_deg: t.torsion_deg,
                    sigma_deg: t.sigma_deg,
                    confidence: (t.peak as f32).clamp(0.0, 1.0),
                })
            }
            None => {
                self.last_torsion = None;
                Missing::Missing(MissingReason::LowContrast)
            }
        }
    }
}

/// Angles of the rays whose boundary was not seen (no edge, or rejected by the fit).
fn hidden_angles(trace: &boundary::BoundaryPoints, fit: &EllipseFit) -> Vec<f64> {
    let spacing = std::f64::consts::TAU / trace.rays as f64;
    let mut seen = vec![false; trace.rays];
    for (angle, keep) in trace.angles.iter().zip(&fit.inliers) {
        if *keep {
            let k = ((angle / spacing).round() as usize) % trace.rays;
            seen[k] = true;
        }
    }
    seen.iter()
        .enumerate()
        .filter(|(_, s)| !**s)
        .map(|(k, _)| k as f64 * spacing)
        .collect()
}
