//! The synthetic stereo eye rig (docs/design.md §7): the default camera backend and the ground truth
//! every accuracy claim is measured against.
//!
//! A [`Rig`] is a scenario played on a layout: [`Rig::truth`] gives the exact geometry of a
//! frame, [`Rig::renderer`] draws what one camera sees of it.

pub mod camera;
pub mod cornea;
pub mod ellipse;
pub mod eye;
pub mod iris;
pub mod layout;
pub mod noise;
pub mod optics;
pub mod render;
pub mod scenario;
pub mod scenes;
pub mod sensor;
pub mod subject;
pub mod truth;

pub use camera::Camera;
pub use eye::{EyeModel, EyeState};
pub use layout::Layout;
pub use render::Renderer;
pub use scenario::{Phase, Scenario, ScenarioError};
pub use sensor::SensorSettings;
pub use truth::FrameTruth;

use crate::camera::Vec3;

/// Most sub-exposures used for motion blur.
const MAX_SUBFRAMES: usize = 8;
/// Image motion (px) per sub-exposure before another one is added.
const BLUR_STEP_PX: f64 = 0.5;

pub struct Rig {
    pub scenario: Scenario,
    pub layout: Layout,
    pub model: EyeModel,
}

impl Rig {
    pub fn new(scenario: Scenario) -> Rig {
        let layout = scenario.layout();
        let adult = EyeModel::default();
        let model = EyeModel {
            cornea_asphericity: scenario.eye.cornea_asphericity,
            cornea_radius_mm: scenario
                .eye
                .cornea_radius_mm
                .unwrap_or(adult.cornea_radius_mm),
            pupil_to_cornea_centre_mm: scenario
                .eye
                .pupil_to_cornea_centre_mm
                .unwrap_or(adult.pupil_to_cornea_centre_mm),
            ..adult
        };
        Rig {
            scenario,
            layout,
            model,
        }
    }

    pub fn load(scenario: &str) -> Result<Rig, ScenarioError> {
        Ok(Rig::new(Scenario::load(scenario)?))
    }

    pub fn state_at(&self, t_s: f64) -> (EyeState, Phase) {
        self.scenario.state_at(&self.layout, t_s)
    }

    /// States spread over an exposure centred on `t_s`: one for a still eye, more when the eye
    /// or the lids move far enough during the exposure to blur.
    pub fn exposure_states(&self, t_s: f64, exposure_s: f64) -> Vec<EyeState> {
        let (a, _) = self.state_at(t_s - exposure_s / 2.0);
        let (b, _) = self.state_at(t_s + exposure_s / 2.0);
        let axis = |s: &EyeState| s.orientation * Vec3::z();
        // ~12 mm lever arm seen at ~0.038 mm per pixel.
        let px_per_rad = self.model.eyeball_radius_mm / 0.0384;
        let turn = axis(&a).angle(&axis(&b)) * px_per_rad;
        let lids = (a.lid_closure - b.lid_closure).abs() * 300.0;
        let shift = (a.rotation_centre - b.rotation_centre).norm() / 0.0384;
        let motion = turn.max(lids).max(shift);
        let n = ((motion / BLUR_STEP_PX).ceil() as usize).clamp(1, MAX_SUBFRAMES);
        if n == 1 {
            return vec![self.state_at(t_s).0];
        }
        (0..n)
            .map(|i| {
                self.state_at(t_s - exposure_s / 2.0 + exposure_s * (i as f64 + 0.5) / n as f64)
                    .0
            })
            .collect()
    }

    pub fn truth(&self, frame: u64, t_s: f64) -> FrameTruth {
        let (state, phase) = self.state_at(t_s);
        truth::frame_truth(
            &self.model,
            &self.layout,
            &state,
            phase,
            frame,
            t_s.rem_euclid(self.scenario.duration_s),
        )
    }

    /// The renderer of camera 0 (left) or 1 (right); each camera has its own noise seed.
    pub fn renderer(&self, camera: usize, sensor: SensorSettings, seed: u64) -> Renderer {
        Renderer::new(
            self.model,
            self.layout.cameras[camera].clone(),
            self.layout.leds.clone(),
            sensor,
            noise::mix(seed ^ (camera as u64 + 1).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)),
        )
    }
}
