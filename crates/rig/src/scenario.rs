//! Scripted scenarios in a small TOML format (documented in `scenarios/README.md`).
//! A scenario is a pure function of time: the same file and seed give the same eye, frame by
//! frame, in every process (both camera processes evaluate it independently).

use std::path::Path;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::camera::Vec3;
use crate::eye::{EyeState, head_frame, orientation};
use crate::layout::Layout;
use crate::noise::{lattice, value_noise};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub duration_s: f64,
    #[serde(default = "default_layout")]
    pub layout: String,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub fixation: Fixation,
    #[serde(default)]
    pub eye: EyeOptions,
    #[serde(default, rename = "event")]
    pub events: Vec<Event>,
}

fn default_layout() -> String {
    "default".into()
}

/// Options of the eye model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EyeOptions {
    /// Conic constant of the cornea: 0 = sphere, about -0.26 for a real cornea.
    pub cornea_asphericity: f64,
    /// A subject other than the adult model's 7.8 mm and 4.2 mm (R and K).
    pub cornea_radius_mm: Option<f64>,
    pub pupil_to_cornea_centre_mm: Option<f64>,
}

/// Fixational eye movements, always present.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Fixation {
    /// Slow drift amplitude (degrees, correlated over about two seconds).
    pub drift_deg: f64,
    /// Tremor amplitude (degrees, ~90 Hz).
    pub tremor_deg: f64,
    /// Mean time between microsaccades; 0 = none.
    pub microsaccade_interval_s: f64,
    pub microsaccade_deg: f64,
    pub pupil_radius_mm: f64,
}

impl Default for Fixation {
    fn default() -> Self {
        Fixation {
            drift_deg: 0.1,
            tremor_deg: 0.005,
            microsaccade_interval_s: 1.5,
            microsaccade_deg: 0.3,
            pupil_radius_mm: 2.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Event {
    /// A saccade on the main sequence to (yaw, pitch); back again after `hold_s` if given.
    Saccade {
        at_s: f64,
        yaw_deg: f64,
        #[serde(default)]
        pitch_deg: f64,
        hold_s: Option<f64>,
    },
    /// A slow excursion out to (yaw, pitch) and back (raised cosine).
    Excursion {
        at_s: f64,
        duration_s: f64,
        yaw_deg: f64,
        #[serde(default)]
        pitch_deg: f64,
    },
    /// Smooth pursuit: a sinusoid of the given amplitude and period.
    Pursuit {
        from_s: f64,
        to_s: f64,
        yaw_deg: f64,
        #[serde(default)]
        pitch_deg: f64,
        period_s: f64,
    },
    /// A blink of the given duration (closing 30 %, closed 10 %, opening 60 %).
    Blink { at_s: f64, duration_s: f64 },
    /// Lids partly closed (0 open .. 1 closed) between the two times, 100 ms ramps.
    Lids {
        from_s: f64,
        to_s: f64,
        closure: f64,
    },
    /// Head translation, linear from `from_s` to `to_s`, held after.
    Head {
        from_s: f64,
        to_s: f64,
        shift_mm: [f64; 3],
    },
    /// Torsion, linear to `deg` from `from_s` to `to_s`, held after.
    Torsion { from_s: f64, to_s: f64, deg: f64 },
    /// Pupil radius, linear to `radius_mm`, held after.
    Pupil {
        from_s: f64,
        to_s: f64,
        radius_mm: f64,
    },
}

/// What the eye is doing, for ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Open,
    Closing,
    Closed,
    Opening,
    Saccade,
}

/// Main sequence: duration of a saccade of `amplitude_deg`.
pub fn saccade_duration_s(amplitude_deg: f64) -> f64 {
    (2.2 * amplitude_deg.abs() + 21.0) / 1000.0
}

/// Minimum-jerk position profile 0..1.
fn profile(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

fn ramp(t: f64, from: f64, to: f64) -> f64 {
    if to <= from {
        return if t >= from { 1.0 } else { 0.0 };
    }
    ((t - from) / (to - from)).clamp(0.0, 1.0)
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}")]
    Parse {
        file: String,
        line: usize,
        message: String,
    },
    #[error("unknown scenario {0:?}: give a built-in name ({names}) or a .toml file", names = BUILT_IN.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "))]
    Unknown(String),
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
}

/// The scenarios shipped with the rig.
pub const BUILT_IN: &[(&str, &str)] = &[
    ("treatment", include_str!("../scenarios/treatment.toml")),
    ("fixation", include_str!("../scenarios/fixation.toml")),
    ("saccades", include_str!("../scenarios/saccades.toml")),
    ("blinks", include_str!("../scenarios/blinks.toml")),
    ("pursuit", include_str!("../scenarios/pursuit.toml")),
    ("half_closed", include_str!("../scenarios/half_closed.toml")),
    ("head_shift", include_str!("../scenarios/head_shift.toml")),
    ("torsion", include_str!("../scenarios/torsion.toml")),
    ("dilation", include_str!("../scenarios/dilation.toml")),
];

impl Scenario {
    /// A built-in scenario by name, or a scenario file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some((_, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Scenario::parse(text, name_or_path);
        }
        if name_or_path.ends_with(".toml") {
            let text = std::fs::read_to_string(Path::new(name_or_path)).map_err(|source| {
                ScenarioError::Read {
                    file: name_or_path.to_owned(),
                    source,
                }
            })?;
            return Scenario::parse(&text, name_or_path);
        }
        Err(ScenarioError::Unknown(name_or_path.to_owned()))
    }

    pub fn parse(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| {
            let (line, message) = calibration::toml_error_at(text, &e);
            ScenarioError::Parse {
                file: file.to_owned(),
                line,
                message,
            }
        })?;
        scenario.check(file)?;
        Ok(scenario)
    }

    /// The checks of a parsed scenario, for one built in code too; `file` names it.
    pub fn check(&self, file: &str) -> Result<(), ScenarioError> {
        if !(self.duration_s > 0.0) {
            return Err(ScenarioError::Invalid {
                file: file.to_owned(),
                message: "duration_s must be positive".into(),
            });
        }
        // The pupil must lie inside the cornea, the cornea be an eye's.
        let r = self.eye.cornea_radius_mm.unwrap_or(7.8);
        let k = self.eye.pupil_to_cornea_centre_mm.unwrap_or(4.2);
        if !(6.5..=9.0).contains(&r) || !(3.0..=5.5).contains(&k) {
            return Err(ScenarioError::Invalid {
                file: file.to_owned(),
                message: format!(
                    "[eye] cornea_radius_mm {r} must be within 6.5..9.0 and \
                     pupil_to_cornea_centre_mm {k} within 3.0..5.5"
                ),
            });
        }
        if Layout::named(&self.layout).is_none() {
            return Err(ScenarioError::Invalid {
                file: file.to_owned(),
                message: format!("layout {:?} is not one of {:?}", self.layout, Layout::NAMES),
            });
        }
        Ok(())
    }

    pub fn layout(&self) -> Layout {
        // Checked when parsed.
        Layout::named(&self.layout).unwrap_or_else(|| unreachable!("layout checked at parse"))
    }

    /// Microsaccade pair j: out at `out_s` by (yaw, pitch), back at `back_s`, so the pairs
    /// never accumulate into a walk.
    fn microsaccade_pair(&self, j: i64) -> (f64, f64, f64, f64) {
        let f = &self.fixation;
        let period = 2.0 * f.microsaccade_interval_s;
        let out = (j as f64 + 0.5 + 0.3 * lattice(self.seed ^ 0x51, j)) * period;
        let back = out + f.microsaccade_interval_s * (0.75 + 0.25 * lattice(self.seed ^ 0x54, j));
        let angle = std::f64::consts::PI * lattice(self.seed ^ 0x52, j);
        let a = f.microsaccade_deg * (0.6 + 0.4 * lattice(self.seed ^ 0x53, j).abs());
        (out, back, a * angle.cos(), a * angle.sin())
    }

    /// Gaze (yaw, pitch) from the primary direction, degrees, and whether a saccade of at
    /// least 1° is in flight.
    fn gaze_at(&self, t: f64) -> (f64, f64, bool) {
        let f = &self.fixation;
        let mut yaw = f.drift_deg * value_noise(self.seed ^ 1, t / 2.0);
        let mut pitch = f.drift_deg * value_noise(self.seed ^ 2, t / 2.0);
        yaw += f.tremor_deg * value_noise(self.seed ^ 3, t * 90.0);
        pitch += f.tremor_deg * value_noise(self.seed ^ 4, t * 90.0);
        if f.microsaccade_interval_s > 0.0 {
            let j_now = (t / (2.0 * f.microsaccade_interval_s)).floor() as i64;
            for j in (j_now - 2).max(0)..=j_now + 1 {
                let (out, back, dy, dp) = self.microsaccade_pair(j);
                let d = saccade_duration_s(dy.hypot(dp));
                let on = profile((t - out) / d) - profile((t - back) / d);
                yaw += dy * on;
                pitch += dp * on;
            }
        }
        let mut saccading = false;
        for event in &self.events {
            match *event {
                Event::Saccade {
                    at_s,
                    yaw_deg,
                    pitch_deg,
                    hold_s,
                } => {
                    let amplitude = yaw_deg.hypot(pitch_deg);
                    let d = saccade_duration_s(amplitude);
                    let mut s = profile((t - at_s) / d);
                    let mut in_flight = (at_s..at_s + d).contains(&t);
                    if let Some(hold) = hold_s {
                        let back = at_s + d + hold;
                        s -= profile((t - back) / d);
                        in_flight |= (back..back + d).contains(&t);
                    }
                    yaw += yaw_deg * s;
                    pitch += pitch_deg * s;
                    saccading |= in_flight && amplitude >= 1.0;
                }
                Event::Excursion {
                    at_s,
                    duration_s,
                    yaw_deg,
                    pitch_deg,
                } => {
                    let tau = ramp(t, at_s, at_s + duration_s);
                    let s = 0.5 * (1.0 - (std::f64::consts::TAU * tau).cos());
                    yaw += yaw_deg * s;
                    pitch += pitch_deg * s;
                }
                Event::Pursuit {
                    from_s,
                    to_s,
                    yaw_deg,
                    pitch_deg,
                    period_s,
                } if (from_s..to_s).contains(&t) => {
                    let s = (std::f64::consts::TAU * (t - from_s) / period_s).sin();
                    yaw += yaw_deg * s;
                    pitch += pitch_deg * s;
                }
                _ => {}
            }
        }
        (yaw, pitch, saccading)
    }

    fn lids_at(&self, t: f64) -> (f64, Option<Phase>) {
        let mut closure: f64 = 0.0;
        let mut phase = None;
        for event in &self.events {
            match *event {
                Event::Blink { at_s, duration_s } => {
                    let u = (t - at_s) / duration_s;
                    if (0.0..1.0).contains(&u) {
                        let (c, p) = if u < 0.3 {
                            (profile(u / 0.3), Phase::Closing)
                        } else if u < 0.4 {
                            (1.0, Phase::Closed)
                        } else {
                            (1.0 - profile((u - 0.4) / 0.6), Phase::Opening)
                        };
                        let p = if c >= 0.95 { Phase::Closed } else { p };
                        closure = closure.max(c);
                        phase = Some(p);
                    }
                }
                Event::Lids {
                    from_s,
                    to_s,
                    closure: level,
                } => {
                    let up = ramp(t, from_s, from_s + 0.1) * (1.0 - ramp(t, to_s, to_s + 0.1));
                    closure = closure.max(level * up);
                }
                _ => {}
            }
        }
        (closure, phase)
    }

    /// The eye at scenario time `t_s` (wrapped into the scenario's duration).
    pub fn state_at(&self, layout: &Layout, t_s: f64) -> (EyeState, Phase) {
        let t = t_s.rem_euclid(self.duration_s);
        let mut shift = Vec3::zeros();
        let mut torsion = 0.0;
        let mut pupil = self.fixation.pupil_radius_mm;
        for event in &self.events {
            match *event {
                Event::Head {
                    from_s,
                    to_s,
                    shift_mm,
                } => shift += Vec3::from(shift_mm) * ramp(t, from_s, to_s),
                Event::Torsion { from_s, to_s, deg } => torsion += deg * ramp(t, from_s, to_s),
                Event::Pupil {
                    from_s,
                    to_s,
                    radius_mm,
                } => {
                    let r = ramp(t, from_s, to_s);
                    if r > 0.0 {
                        pupil += (radius_mm - pupil) * r;
                    }
                }
                _ => {}
            }
        }
        let d: Point3<f64> = layout.eye_centre + shift;
        // The head (and the lids) move with the translation; the fixation light does not.
        let head = head_frame(&layout.eye_centre, &layout.fixation);
        let (yaw, pitch, saccading) = self.gaze_at(t);
        let (closure, lid_phase) = self.lids_at(t);
        let phase = lid_phase.unwrap_or(if saccading {
            Phase::Saccade
        } else {
            Phase::Open
        });
        let state = EyeState {
            rotation_centre: d,
            orientation: orientation(&head, yaw, pitch, torsion),
            head,
            pupil_radius_mm: pupil,
            lid_closure: closure,
            torsion_deg: torsion,
        };
        (state, phase)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_scenario_parses() {
        for (name, _) in BUILT_IN {
            let s = Scenario::load(name).unwrap();
            assert_eq!(&s.name, name);
        }
    }

    #[test]
    fn unknown_fields_and_names_are_refused() {
        let e = Scenario::parse("name = \"x\"\nduration_s = 1\n[[event]]\nkind = \"blink\"\nat_s = 1\nduration_s = 0.2\nspeed = 3\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("x.toml:"), "{e}");
        assert!(Scenario::load("nope").is_err());
    }

    #[test]
    fn saccades_follow_the_main_sequence() {
        let s = Scenario::parse("name = \"s\"\nduration_s = 10\n[fixation]\ndrift_deg = 0\ntremor_deg = 0\nmicrosaccade_interval_s = 0\n[[event]]\nkind = \"saccade\"\nat_s = 1\nyaw_deg = 15\n", "s").unwrap();
        let layout = s.layout();
        let axis = |t: f64| s.state_at(&layout, t).0.orientation * Vec3::z();
        let dt = 1e-4;
        let peak = (0..1000)
            .map(|i| 1.0 + i as f64 * 1e-4)
            .map(|t| axis(t).angle(&axis(t + dt)).to_degrees() / dt)
            .fold(0.0, f64::max);
        // 1.875 A / D for a minimum-jerk profile: 15° in 54 ms -> ~521 °/s.
        assert!(
            (peak - 1.875 * 15.0 / saccade_duration_s(15.0)).abs() < 5.0,
            "{peak}"
        );
        assert!((axis(0.5).angle(&axis(2.0)).to_degrees() - 15.0).abs() < 1e-6);
        assert_eq!(s.state_at(&layout, 1.02).1, Phase::Saccade);
    }

    #[test]
    fn fixation_stays_within_physiological_amplitudes() {
        let s = Scenario::load("fixation").unwrap();
        let layout = s.layout();
        let primary = s.state_at(&layout, 0.0).0.head * Vec3::z();
        let worst = (0..6000)
            .map(|i| {
                (s.state_at(&layout, i as f64 * 0.01).0.orientation * Vec3::z())
                    .angle(&primary)
                    .to_degrees()
            })
            .fold(0.0, f64::max);
        assert!(worst < 1.0, "{worst}");
    }

    #[test]
    fn blinks_close_the_lids() {
        let s = Scenario::load("blinks").unwrap();
        let layout = s.layout();
        let (closed, phase) = (0..2000)
            .map(|i| s.state_at(&layout, i as f64 * 0.005))
            .map(|(st, p)| (st.lid_closure, p))
            .fold(
                (0.0, Phase::Open),
                |acc, x| if x.0 > acc.0 { x } else { acc },
            );
        assert!(closed > 0.99);
        assert_eq!(phase, Phase::Closed);
    }
}
