//! The walking skeleton's watchdog: the dark area in a central crop (an eye-opening measure)
//! and its centroid's motion from frame to frame. The watchdog issue replaces the method;
//! the independence (frames only, never the detector's output) stays.

use messages::{EyeState, MotionFlags};
use transport::FrameGeometry;

/// Pupil pixels are ~10 DN on the rig; the darkest iris crypts ~28.
const DARK: u8 = 25;
const STEP: usize = 2;
/// Nominal magnification: mm on the eye per pixel (4.8 µm pixels, 50 mm lens, 400 mm).
const MM_PER_PX: f64 = 0.0048 * 400.0 / 50.0;
/// Radius from the eye's rotation centre to the pupil, for angular speed.
const PUPIL_RADIUS_OF_ROTATION_MM: f64 = 9.9;

pub struct Verdict {
    pub eye_state: EyeState,
    pub flags: MotionFlags,
    pub angular_speed_deg_s: f32,
    pub lid_aperture: f32,
    pub frames_dropped: u32,
    pub confidence: f32,
}

pub struct EyeWatch {
    width: usize,
    height: usize,
    reference_dark: Option<f64>,
    previous: Option<(u64, [f64; 2])>,
    saccade_threshold_deg_s: f64,
    frame_period_s: f64,
}

impl EyeWatch {
    pub fn new(geometry: FrameGeometry) -> EyeWatch {
        EyeWatch {
            width: geometry.width_px as usize,
            height: geometry.height_px as usize,
            reference_dark: None,
            previous: None,
            saccade_threshold_deg_s: 30.0,
            frame_period_s: 1.0 / 224.0,
        }
    }

    pub fn step(&mut self, frame_id: u64, pixels: &[u8]) -> Verdict {
        let (x0, x1) = (self.width / 4, self.width * 3 / 4);
        let (y0, y1) = (self.height / 4, self.height * 3 / 4);
        let (mut n, mut sx, mut sy) = (0f64, 0f64, 0f64);
        for y in (y0..y1).step_by(STEP) {
            let row = &pixels[y * self.width..(y + 1) * self.width];
            for x in (x0..x1).step_by(STEP) {
                if row[x] < DARK {
                    n += 1.0;
                    sx += x as f64;
                    sy += y as f64;
                }
            }
        }
        let reference = *self.reference_dark.get_or_insert(n.max(1.0));
        let aperture = (n / reference).min(1.5);
        let mut flags = MotionFlags::default();
        let eye_state = if aperture < 0.1 {
            flags.insert(MotionFlags::BLINK);
            EyeState::Closed
        } else if aperture < 0.8 {
            flags.insert(MotionFlags::BLINK);
            flags.insert(MotionFlags::LID_OCCLUSION);
            EyeState::Closing
        } else {
            EyeState::Open
        };
        let centroid = (n > 0.0).then(|| [sx / n, sy / n]);
        let mut speed = 0.0;
        let mut dropped = 0;
        if let (Some((previous_id, previous)), Some(now)) = (self.previous, centroid) {
            let frames = frame_id.saturating_sub(previous_id).max(1);
            dropped = (frames - 1) as u32;
            let px = ((now[0] - previous[0]).powi(2) + (now[1] - previous[1]).powi(2)).sqrt();
            let rad = px * MM_PER_PX / PUPIL_RADIUS_OF_ROTATION_MM;
            speed = rad.to_degrees() / (frames as f64 * self.frame_period_s);
            if eye_state == EyeState::Open && speed > self.saccade_threshold_deg_s {
                flags.insert(MotionFlags::SACCADE);
            }
        }
        if dropped > 0 {
            flags.insert(MotionFlags::FRAMES_DROPPED);
        }
        self.previous = centroid.map(|c| (frame_id, c));
        Verdict {
            eye_state,
            flags,
            angular_speed_deg_s: speed as f32,
            lid_aperture: aperture as f32,
            frames_dropped: dropped,
            confidence: 0.5,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(cx: usize, covered: bool) -> Vec<u8> {
        let (w, h) = (1280usize, 1024usize);
        let mut p = vec![150u8; w * h];
        if !covered {
            for y in 462..562 {
                for x in cx - 50..cx + 50 {
                    p[y * w + x] = 20;
                }
            }
        }
        p
    }

    #[test]
    fn steady_eye_is_open_and_still() {
        let mut w = EyeWatch::new(FrameGeometry::FULL);
        w.step(1, &frame(640, false));
        let v = w.step(2, &frame(640, false));
        assert_eq!(v.eye_state, EyeState::Open);
        assert!(v.flags.is_empty());
    }

    #[test]
    fn a_closed_lid_is_a_blink_and_a_jump_is_a_saccade() {
        let mut w = EyeWatch::new(FrameGeometry::FULL);
        w.step(1, &frame(640, false));
        let v = w.step(2, &frame(660, false));
        assert!(v.flags.contains(MotionFlags::SACCADE));
        let v = w.step(3, &frame(640, true));
        assert_eq!(v.eye_state, EyeState::Closed);
        assert!(v.flags.contains(MotionFlags::BLINK));
    }

    #[test]
    fn a_frame_id_gap_is_reported() {
        let mut w = EyeWatch::new(FrameGeometry::FULL);
        w.step(1, &frame(640, false));
        let v = w.step(4, &frame(640, false));
        assert_eq!(v.frames_dropped, 2);
        assert!(v.flags.contains(MotionFlags::FRAMES_DROPPED));
    }
}
