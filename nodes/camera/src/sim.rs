//! The `sim` backend: the synthetic rig (crates/rig) renders what this camera sees.
//!
//! Live mode renders each frame at its trigger instant straight into shared memory. The
//! renderer costs more than a 224 fps period on this machine (see BENCHMARKS.md), so the
//! launch files use loop mode: excerpts of the scenario are rendered once at start and streamed
//! one after another in a loop; frame `frame_id` shows excerpt `k = (frame_id mod n) / m` at
//! scenario time `start[k] + ((frame_id mod n) mod m) / fps`, with `m` frames per excerpt and
//! `n` in all. Both cameras compute the same index, so stereo pairs stay consistent.

use messages::{CalibrationId, CameraId};
use rig::{Renderer, Rig, SensorSettings};
use transport::Aoi;

const WIDTH: usize = 1280;
const HEIGHT: usize = 1024;

pub struct SimSettings {
    pub camera: CameraId,
    pub scenario: String,
    pub seed: u64,
    pub fps: f64,
    pub exposure_us: u32,
    /// Seconds of the scenario to pre-render from each start and loop; 0 renders live.
    pub loop_s: f64,
    /// Where each excerpt of the loop starts, scenario seconds.
    pub loop_start_s: Vec<f64>,
    pub aoi: Aoi,
    /// The camera turned about its own vertical axis since the rig's calibration, degrees.
    pub turned_deg: f64,
}

enum Mode {
    Live,
    Loop { frames: Vec<Vec<u8>> },
}

pub struct SimEye {
    aoi: Aoi,
    /// A full sensor frame, cropped to the area of interest when the AOI is smaller.
    full: Vec<u8>,
    rig: Rig,
    renderer: Renderer,
    exposure_s: f64,
    mode: Mode,
    calibration_id: CalibrationId,
}

fn lower_priority() {
    // Lowering is always permitted.
    let _ = nodekit::sched::this_thread(None);
}

/// Copies the area of interest out of a full sensor frame.
fn crop(full: &[u8], aoi: Aoi, out: &mut [u8]) {
    let (w, x0, y0) = (
        aoi.width_px as usize,
        aoi.offset_x_px as usize,
        aoi.offset_y_px as usize,
    );
    for (row, line) in out.chunks_exact_mut(w).enumerate() {
        let start = (y0 + row) * WIDTH + x0;
        line.copy_from_slice(&full[start..start + w]);
    }
}

fn prerender(
    rig: &Rig,
    renderer: &mut Renderer,
    settings: &SimSettings,
    per_excerpt: usize,
    exposure_s: f64,
) -> Vec<Vec<u8>> {
    let n = per_excerpt * settings.loop_start_s.len();
    let mut frames = Vec::with_capacity(n);
    let started = std::time::Instant::now();
    for k in 0..n {
        let t = settings.loop_start_s[k / per_excerpt] + (k % per_excerpt) as f64 / settings.fps;
        let mut full = vec![0u8; WIDTH * HEIGHT];
        renderer.render(&rig.exposure_states(t, exposure_s), k as u64, &mut full);
        let aoi = settings.aoi;
        let mut pixels = vec![0u8; aoi.width_px as usize * aoi.height_px as usize];
        crop(&full, aoi, &mut pixels);
        frames.push(pixels);
        if (k + 1) % 100 == 0 || k + 1 == n {
            eprintln!(
                "camera {}: pre-rendered {}/{n} frames of {:?} ({:.1} s)",
                settings.camera,
                k + 1,
                settings.scenario,
                started.elapsed().as_secs_f64()
            );
        }
    }
    frames
}

impl SimEye {
    pub fn new(settings: &SimSettings) -> anyhow::Result<SimEye> {
        let mut rig = Rig::load(&settings.scenario)?;
        let index = settings.camera.index();
        // A bumped camera still reports the calibration it was calibrated as.
        let calibration_id = rig.layout.calibration().id();
        if settings.turned_deg != 0.0 {
            let camera = &mut rig.layout.cameras[index];
            camera.rotation *= nalgebra::Rotation3::from_axis_angle(
                &nalgebra::Vector3::y_axis(),
                settings.turned_deg.to_radians(),
            );
        }
        // Brightness scales with the exposure time (2 ms is the rig's nominal exposure).
        let sensor = SensorSettings {
            gain: f64::from(settings.exposure_us) / 2000.0,
            ..SensorSettings::default()
        };
        let mut renderer = rig.renderer(index, sensor, settings.seed);
        let exposure_s = f64::from(settings.exposure_us) * 1e-6;
        let mode = if settings.loop_s > 0.0 {
            anyhow::ensure!(
                !settings.loop_start_s.is_empty(),
                "a loop needs at least one start time"
            );
            let n = (settings.loop_s * settings.fps).round().max(1.0) as usize;
            let frames = std::thread::scope(|scope| {
                // A worker at normal priority: a minute of rendering under the launcher's
                // SCHED_FIFO would starve everything else on the host.
                scope
                    .spawn(|| {
                        lower_priority();
                        prerender(&rig, &mut renderer, settings, n, exposure_s)
                    })
                    .join()
            })
            .map_err(|_| anyhow::anyhow!("the pre-render thread panicked"))?;
            Mode::Loop { frames }
        } else {
            Mode::Live
        };
        Ok(SimEye {
            aoi: settings.aoi,
            full: vec![0u8; WIDTH * HEIGHT],
            rig,
            renderer,
            exposure_s,
            mode,
            calibration_id,
        })
    }

    pub fn aoi(&self) -> Aoi {
        self.aoi
    }

    /// The rig's true calibration: frames rendered by it carry this id.
    pub fn calibration_id(&self) -> CalibrationId {
        self.calibration_id
    }

    /// Writes every pixel of frame `frame_id`, captured (mid-exposure) at `capture_ns`.
    pub fn fill(&mut self, frame_id: u64, capture_ns: i64, pixels: &mut [u8]) {
        match &self.mode {
            Mode::Loop { frames } => {
                pixels.copy_from_slice(&frames[(frame_id % frames.len() as u64) as usize]);
            }
            Mode::Live => {
                let t = capture_ns as f64 * 1e-9;
                let states = self.rig.exposure_states(t, self.exposure_s);
                if self.aoi == Aoi::FULL {
                    self.renderer.render(&states, frame_id, pixels);
                } else {
                    self.renderer.render(&states, frame_id, &mut self.full);
                    crop(&self.full, self.aoi, pixels);
                }
            }
        }
    }
}
