//! The walking skeleton's synthetic eye: a dark pupil disc on an iris, two bright glints and a
//! lid for blinks, moving on a fixed script. Both cameras render the same script (the eye state
//! is a function of the capture time) from slightly different viewpoints.

use messages::CameraId;

const WIDTH: usize = 1280;
const HEIGHT: usize = 1024;

/// The eye's state at one instant, in pixels of the left camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeState {
    pub pupil_px: [f64; 2],
    pub pupil_radius_px: f64,
    /// 0 = open, 1 = closed.
    pub lid_closure: f64,
}

pub struct SimEye {
    camera: CameraId,
}

impl SimEye {
    pub fn new(camera: CameraId, scenario: &str) -> anyhow::Result<SimEye> {
        match scenario {
            "treatment" | "fixation" => Ok(SimEye { camera }),
            other => anyhow::bail!("unknown scenario {other:?}; this build knows \"treatment\" and \"fixation\""),
        }
    }

    pub fn geometry(&self) -> (usize, usize) {
        (WIDTH, HEIGHT)
    }

    /// The scripted eye at `t_s` seconds into the 20 s loop: slow drift, a saccade at 12 s,
    /// a blink at 6 s and one at 16 s.
    pub fn state_at(t_s: f64) -> EyeState {
        let t = t_s.rem_euclid(20.0);
        let drift_x = 6.0 * (std::f64::consts::TAU * t / 7.0).sin();
        let drift_y = 4.0 * (std::f64::consts::TAU * t / 11.0).sin();
        let saccade_x = if (12.0..14.0).contains(&t) { 60.0 } else { 0.0 };
        let blink = |start: f64| {
            let phase = (t - start) / 0.15;
            if (0.0..1.0).contains(&phase) {
                (std::f64::consts::PI * phase).sin()
            } else {
                0.0
            }
        };
        EyeState {
            pupil_px: [640.0 + drift_x + saccade_x, 512.0 + drift_y],
            pupil_radius_px: 52.0,
            lid_closure: blink(6.0).max(blink(16.0)),
        }
    }

    /// Writes every pixel of the frame for the eye at `t_s`.
    pub fn render(&self, t_s: f64, pixels: &mut [u8]) {
        let eye = SimEye::state_at(t_s);
        // The right camera sees the eye shifted: a crude stand-in for the stereo geometry.
        let shift = match self.camera {
            CameraId::Left => 0.0,
            CameraId::Right => -24.0,
        };
        let cx = eye.pupil_px[0] + shift;
        let cy = eye.pupil_px[1];
        pixels.fill(150);
        disc(pixels, cx, cy, 150.0, 95);
        disc(pixels, cx, cy, eye.pupil_radius_px, 20);
        disc(pixels, cx - 18.0, cy + 30.0, 4.0, 255);
        disc(pixels, cx + 18.0, cy + 30.0, 4.0, 255);
        if eye.lid_closure > 0.0 {
            let lid_bottom = ((cy - 200.0) + eye.lid_closure * 420.0).clamp(0.0, HEIGHT as f64);
            for row in pixels.chunks_exact_mut(WIDTH).take(lid_bottom as usize) {
                row.fill(165);
            }
        }
    }
}

fn disc(pixels: &mut [u8], cx: f64, cy: f64, r: f64, value: u8) {
    let y0 = (cy - r).floor().max(0.0) as usize;
    let y1 = ((cy + r).ceil() as usize).min(HEIGHT - 1);
    for y in y0..=y1 {
        let dy = y as f64 - cy;
        let half = r * r - dy * dy;
        if half < 0.0 {
            continue;
        }
        let half = half.sqrt();
        let x0 = (cx - half).ceil().max(0.0) as usize;
        let x1 = ((cx + half).floor().max(0.0) as usize).min(WIDTH - 1);
        if x0 <= x1 {
            pixels[y * WIDTH + x0..=y * WIDTH + x1].fill(value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pupil_is_dark_where_the_script_puts_it() {
        let eye = SimEye::new(CameraId::Left, "treatment").unwrap();
        let mut pixels = vec![0u8; WIDTH * HEIGHT];
        eye.render(1.0, &mut pixels);
        let s = SimEye::state_at(1.0);
        let at = |x: f64, y: f64| pixels[y as usize * WIDTH + x as usize];
        assert_eq!(at(s.pupil_px[0], s.pupil_px[1]), 20);
        assert_eq!(at(s.pupil_px[0] + 100.0, s.pupil_px[1]), 95);
        assert_eq!(at(10.0, 10.0), 150);
    }

    #[test]
    fn a_blink_covers_the_pupil() {
        let eye = SimEye::new(CameraId::Left, "treatment").unwrap();
        let mut pixels = vec![0u8; WIDTH * HEIGHT];
        eye.render(6.075, &mut pixels);
        let s = SimEye::state_at(6.075);
        assert!(s.lid_closure > 0.99);
        assert_eq!(pixels[s.pupil_px[1] as usize * WIDTH + s.pupil_px[0] as usize], 165);
    }

    #[test]
    fn unknown_scenarios_are_refused() {
        assert!(SimEye::new(CameraId::Left, "nope").is_err());
    }
}
