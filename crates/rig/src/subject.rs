//! The subject calibration scene: the thesis's 9-point grid. The eye fixates nine targets on a
//! panel at the cameras' plane (z = 0) in turn; the targets are placed where this subject's
//! visual axis (optic axis offset by alpha, beta) meets the panel, so the images show the optic
//! axis a subject calibration must relate to the known targets.

use calibration::subject::{Target, Targets, VisualAxis};

use crate::Rig;
use crate::scenario::{Event, EyeOptions, Fixation, Scenario, saccade_duration_s};

/// Gaze offsets of the grid from the primary direction, degrees.
const GRID_DEG: [f64; 3] = [-4.0, 0.0, 4.0];
const HOLD_S: f64 = 0.6;

pub struct SubjectScene {
    pub rig: Rig,
    pub targets: Targets,
    /// Each target's image times, scenario seconds.
    pub times_s: Vec<Vec<f64>>,
}

/// The nine-target scene for a subject with visual axis `axis` and optics `eye`, with
/// `frames` images per target spread over the middle of each fixation.
pub fn nine_point(
    layout: &str,
    axis: VisualAxis,
    eye: EyeOptions,
    frames: usize,
) -> Result<SubjectScene, crate::ScenarioError> {
    let mut events = Vec::new();
    let mut rests = Vec::new();
    let mut at = 0.5;
    for pitch in GRID_DEG {
        for yaw in GRID_DEG {
            let d = saccade_duration_s(yaw.hypot(pitch));
            events.push(Event::Saccade {
                at_s: at,
                yaw_deg: yaw,
                pitch_deg: pitch,
                hold_s: Some(HOLD_S),
            });
            rests.push(at + d + HOLD_S / 2.0);
            at += HOLD_S + 2.0 * d + 0.4;
        }
    }
    let scenario = Scenario {
        name: "nine_point".into(),
        duration_s: at,
        layout: layout.into(),
        seed: 9,
        // A cooperative subject: little drift, no microsaccades while fixating.
        fixation: Fixation {
            drift_deg: 0.02,
            tremor_deg: 0.002,
            microsaccade_interval_s: 0.0,
            microsaccade_deg: 0.0,
            ..Fixation::default()
        },
        eye,
        events,
    };
    scenario.check("the nine-point scene")?;
    let rig = Rig::new(scenario);
    let targets = rests
        .iter()
        .enumerate()
        .map(|(k, &rest)| {
            let (state, _) = rig.state_at(rest);
            let g = state.geometry(&rig.model);
            let position_mm = axis
                .point_of_gaze(g.c.coords.into(), g.axis.into_inner().into(), 0.0)
                .unwrap_or([f64::NAN; 3]);
            let times: Vec<f64> = (0..frames)
                .map(|i| rest + 0.2 * (i as f64 / (frames.max(2) - 1) as f64 - 0.5))
                .collect();
            (
                Target {
                    name: format!("t{}", k + 1),
                    position_mm,
                    images: (0..frames).map(|i| format!("t{}_{i}.pgm", k + 1)).collect(),
                },
                times,
            )
        })
        .collect::<Vec<_>>();
    Ok(SubjectScene {
        rig,
        times_s: targets.iter().map(|(_, t)| t.clone()).collect(),
        targets: Targets {
            targets: targets.into_iter().map(|(t, _)| t).collect(),
        },
    })
}
