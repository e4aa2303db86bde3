//! The watchdog's method (docs/design.md §2, §6): a second pair of eyes on the same frames, by a
//! method different from the detector's, so a detector bug cannot also blind it. It never
//! reads the detector's output.
//!
//! Per camera, a fixed eye crop halved in resolution; the upper lid margin
//! tracked on a vertical profile (its speed gives a blink's onset, the lid gap the aperture),
//! the eye's motion from normalised cross-correlation of the previous frame's eye patch
//! (coarse to fine, sub-cell peak) turned into an angular speed, and frame quality (focus,
//! exposure).

pub mod offline;

use calibration::Calibration;
use messages::{CalibrationId, CameraId, EyeState, FrameStamp, Motion, MotionFlags};

/// The eye's magnification in camera `index` (0 left, 1 right), in pixels per mm at the
/// point where the cameras' axes meet; `None` when they do not meet in front of it.
pub fn px_per_mm(calibration: &Calibration, index: usize) -> Option<f64> {
    let eye = calibration.axes_meet_mm(index)?;
    let c = if index == 0 {
        &calibration.cameras.left
    } else {
        &calibration.cameras.right
    };
    let o = c.centre_mm();
    let distance =
        ((eye[0] - o[0]).powi(2) + (eye[1] - o[1]).powi(2) + (eye[2] - o[2]).powi(2)).sqrt();
    (distance > 50.0).then(|| c.camera_matrix[0][0] / distance)
}

/// Crop size in sensor pixels (covers iris and both lid margins at the rig's magnification).
const CROP_W: usize = 512;
const CROP_H: usize = 448;
/// The crop is analysed at half resolution.
const HALF: usize = 2;
/// Motion patch (half-resolution cells) and its search reach at quarter resolution.
const PATCH: usize = 48;
const SEARCH_QUARTER: i64 = 6;
/// Lid speed (sensor px per frame, downward) that starts a blink: a blinking lid moves
/// ~20 px per frame at 224 fps but only ~0.7 px in its first frame; the lid reading's noise
/// in steady fixation stays below ~0.25 px.
const LID_ONSET_PX: f64 = 0.5;
/// Aperture below which the eye is closed, and below which an open eye is occluded.
const CLOSED_APERTURE: f64 = 0.12;
const OCCLUDED_APERTURE: f64 = 0.8;
/// Frames of steady open eye before the reference (lid gap, focus, exposure) is taken.
const STEADY_FRAMES: u32 = 6;

#[derive(Clone, Copy, Debug)]
pub struct Settings {
    /// Saccade threshold.
    pub saccade_deg_s: f64,
    pub frame_period_s: f64,
    /// Sensor pixels per mm at the eye.
    pub px_per_mm: f64,
    /// Radius of the pupil's turn about the eye's rotation centre, mm.
    pub rotation_radius_mm: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            saccade_deg_s: 30.0,
            frame_period_s: 1.0 / 224.0,
            // 50 mm lens, 4.8 µm pixels, 400 mm.
            px_per_mm: 50.0 / 400.0 / 0.0048,
            rotation_radius_mm: 9.9,
        }
    }
}

impl Settings {
    /// The settings for camera `index` (0 left) of `calibration` at a frame period: its
    /// scale at the eye from the calibration where it gives one.
    pub fn for_camera(
        calibration: Option<&Calibration>,
        index: usize,
        frame_period_s: f64,
    ) -> Settings {
        let default = Settings::default();
        Settings {
            frame_period_s,
            px_per_mm: calibration
                .and_then(|c| px_per_mm(c, index))
                .unwrap_or(default.px_per_mm),
            ..default
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Verdict {
    pub eye_state: EyeState,
    pub flags: MotionFlags,
    pub angular_speed_deg_s: f32,
    pub lid_aperture: f32,
    pub frames_dropped: u32,
    pub confidence: f32,
    /// Upper lid speed, sensor px per frame, positive downward.
    pub lid_speed_px: f32,
    /// Upper and lower lid margins on the sensor (row, px); NaN where not found.
    pub lid_margins_px: [f32; 2],
    /// The frame's window this verdict read ([`Motion::watched_px`]).
    pub watched_px: [u32; 4],
}

impl Verdict {
    /// The motion message of this verdict on `camera`'s frame `stamp`.
    pub fn motion(
        &self,
        camera: CameraId,
        stamp: FrameStamp,
        calibration_id: CalibrationId,
        produced_ns: i64,
    ) -> Motion {
        Motion {
            camera,
            stamp,
            produced_ns,
            calibration_id,
            eye_state: self.eye_state,
            flags: self.flags,
            angular_speed_deg_s: self.angular_speed_deg_s,
            lid_aperture: self.lid_aperture,
            frames_dropped: self.frames_dropped,
            confidence: self.confidence,
            watched_px: self.watched_px,
        }
    }
}

/// The motion message of a camera that stopped streaming after frame `stamp`: it inhibits.
pub fn stalled(
    camera: CameraId,
    stamp: FrameStamp,
    calibration_id: CalibrationId,
    produced_ns: i64,
) -> Motion {
    let verdict = Verdict {
        eye_state: EyeState::Unknown,
        flags: MotionFlags(MotionFlags::CAMERA_STALLED),
        angular_speed_deg_s: 0.0,
        lid_aperture: 0.0,
        frames_dropped: 0,
        confidence: 0.0,
        lid_speed_px: 0.0,
        lid_margins_px: [f32::NAN; 2],
        watched_px: [0; 4],
    };
    verdict.motion(camera, stamp, calibration_id, produced_ns)
}

#[derive(Clone, Copy, Debug)]
struct Reference {
    lid_gap: f64,
    sharpness: f64,
    mean: f64,
}

struct Previous {
    frame_id: u64,
    cells: Vec<f32>,
    quarter: Vec<f32>,
    centre: [f64; 2],
    upper_lid: Option<f64>,
}

pub struct EyeWatch {
    settings: Settings,
    width: usize,
    height: usize,
    /// Crop origin on the sensor.
    crop: Option<[usize; 2]>,
    cells: Vec<f32>,
    quarter: Vec<f32>,
    previous: Option<Previous>,
    reference: Option<Reference>,
    steady: u32,
    state: EyeState,
    last_aperture: f64,
    margins: [f32; 2],
    lid_column: Option<f64>,
    /// Frames the upper lid has been still.
    lid_still: u32,
    /// The aperture when the last blink began: opening ends near it.
    open_aperture: f64,
    /// The last measured eye speed was a saccade's.
    moving: bool,
}

impl EyeWatch {
    pub fn new(settings: Settings, width: usize, height: usize) -> EyeWatch {
        EyeWatch {
            settings,
            width,
            height,
            crop: None,
            cells: Vec::new(),
            quarter: Vec::new(),
            previous: None,
            reference: None,
            steady: 0,
            state: EyeState::Unknown,
            last_aperture: 1.0,
            margins: [f32::NAN; 2],
            lid_column: None,
            lid_still: 0,
            open_aperture: 1.0,
            moving: false,
        }
    }

    /// The window of the frame it reads: its crop, once it has found the eye; before, it
    /// searches whole frames (empty window).
    pub fn watched(&self) -> [u32; 4] {
        self.crop.map_or([0; 4], |[x, y]| {
            [x, y, CROP_W.min(self.width), CROP_H.min(self.height)].map(|v| v as u32)
        })
    }

    /// The frame size this watch expects.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn cw(&self) -> usize {
        CROP_W.min(self.width) / HALF
    }

    fn ch(&self) -> usize {
        CROP_H.min(self.height) / HALF
    }

    pub fn step(&mut self, frame_id: u64, pixels: &[u8]) -> Verdict {
        let mut flags = MotionFlags::default();
        let dropped = self
            .previous
            .as_ref()
            .map_or(0, |p| frame_id.saturating_sub(p.frame_id).saturating_sub(1))
            as u32;
        if dropped > 0 {
            flags.insert(MotionFlags::FRAMES_DROPPED);
        }
        if pixels.len() != self.width * self.height {
            return self.verdict(EyeState::Unknown, flags, 0.0, 0.0, dropped, 0.0, 0.0);
        }
        if self.crop.is_none() {
            self.crop = self.acquire(pixels);
        }
        let Some(origin) = self.crop else {
            return self.verdict(EyeState::Unknown, flags, 0.0, 0.0, dropped, 0.0, 0.0);
        };
        self.halve(pixels, origin);
        quarter(&self.cells, self.cw(), &mut self.quarter);
        let (cw, ch) = (self.cw(), self.ch());
        let dark = self.dark_centre();
        let centre = dark.map_or([cw as f64 / 2.0, ch as f64 / 2.0], |d| d.0);
        // Lids are read on a fixed column: one that follows the eye would see the lid's
        // curvature as lid motion.
        let column = *self.lid_column.get_or_insert(centre[0]);
        let profile = self.profile(column);
        let pupil_rows =
            dark.and_then(|(c, _, threshold)| self.dark_rows([column, c[1]], threshold));
        let upper = self.upper_lid(&profile, pupil_rows);
        let lower = self.lower_lid(&profile, pupil_rows);
        let row =
            |m: Option<f64>| m.map_or(f32::NAN, |y| (origin[1] as f64 + y * HALF as f64) as f32);
        self.margins = [row(upper), row(lower)];
        let gap = match (upper, lower) {
            (Some(u), Some(l)) if l > u => Some((l - u) * HALF as f64),
            _ => None,
        };
        let aperture = match (gap, self.reference) {
            (Some(g), Some(r)) => (g / r.lid_gap).clamp(0.0, 1.5),
            (Some(_), None) => 1.0,
            (None, _) if dark.is_none() => 0.0,
            // The margins not found with the pupil in view: the last known opening.
            (None, _) => self.last_aperture,
        };
        self.last_aperture = aperture;
        // Lid speed in sensor px per frame, positive downward.
        let lid_speed = match (upper, self.previous.as_ref().and_then(|p| p.upper_lid)) {
            (Some(now), Some(before)) => Some((now - before) * HALF as f64 / (dropped + 1) as f64),
            _ => None,
        };
        let state = self.next_state(aperture, lid_speed, dark.is_some());
        self.lid_still = match lid_speed {
            Some(v) if v.abs() <= LID_ONSET_PX => self.lid_still + 1,
            _ => 0,
        };
        let lid_speed = lid_speed.unwrap_or(0.0);
        if matches!(
            state,
            EyeState::Closing | EyeState::Closed | EyeState::Opening
        ) {
            flags.insert(MotionFlags::BLINK);
        }
        if aperture < OCCLUDED_APERTURE {
            flags.insert(MotionFlags::LID_OCCLUSION);
        }

        // Eye motion, only while the lids are out of the way.
        let mut speed = 0.0;
        let mut confidence = 0.5;
        if let (Some(p), EyeState::Open, 2..) = (&self.previous, state, self.lid_still)
            && let Some((shift, peak)) = self.motion(p, p.centre)
        {
            let px = shift[0].hypot(shift[1]) * HALF as f64;
            let rad = px / self.settings.px_per_mm / self.settings.rotation_radius_mm;
            speed = rad.to_degrees() / ((dropped + 1) as f64 * self.settings.frame_period_s);
            confidence = peak.clamp(0.0, 1.0);
            self.moving = speed > self.settings.saccade_deg_s;
        }
        // A saccade lasts until a measurement says otherwise: the lid moving with the eye
        // stops the measurement, not the eye.
        if self.moving {
            flags.insert(MotionFlags::SACCADE);
        }

        // Frame quality against the reference.
        let (sharpness, _) = self.quality(centre);
        let mean = exact_sum(&self.quarter) / self.quarter.len() as f64;
        let saturated = self
            .cells
            .iter()
            .map(|&v| u32::from(v >= 250.0))
            .sum::<u32>() as f64
            / self.cells.len() as f64;
        if let Some(r) = self.reference {
            if sharpness < 0.5 * r.sharpness && state == EyeState::Open {
                flags.insert(MotionFlags::BLUR);
            }
            if mean < 0.5 * r.mean {
                flags.insert(MotionFlags::UNDEREXPOSED);
            }
            if mean > 1.5 * r.mean || saturated > 0.05 {
                flags.insert(MotionFlags::OVEREXPOSED);
            }
        }
        let still = state == EyeState::Open && !flags.contains(MotionFlags::SACCADE);
        self.steady = if still { self.steady + 1 } else { 0 };
        if self.reference.is_none()
            && self.steady >= STEADY_FRAMES
            && let Some(g) = gap
        {
            self.reference = Some(Reference {
                lid_gap: g,
                sharpness,
                mean,
            });
        }
        let cells = std::mem::take(&mut self.cells);
        let quarter = std::mem::take(&mut self.quarter);
        let reuse = self.previous.take().map(|p| (p.cells, p.quarter));
        self.previous = Some(Previous {
            frame_id,
            cells,
            quarter,
            centre,
            upper_lid: upper,
        });
        (self.cells, self.quarter) = reuse.unwrap_or_default();
        self.verdict(
            state, flags, speed, aperture, dropped, confidence, lid_speed,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn verdict(
        &self,
        eye_state: EyeState,
        flags: MotionFlags,
        speed: f64,
        aperture: f64,
        dropped: u32,
        confidence: f64,
        lid_speed: f64,
    ) -> Verdict {
        Verdict {
            watched_px: self.watched(),
            lid_margins_px: self.margins,
            lid_speed_px: lid_speed as f32,
            eye_state,
            flags,
            angular_speed_deg_s: speed as f32,
            lid_aperture: aperture as f32,
            frames_dropped: dropped,
            confidence: confidence as f32,
        }
    }

    /// Open -> Closing on a fast downward lid, Closing -> Closed when the gap is gone,
    /// Closed -> Opening when the lid rises, Opening -> Open when it is back and still.
    /// `lid_speed` is `None` when the upper lid was not found in this frame: then the lid is
    /// not known to be still, and a blink in progress goes on.
    fn next_state(&mut self, aperture: f64, lid_speed: Option<f64>, pupil_seen: bool) -> EyeState {
        use EyeState::*;
        let down = lid_speed.is_some_and(|v| v > LID_ONSET_PX);
        let up = lid_speed.is_some_and(|v| v < -LID_ONSET_PX);
        let still = lid_speed.is_some_and(|v| v.abs() <= LID_ONSET_PX);
        let closed = aperture < CLOSED_APERTURE || !pupil_seen && aperture < 0.5;
        if matches!(self.state, Unknown | Open) {
            self.open_aperture = aperture;
        }
        // Open again: back near the opening before the blink, or stopped part-way (the lid
        // then rests over the eye: occlusion, not a blink).
        let reopened = aperture > 0.9 * self.open_aperture || self.lid_still >= 3;
        self.state = match self.state {
            Unknown | Open if down => Closing,
            Unknown | Open if closed => Closed,
            Unknown => Open,
            Open => Open,
            Closing if closed => Closed,
            Closing if up => Opening,
            // A false start: the lid is still again with the eye as open as before.
            Closing if still && pupil_seen && reopened => Open,
            Closing => Closing,
            Closed if up || (!closed && pupil_seen) => Opening,
            Closed => Closed,
            Opening if down => Closing,
            Opening if still && pupil_seen && reopened => Open,
            Opening => Opening,
        };
        self.state
    }

    /// The eye on the whole frame: the darkest 8x8 block's dark region (the pupil).
    fn acquire(&self, pixels: &[u8]) -> Option<[usize; 2]> {
        const B: usize = 8;
        let (bw, bh) = (self.width / B, self.height / B);
        let mut blocks = vec![0u32; bw * bh];
        for y in 0..bh * B {
            let row = &pixels[y * self.width..y * self.width + bw * B];
            let out = &mut blocks[(y / B) * bw..(y / B + 1) * bw];
            for (o, chunk) in out.iter_mut().zip(row.chunks_exact(B)) {
                *o += chunk.iter().map(|&p| u32::from(p)).sum::<u32>();
            }
        }
        let mut sorted = blocks.clone();
        sorted.sort_unstable();
        let (darkest, median) = (sorted[0], sorted[sorted.len() / 2]);
        // A pupil is far darker than the face around it; a closed eye has no such spot.
        if !(f64::from(darkest) < 0.3 * f64::from(median)) {
            return None;
        }
        let threshold = darkest + (median - darkest) / 3;
        let (mut n, mut sx, mut sy) = (0f64, 0f64, 0f64);
        for (i, &b) in blocks.iter().enumerate() {
            if b < threshold {
                n += 1.0;
                sx += (i % bw) as f64;
                sy += (i / bw) as f64;
            }
        }
        let (cx, cy) = ((sx / n + 0.5) * B as f64, (sy / n + 0.5) * B as f64);
        let (w, h) = (CROP_W.min(self.width), CROP_H.min(self.height));
        let x0 = (cx - w as f64 / 2.0).clamp(0.0, (self.width - w) as f64) as usize;
        let y0 = (cy - h as f64 / 2.0).clamp(0.0, (self.height - h) as f64) as usize;
        Some([x0, y0])
    }

    fn halve(&mut self, pixels: &[u8], origin: [usize; 2]) {
        let (cw, ch) = (self.cw(), self.ch());
        self.cells.clear();
        self.cells.resize(cw * ch, 0.0);
        for cy in 0..ch {
            let y = origin[1] + cy * HALF;
            // The rows four cells on, asked for now: the frame is new in memory, and without
            // this the halving waited on it for a fifth of the watchdog's time.
            if cy + PREFETCH_CELLS < ch {
                for dy in 0..HALF {
                    let row = y + PREFETCH_CELLS * HALF + dy;
                    prefetch(&pixels[row * self.width + origin[0]..][..cw * HALF]);
                }
            }
            let a = &pixels[y * self.width + origin[0]..][..cw * HALF];
            let b = &pixels[(y + 1) * self.width + origin[0]..][..cw * HALF];
            halve_rows(a, b, &mut self.cells[cy * cw..(cy + 1) * cw]);
        }
    }

    /// Centre and radius (half-resolution cells) of the darkest region of the crop, and its
    /// threshold; found on the quarter-resolution image, which is plenty for a pupil.
    fn dark_centre(&self) -> Option<([f64; 2], f64, f32)> {
        // Four histograms, summed after: counting into one made every increment wait for the
        // last (neighbouring cells share a level). Through i32: the levels are 0..=255.
        let mut partial = [[0u32; 256]; 4];
        let mut chunks = self.quarter.chunks_exact(4);
        for chunk in &mut chunks {
            for (h, &v) in partial.iter_mut().zip(chunk) {
                h[(v as i32).clamp(0, 255) as usize] += 1;
            }
        }
        for &v in chunks.remainder() {
            partial[0][(v as i32).clamp(0, 255) as usize] += 1;
        }
        let histogram: [u32; 256] = std::array::from_fn(|k| partial.iter().map(|h| h[k]).sum());
        let total = self.quarter.len() as u32;
        let at = |fraction: f64| {
            let target = (f64::from(total) * fraction) as u32;
            let mut seen = 0;
            for (v, &h) in histogram.iter().enumerate() {
                seen += h;
                if seen > target {
                    return v as f32;
                }
            }
            255.0
        };
        // The darkest ~15 quarter cells: a pupil mostly hidden by a lid still has them.
        let (dark, median) = (at(0.001), at(0.5));
        if !(dark < 0.35 * median) {
            return None;
        }
        // Below the dark limbus ring and the lashes: the pupil alone.
        let threshold = dark + 0.25 * (median - dark);
        let qw = self.cw() / 2;
        // Counts and coordinate sums in integers: exactly what f64 sums of them would be.
        let (mut n, mut sx, mut sy) = (0usize, 0usize, 0usize);
        for (y, row) in self.quarter.chunks_exact(qw).enumerate() {
            let (mut count, mut xs) = (0usize, 0usize);
            for (x, &v) in row.iter().enumerate() {
                let dark = usize::from(v < threshold);
                count += dark;
                xs += dark * x;
            }
            n += count;
            sx += xs;
            sy += count * y;
        }
        let (n, sx, sy) = (n as f64, sx as f64, sy as f64);
        // At least a small pupil's worth of cells; quarter cells to half cells.
        (n >= 10.0).then(|| {
            (
                [2.0 * sx / n + 0.5, 2.0 * sy / n + 0.5],
                2.0 * (n / std::f64::consts::PI).sqrt(),
                threshold,
            )
        })
    }

    /// The run of rows around the dark centre with dark cells in the band of columns
    /// through it: the pupil's extent in the band.
    fn dark_rows(&self, centre: [f64; 2], threshold: f32) -> Option<(usize, usize)> {
        let (x0, x1) = self.band(centre[0]);
        let cw = self.cw();
        let dark = |y: usize| {
            self.cells[y * cw + x0..y * cw + x1]
                .iter()
                .any(|&v| v < threshold)
        };
        let mid = (centre[1] as usize).min(self.ch() - 1);
        if !dark(mid) {
            return None;
        }
        let mut top = mid;
        while top > 0 && dark(top - 1) {
            top -= 1;
        }
        let mut bottom = mid;
        while bottom + 1 < self.ch() && dark(bottom + 1) {
            bottom += 1;
        }
        Some((top, bottom))
    }

    fn band(&self, x: f64) -> (usize, usize) {
        let cw = self.cw();
        let x0 = (x as usize).saturating_sub(8).min(cw - 1);
        (x0, (x as usize + 8).min(cw).max(x0 + 1))
    }

    /// Mean of a band of columns around `x`, per row.
    fn profile(&self, x: f64) -> Vec<f32> {
        let cw = self.cw();
        let (x0, x1) = self.band(x);
        self.cells
            .chunks_exact(cw)
            .map(|row| row[x0..x1].iter().sum::<f32>() / (x1 - x0) as f32)
            .collect()
    }

    /// The upper lid margin: the strongest bright-to-dark step going down, above the pupil's
    /// first row in the band (a lid over the pupil lies right on it).
    fn upper_lid(&self, profile: &[f32], pupil_rows: Option<(usize, usize)>) -> Option<f64> {
        let limit = pupil_rows.map_or(profile.len() - 3, |(top, _)| top.saturating_sub(2));
        strongest_step(&profile[..limit.min(profile.len())], -1.0)
    }

    /// The lower lid margin: the strongest dark-to-bright step going down, below the pupil.
    fn lower_lid(&self, profile: &[f32], pupil_rows: Option<(usize, usize)>) -> Option<f64> {
        let from = pupil_rows
            .map_or(profile.len() / 2, |(_, bottom)| bottom + 3)
            .min(profile.len().saturating_sub(4));
        strongest_step(&profile[from..], 1.0).map(|y| y + from as f64)
    }

    /// The displacement (cells) of the previous frame's patch around `centre` in this
    /// frame, and the correlation at the peak: quarter resolution first, then half.
    fn motion(&self, previous: &Previous, centre: [f64; 2]) -> Option<([f64; 2], f64)> {
        let (cw, ch) = (self.cw() as i64, self.ch() as i64);
        let half = PATCH as i64 / 2;
        let (px, py) = (
            centre[0].round() as i64 - half,
            centre[1].round() as i64 - half,
        );
        let reach = 2 * SEARCH_QUARTER + 2;
        if px - reach < 0
            || py - reach < 0
            || px + 2 * half + reach >= cw
            || py + 2 * half + reach >= ch
        {
            return None;
        }
        let fine_patch = Patch::new(&previous.cells, cw as usize, [px, py], PATCH as i64);
        let score = |dx: i64, dy: i64| fine_patch.ncc(&self.cells, [dx, dy]);
        // Coarse: on the quarter-resolution images, the patch's half size, even shifts.
        let qw = cw as usize / 2;
        let coarse = Patch::new(&previous.quarter, qw, [px / 2, py / 2], PATCH as i64 / 2);
        let mut best = (0i64, 0i64, f64::MIN);
        for dy in -SEARCH_QUARTER..=SEARCH_QUARTER {
            for dx in -SEARCH_QUARTER..=SEARCH_QUARTER {
                let s = coarse.ncc(&self.quarter, [dx, dy]);
                if s > best.2 {
                    best = (2 * dx, 2 * dy, s);
                }
            }
        }
        // Fine: every cell, ±1 around the coarse peak (its odd neighbours), then a parabola
        // per axis through the same scores.
        let mut grid = [[0f64; 3]; 3];
        let mut fine = (1usize, 1usize, f64::MIN);
        for (j, row) in grid.iter_mut().enumerate() {
            for (i, value) in row.iter_mut().enumerate() {
                *value = score(best.0 + i as i64 - 1, best.1 + j as i64 - 1);
                if *value > fine.2 {
                    fine = (i, j, *value);
                }
            }
        }
        let (i, j, peak) = fine;
        let sub = |l: f64, c: f64, r: f64| {
            let d = l - 2.0 * c + r;
            if d < 0.0 {
                (0.5 * (l - r) / d).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        };
        // At the grid's edge the peak is not bracketed: no sub-cell step that way.
        let ox = if i == 1 {
            sub(grid[1][0], peak, grid[1][2])
        } else {
            0.0
        };
        let oy = if j == 1 {
            sub(grid[0][1], peak, grid[2][1])
        } else {
            0.0
        };
        let (bx, by) = (best.0 + i as i64 - 1, best.1 + j as i64 - 1);
        Some(([bx as f64 + ox, by as f64 + oy], peak))
    }

    /// Focus (mean absolute Laplacian) and mean level of the patch around `centre`.
    fn quality(&self, centre: [f64; 2]) -> (f64, f64) {
        let (cw, ch) = (self.cw(), self.ch());
        let half = PATCH / 2;
        let x0 = (centre[0] as usize).saturating_sub(half).clamp(1, cw - 2);
        let y0 = (centre[1] as usize).saturating_sub(half).clamp(1, ch - 2);
        let (x1, y1) = ((x0 + PATCH).min(cw - 1), (y0 + PATCH).min(ch - 1));
        let (mut lap, mut sum, mut n) = (0f64, 0f64, 0f64);
        for y in y0..y1 {
            for x in x0..x1 {
                let c = self.cells[y * cw + x];
                let l = 4.0 * c
                    - self.cells[y * cw + x - 1]
                    - self.cells[y * cw + x + 1]
                    - self.cells[(y - 1) * cw + x]
                    - self.cells[(y + 1) * cw + x];
                lap += f64::from(l.abs());
                sum += f64::from(c);
                n += 1.0;
            }
        }
        if n == 0.0 {
            (0.0, 0.0)
        } else {
            (lap / n, sum / n)
        }
    }
}

/// How far ahead (cells) the halving asks for the frame's rows.
const PREFETCH_CELLS: usize = 4;

/// Asks for `bytes`' cache lines ahead of their use.
fn prefetch(bytes: &[u8]) {
    #[cfg(target_arch = "x86_64")]
    for line in bytes.chunks(64) {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: a prefetch never faults, and the address is inside `bytes`.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(line.as_ptr().cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = bytes;
}

/// Cells of the half-resolution image per block of the loops below: fixed-size blocks let
/// the compiler turn the pairwise sums into vector shuffles.
const BLOCK: usize = 16;

/// The 2x2 means of two rows of pixels into `out` (as wide as half a row).
fn halve_rows(a: &[u8], b: &[u8], out: &mut [f32]) {
    let mean = |a0: u8, a1: u8, b0: u8, b1: u8| {
        (u16::from(a0) + u16::from(a1) + u16::from(b0) + u16::from(b1)) as f32 / 4.0
    };
    let mut blocks = out.chunks_exact_mut(BLOCK);
    let (mut ra, mut rb) = (a.chunks_exact(2 * BLOCK), b.chunks_exact(2 * BLOCK));
    for ((o, a), b) in (&mut blocks).zip(&mut ra).zip(&mut rb) {
        // Column sums first (one vector add), then the pairs.
        let mut s = [0u16; 2 * BLOCK];
        for k in 0..2 * BLOCK {
            s[k] = u16::from(a[k]) + u16::from(b[k]);
        }
        for k in 0..BLOCK {
            o[k] = (s[2 * k] + s[2 * k + 1]) as f32 / 4.0;
        }
    }
    let (a, b) = (ra.remainder(), rb.remainder());
    for (k, o) in blocks.into_remainder().iter_mut().enumerate() {
        *o = mean(a[2 * k], a[2 * k + 1], b[2 * k], b[2 * k + 1]);
    }
}

/// 2x2 means of a `width`-wide cell image (odd edges dropped).
fn quarter(cells: &[f32], width: usize, out: &mut Vec<f32>) {
    let (qw, qh) = (width / 2, cells.len() / width / 2);
    out.clear();
    out.resize(qw * qh, 0.0);
    for y in 0..qh {
        let a = &cells[2 * y * width..][..2 * qw];
        let b = &cells[(2 * y + 1) * width..][..2 * qw];
        let row = &mut out[y * qw..(y + 1) * qw];
        let mut blocks = row.chunks_exact_mut(BLOCK);
        let (mut ra, mut rb) = (a.chunks_exact(2 * BLOCK), b.chunks_exact(2 * BLOCK));
        for ((o, a), b) in (&mut blocks).zip(&mut ra).zip(&mut rb) {
            // Every sum here is exact (cells are quarters of integers below 256), so the
            // order of the adds does not change the result.
            let mut s = [0f32; 2 * BLOCK];
            for k in 0..2 * BLOCK {
                s[k] = a[k] + b[k];
            }
            for k in 0..BLOCK {
                o[k] = 0.25 * (s[2 * k] + s[2 * k + 1]);
            }
        }
        let (a, b) = (ra.remainder(), rb.remainder());
        for (x, o) in blocks.into_remainder().iter_mut().enumerate() {
            *o = 0.25 * (a[2 * x] + a[2 * x + 1] + b[2 * x] + b[2 * x + 1]);
        }
    }
}

/// Sub-row position of the strongest step of sign `sign` (over two rows) in `profile`.
fn strongest_step(profile: &[f32], sign: f32) -> Option<f64> {
    if profile.len() < 5 {
        return None;
    }
    let step = |i: usize| sign * (profile[i + 1] - profile[i - 1]);
    let (mut best, mut at) = (0f32, 0usize);
    for i in 1..profile.len() - 1 {
        let s = step(i);
        if s > best {
            best = s;
            at = i;
        }
    }
    // A lid margin is a clear step (lashes against skin), not texture.
    if at == 0 || best < 20.0 {
        return None;
    }
    let (l, c, r) = (
        if at >= 2 { step(at - 1) } else { 0.0 },
        best,
        if at + 2 < profile.len() {
            step(at + 1)
        } else {
            0.0
        },
    );
    let d = l - 2.0 * c + r;
    let offset = if d < 0.0 {
        (0.5 * (l - r) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    Some(at as f64 + f64::from(offset))
}

/// The sum of quarter-resolution cells (sixteenths of integers below 4096): exact in any
/// order while a partial sum stays below 2^20, so blocks of 1024 are summed in f32 lanes and
/// the blocks in f64, the same value as one f64 sum in order.
fn exact_sum(values: &[f32]) -> f64 {
    values
        .chunks(1024)
        .map(|block| {
            let mut lanes = [0f32; LANES];
            let chunks = block.chunks_exact(LANES);
            let rest: f32 = chunks.remainder().iter().sum();
            for c in chunks {
                for k in 0..LANES {
                    lanes[k] += c[k];
                }
            }
            f64::from(lanes.iter().sum::<f32>() + rest)
        })
        .sum()
}

/// Eight lanes of sums: independent accumulators the compiler keeps in vector registers (one
/// running sum per quantity would serialise every add).
const LANES: usize = 8;

/// The `size` patch of an image at `origin`, for normalised cross-correlation against
/// shifted patches of another: its own sums are the same for every shift, so they are taken
/// once.
struct Patch<'a> {
    a: &'a [f32],
    width: usize,
    origin: [usize; 2],
    size: usize,
    sum: f32,
    squares: f32,
}

impl<'a> Patch<'a> {
    fn new(a: &'a [f32], width: usize, origin: [i64; 2], size: i64) -> Patch<'a> {
        let (origin, size) = ([origin[0] as usize, origin[1] as usize], size as usize);
        let (mut s, mut ss) = ([0f32; LANES], [0f32; LANES]);
        let (mut t, mut tt) = (0f32, 0f32);
        for y in 0..size {
            let row = &a[(origin[1] + y) * width + origin[0]..][..size];
            let chunks = row.chunks_exact(LANES);
            for &v in chunks.remainder() {
                t += v;
                tt += v * v;
            }
            for c in chunks {
                for k in 0..LANES {
                    s[k] += c[k];
                    ss[k] += c[k] * c[k];
                }
            }
        }
        Patch {
            a,
            width,
            origin,
            size,
            sum: s.iter().sum::<f32>() + t,
            squares: ss.iter().sum::<f32>() + tt,
        }
    }

    /// The correlation with the patch of `b` (as wide as this image) shifted by `shift`.
    fn ncc(&self, b: &[f32], shift: [i64; 2]) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.ncc_avx2(b, shift) };
        }
        self.ncc_in(b, shift)
    }

    /// [`Patch::ncc`] with its eight lanes in one AVX register (the compiler left them in
    /// two SSE halves with scalar loads): the same adds and multiplies per lane, so the same
    /// result.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn ncc_avx2(&self, b: &[f32], shift: [i64; 2]) -> f64 {
        use std::arch::x86_64::*;
        let (mut sb, mut sbb, mut sab) = (
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
        );
        let mut rest = [0f32; 3];
        for (row_a, row_b) in self.rows(b, shift) {
            let (chunks_a, chunks_b) = (row_a.chunks_exact(LANES), row_b.chunks_exact(LANES));
            Self::add_rest(&mut rest, chunks_a.remainder(), chunks_b.remainder());
            for (ca, cb) in chunks_a.zip(chunks_b) {
                // SAFETY: both chunks hold eight f32.
                let (va, vb) =
                    unsafe { (_mm256_loadu_ps(ca.as_ptr()), _mm256_loadu_ps(cb.as_ptr())) };
                sb = _mm256_add_ps(sb, vb);
                sbb = _mm256_add_ps(sbb, _mm256_mul_ps(vb, vb));
                sab = _mm256_add_ps(sab, _mm256_mul_ps(va, vb));
            }
        }
        let lanes = |v: __m256| {
            let mut out = [0f32; LANES];
            // SAFETY: `out` holds eight f32.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v) };
            out
        };
        self.ncc_of([lanes(sb), lanes(sbb), lanes(sab)], rest)
    }

    fn ncc_in(&self, b: &[f32], shift: [i64; 2]) -> f64 {
        let (mut sb, mut sbb, mut sab) = ([0f32; LANES], [0f32; LANES], [0f32; LANES]);
        let mut rest = [0f32; 3];
        for (row_a, row_b) in self.rows(b, shift) {
            let (chunks_a, chunks_b) = (row_a.chunks_exact(LANES), row_b.chunks_exact(LANES));
            Self::add_rest(&mut rest, chunks_a.remainder(), chunks_b.remainder());
            for (ca, cb) in chunks_a.zip(chunks_b) {
                for k in 0..LANES {
                    let (va, vb) = (ca[k], cb[k]);
                    sb[k] += vb;
                    sbb[k] += vb * vb;
                    sab[k] += va * vb;
                }
            }
        }
        self.ncc_of([sb, sbb, sab], rest)
    }

    /// The rows' remainders after the lanes into `rest` (sum, sum of squares, product sum).
    fn add_rest(rest: &mut [f32; 3], a: &[f32], b: &[f32]) {
        for (&va, &vb) in a.iter().zip(b) {
            rest[0] += vb;
            rest[1] += vb * vb;
            rest[2] += va * vb;
        }
    }

    /// The patch's rows beside those of `b`'s patch shifted by `shift`.
    fn rows<'b>(
        &self,
        b: &'b [f32],
        shift: [i64; 2],
    ) -> impl Iterator<Item = (&'a [f32], &'b [f32])> {
        let (a, size, width, origin) = (self.a, self.size, self.width, self.origin);
        let (bx, by) = (
            (origin[0] as i64 + shift[0]) as usize,
            (origin[1] as i64 + shift[1]) as usize,
        );
        (0..size).map(move |y| {
            (
                &a[(origin[1] + y) * width + origin[0]..][..size],
                &b[(by + y) * width + bx..][..size],
            )
        })
    }

    /// The correlation from the lanes and the rows' remainders of the shifted patch's sum,
    /// sum of squares and product sum.
    fn ncc_of(&self, lanes: [[f32; LANES]; 3], rest: [f32; 3]) -> f64 {
        let total = |lanes: [f32; LANES], rest: f32| lanes.iter().sum::<f32>() + rest;
        let (sa, saa) = (self.sum, self.squares);
        let [sb, sbb, sab] = [0, 1, 2].map(|k| total(lanes[k], rest[k]));
        let size = self.size;
        let n = (size * size) as f32;
        let cov = sab - sa * sb / n;
        let var = (saa - sa * sa / n) * (sbb - sb * sb / n);
        if var > 0.0 {
            f64::from(cov / var.sqrt())
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vector_correlation_equals_the_scalar_one_to_the_bit() {
        let width = 64;
        let image = |seed: usize| -> Vec<f32> {
            (0..width * width)
                .map(|i| ((i * 7919 + seed * 104_729) % 1021) as f32 / 4.0)
                .collect()
        };
        let (a, b) = (image(1), image(2));
        // Patch sizes with and without a remainder after the lanes.
        for size in [24, 29, 48] {
            let patch = Patch::new(&a, width, [8, 8], size);
            for shift in [[0, 0], [-3, 2], [5, -6]] {
                let scalar = patch.ncc_in(&b, shift);
                assert_eq!(
                    patch.ncc(&b, shift).to_bits(),
                    scalar.to_bits(),
                    "{size} {shift:?}"
                );
            }
        }
    }
}
