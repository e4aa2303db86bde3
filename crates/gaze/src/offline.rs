//! Offline solving: the detector's offline JSON lines of both cameras in, one gaze line per
//! frame out.
//!
//! Input: either two files of `detector detect` lines (`--left`, `--right`, paired line by
//! line), or on standard input one line per frame holding both, `{"left": {...}, "right":
//! {...}}`, each a `detector detect` line (fields `pupil`, `glints`, `glints_missing`,
//! `torsion`; others such as `image` are carried or ignored).

use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};

use messages::{CameraId, FrameStamp, Glint, Missing, MissingReason, Pupil, TorsionSample};

use crate::solve::{Solution, Solver};

/// One camera's `detector detect` line, as far as the solver reads it.
#[derive(Clone, Debug, Deserialize)]
pub struct DetectorLine {
    #[serde(default)]
    pub image: Option<String>,
    pub pupil: Missing<Pupil>,
    pub glints: Vec<Glint>,
    #[serde(default)]
    pub glints_missing: Option<MissingReason>,
    pub torsion: Missing<TorsionSample>,
}

#[derive(Deserialize)]
struct StereoLine {
    left: DetectorLine,
    right: DetectorLine,
}

impl DetectorLine {
    pub fn features(&self, camera: CameraId, frame_id: u64) -> messages::Features {
        messages::Features {
            camera,
            stamp: FrameStamp {
                frame_id,
                ..FrameStamp::default()
            },
            produced_ns: 0,
            processing_ns: 0,
            calibration_id: Default::default(),
            pupil: self.pupil.clone(),
            glints: self.glints.clone(),
            glints_missing: self.glints_missing,
            torsion: self.torsion.clone(),
            reference_epoch: 0,
        }
    }
}

/// One output line.
#[derive(Serialize)]
struct GazeLine<'a> {
    frame: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    left_image: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    right_image: Option<&'a str>,
    #[serde(flatten)]
    result: GazeResult,
}

#[derive(Serialize)]
#[serde(rename_all = "snake_case")]
enum GazeResult {
    Pose(Box<PoseLine>),
    Missing(MissingReason),
}

#[derive(Serialize)]
struct PoseLine {
    cornea_centre_mm: [f64; 3],
    pupil_centre_mm: [f64; 3],
    rotation_centre_mm: [f64; 3],
    optic_axis: [f64; 3],
    torsion_deg: f64,
    tumour_mm: [f64; 3],
    tumour_displacement_mm: f64,
    rotation_deg: f64,
    uncertainty: messages::PoseUncertainty,
    m2_condition: f64,
    plane_angle_deg: f64,
    confidence: f32,
    /// With a subject calibration: the line of sight (unit, world) through the cornea's centre.
    #[serde(skip_serializing_if = "Option::is_none")]
    visual_axis: Option<[f64; 3]>,
}

fn pose_line(
    s: &Solution,
    confidence: f32,
    visual: Option<calibration::subject::VisualAxis>,
) -> PoseLine {
    let arr = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
    PoseLine {
        cornea_centre_mm: arr(&s.pose.cornea_centre),
        pupil_centre_mm: arr(&s.pose.pupil_centre),
        rotation_centre_mm: arr(&s.pose.rotation_centre),
        optic_axis: arr(&s.pose.optic_axis),
        torsion_deg: s.pose.torsion_deg,
        tumour_mm: arr(&s.pose.tumour),
        tumour_displacement_mm: s.tumour_displacement_mm,
        rotation_deg: s.rotation_deg,
        uncertainty: s.uncertainty,
        m2_condition: s.linear.m2_condition,
        plane_angle_deg: s.linear.plane_angle_deg,
        confidence,
        visual_axis: visual.map(|v| v.direction(arr(&s.pose.optic_axis))),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error("{name}: line {line}")]
    Read {
        name: String,
        line: usize,
        #[source]
        source: std::io::Error,
    },
    #[error("{name}: line {line}")]
    Parse {
        name: String,
        line: usize,
        #[source]
        source: serde_json::Error,
    },
    #[error("{left} and {right} have different numbers of lines (one ends after {lines})")]
    Uneven {
        left: String,
        right: String,
        lines: usize,
    },
    #[error("writing the results")]
    Write(#[from] std::io::Error),
    #[error("writing the results")]
    Json(#[from] serde_json::Error),
}

fn read_error(name: &str, n: usize) -> impl FnOnce(std::io::Error) -> OfflineError + '_ {
    move |source| OfflineError::Read {
        name: name.to_owned(),
        line: n + 1,
        source,
    }
}

fn parse_error(name: &str, n: usize) -> impl FnOnce(serde_json::Error) -> OfflineError + '_ {
    move |source| OfflineError::Parse {
        name: name.to_owned(),
        line: n + 1,
        source,
    }
}

/// Solves one frame and writes its line.
pub fn write_frame(
    solver: &mut Solver,
    frame: u64,
    left: &DetectorLine,
    right: &DetectorLine,
    out: &mut dyn Write,
) -> Result<(), OfflineError> {
    let l = left.features(CameraId::Left, frame);
    let r = right.features(CameraId::Right, frame);
    let result = match solver.solve(&l, &r) {
        Ok((solution, confidence)) => GazeResult::Pose(Box::new(pose_line(
            &solution,
            confidence,
            solver.visual_axis(),
        ))),
        Err(reason) => GazeResult::Missing(reason),
    };
    let line = GazeLine {
        frame,
        left_image: left.image.as_deref(),
        right_image: right.image.as_deref(),
        result,
    };
    serde_json::to_writer(&mut *out, &line)?;
    out.write_all(b"\n")?;
    solver.learn();
    Ok(())
}

/// Stereo lines (`{"left": ..., "right": ...}`) from `input`; `name` for errors.
pub fn run_stereo(
    solver: &mut Solver,
    input: &mut dyn BufRead,
    name: &str,
    out: &mut dyn Write,
) -> Result<u64, OfflineError> {
    let mut frames = 0;
    for (n, line) in input.lines().enumerate() {
        let line = line.map_err(read_error(name, n))?;
        if line.trim().is_empty() {
            continue;
        }
        let stereo: StereoLine = serde_json::from_str(&line).map_err(parse_error(name, n))?;
        write_frame(solver, n as u64, &stereo.left, &stereo.right, out)?;
        frames += 1;
    }
    out.flush()?;
    Ok(frames)
}

/// Two files of detector lines, paired line by line.
pub fn run_pair(
    solver: &mut Solver,
    left: (&mut dyn BufRead, &str),
    right: (&mut dyn BufRead, &str),
    out: &mut dyn Write,
) -> Result<u64, OfflineError> {
    let parse = |line: std::io::Result<String>,
                 name: &str,
                 n: usize|
     -> Result<DetectorLine, OfflineError> {
        let line = line.map_err(read_error(name, n))?;
        serde_json::from_str(&line).map_err(parse_error(name, n))
    };
    let (mut l, mut r) = (left.0.lines(), right.0.lines());
    let mut n = 0;
    loop {
        match (l.next(), r.next()) {
            (None, None) => break,
            (Some(a), Some(b)) => {
                let a = parse(a, left.1, n)?;
                let b = parse(b, right.1, n)?;
                write_frame(solver, n as u64, &a, &b, out)?;
            }
            (Some(_), None) | (None, Some(_)) => {
                return Err(OfflineError::Uneven {
                    left: left.1.to_owned(),
                    right: right.1.to_owned(),
                    lines: n,
                });
            }
        }
        n += 1;
    }
    out.flush()?;
    Ok(n as u64)
}
