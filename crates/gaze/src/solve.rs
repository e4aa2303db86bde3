//! One stereo frame's features to a gaze sample: the linear solution, the refined model
//! started from it, the pose, first-order uncertainty from the detectors' pixel covariances,
//! and a reason whenever there is no pose.

use nalgebra::{Matrix3, Rotation3, SMatrix, Unit};

use calibration::Calibration;
use messages::{
    CalibrationId, Conditioning, EyePose, Features, Gaze, GazeSource, Missing, MissingReason,
    PlanId, PoseUncertainty, TorsionSample,
};

use crate::pairing::Paired;
use crate::pose::{
    EyeConstants, Pose, angle_difference_deg, fick_angles, head_frame, image_iris_rotation_deg,
    orientation, pose,
};
use crate::refine::{
    CONTOUR_POINTS, CameraEvidence, EyeOptics, POPULATION_SIGMA_MM, Refined, estimate_optics,
    refine, spread,
};
use crate::sigma::radial_sigma;
use crate::stereo::{
    LinearFailure, LinearSolution, RigGeometry, StereoObservation, Vec3, solve_linear,
};

/// When the solver fits the refined model: a refined sample costs ~0.32 ms against the linear
/// method's 0.07 ms, on the gating path, and the linear method is as good as the bounds need
/// where its two planes meet at a clear angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refine {
    Never,
    Always,
    /// When the linear solution's planes meet at less than this angle.
    Below {
        plane_angle_deg: f64,
    },
}

/// Share of the predicted false torsion taken as the model's uncertainty.
const OBLIQUE_MODEL_SHARE: f64 = 0.1;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    pub eye: EyeConstants,
    /// The tumour in eye coordinates (pose.rs), from the treatment plan.
    pub tumour_eye_mm: Vec3,
    /// Below this angle between the two optic-axis planes the linear method's axis would be
    /// the noise's: without a refined solution the sample is refused as degenerate.
    pub min_plane_angle_deg: f64,
    /// When to fit the refined model (refine.rs), published when it converges.
    pub refine: Refine,
    pub optics: EyeOptics,
    /// Estimate R and K over favourable samples when the calibration has no subject's.
    pub estimate_optics: Option<OpticsWindow>,
    /// The plan `tumour_eye_mm` came from, carried by every sample.
    pub plan_id: PlanId,
}

/// The subject's R and K measured where the two cameras' planes fix the axis, for the
/// refined model where they do not (docs/design.md §1: the thesis layout's fixation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpticsWindow {
    /// Favourable: the linear planes meet at least at this angle.
    pub min_plane_angle_deg: f64,
    /// The favourable samples of one frame in this many are fitted (a fit costs about 0.25 ms).
    pub every: u32,
    /// The median of the last `len` estimates is used once `min` are in.
    pub len: usize,
    pub min: usize,
    /// An estimate is kept when both its sigmas are below this (mm).
    pub max_sigma_mm: f64,
}

impl Default for OpticsWindow {
    fn default() -> Self {
        OpticsWindow {
            min_plane_angle_deg: 20.0,
            every: 4,
            len: 256,
            min: 16,
            max_sigma_mm: 0.2,
        }
    }
}

/// Where the refined model's R, K and n come from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OpticsSource {
    /// The calibration's `[eye]` (a subject calibration).
    Calibration,
    /// The adult defaults: no subject calibration, too few favourable samples yet.
    Defaults,
    /// The median of this many estimates on favourable samples.
    Window(usize),
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            eye: EyeConstants::default(),
            // Near the posterior pole, off the axis, so that torsion moves it.
            tumour_eye_mm: Vec3::new(3.0, -2.0, -10.0),
            min_plane_angle_deg: 2.0,
            refine: Refine::Below {
                plane_angle_deg: 10.0,
            },
            optics: EyeOptics::default(),
            estimate_optics: Some(OpticsWindow::default()),
            plan_id: PlanId::default(),
        }
    }
}

impl Settings {
    /// The default settings, aimed at a treatment plan's tumour.
    pub fn for_plan(plan: &calibration::plan::Plan) -> Settings {
        Settings {
            tumour_eye_mm: Vec3::from(plan.tumour_eye_mm),
            plan_id: plan.id(),
            ..Settings::default()
        }
    }
}

/// The reference the pose is written against (pose.rs): taken at the first valid sample
/// and again after an operator's SetReference.
#[derive(Clone, Copy, Debug)]
struct Reference {
    head: Rotation3<f64>,
    /// The eye's orientation at the reference (the head frame turned by its torsion).
    orientation: Rotation3<f64>,
    tumour: Vec3,
    /// The reference tumour position's own covariance: part of every displacement's.
    tumour_cov: Option<Matrix3<f64>>,
}

/// A measured pixel with its covariance (px²: xx, xy, yy).
#[derive(Clone, Copy, Debug)]
struct Measured {
    px: [f64; 2],
    cov: [f64; 3],
}

/// Undistorted pupil centres and glints with their covariances, the torsion, the confidence.
struct Inputs {
    pupils: [Measured; 2],
    glints: [Vec<(usize, Measured)>; 2],
    /// Each camera's torsion against its detector's reference, as measured in its image.
    torsion: [Option<TorsionSample>; 2],
    confidence: f32,
}

pub struct Solver {
    rig: RigGeometry,
    /// The real lenses, for the pupil contour's points (the detector reports them distorted).
    lenses: [calibration::CameraCalibration; 2],
    settings: Settings,
    calibration_id: CalibrationId,
    reference: Option<Reference>,
    /// The reference epoch of the features the reference was taken from.
    epoch: u64,
    /// The arbiter's newest announced epoch.
    announced: u64,
    optics_source: OpticsSource,
    /// Estimates of (R, K) on favourable samples, newest last.
    optics_estimates: std::collections::VecDeque<[f64; 2]>,
    /// A favourable sample's evidence, for [`Solver::learn`] after it is published.
    pending: Option<(LinearSolution, [CameraEvidence; 2])>,
    /// The subject's visual axis, when a subject calibration gave it (point of gaze only).
    visual_axis: Option<calibration::subject::VisualAxis>,
}

/// Which model gave the published pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Linear,
    Refined,
}

/// A solved sample before it becomes a message.
#[derive(Clone, Copy, Debug)]
pub struct Solution {
    /// Always computed: its conditioning describes the geometry.
    pub linear: LinearSolution,
    /// The refined model's fit, when it converged.
    pub refined: Option<Refined>,
    pub method: Method,
    pub pose: Pose,
    pub uncertainty: PoseUncertainty,
    pub tumour_displacement_mm: f64,
    pub rotation_deg: f64,
}

fn inputs(left: &Features, right: &Features) -> Result<Inputs, MissingReason> {
    let mut confidence = 1.0f32;
    let mut pupil = |f: &Features| match &f.pupil {
        Missing::Found(p) => {
            confidence = confidence.min(p.confidence);
            Ok(Measured {
                px: p.undistorted_centre_px,
                cov: p.centre_cov_px2,
            })
        }
        Missing::Missing(reason) => Err(*reason),
    };
    let pupils = [pupil(left)?, pupil(right)?];
    let glints = [left, right].map(|f| {
        f.glints
            .iter()
            .map(|g| {
                (
                    usize::from(g.led),
                    Measured {
                        px: g.undistorted_centre_px,
                        cov: g.centre_cov_px2,
                    },
                )
            })
            .collect::<Vec<_>>()
    });
    for f in [left, right] {
        for g in &f.glints {
            confidence = confidence.min(g.confidence);
        }
    }
    let torsion = [
        left.torsion.found().copied(),
        right.torsion.found().copied(),
    ];
    if torsion.iter().all(Option::is_none) {
        return Err(match &left.torsion {
            Missing::Missing(reason) => *reason,
            Missing::Found(_) => MissingReason::NoReference,
        });
    }
    Ok(Inputs {
        pupils,
        glints,
        torsion,
        confidence,
    })
}

/// Inverse-variance mean of the cameras' torsion values (degrees, sigma); (mean, sigma).
fn fuse_torsion(samples: &[(f64, f64)]) -> (f64, f64) {
    let weights: Vec<f64> = samples
        .iter()
        .map(|(_, sigma)| 1.0 / sigma.max(1e-3).powi(2))
        .collect();
    let total: f64 = weights.iter().sum();
    let mean = samples
        .iter()
        .zip(&weights)
        .map(|((t, _), w)| t * w)
        .sum::<f64>()
        / total;
    (mean, total.sqrt().recip())
}

fn glint_reason(left: &Features, right: &Features) -> MissingReason {
    left.glints_missing
        .or(right.glints_missing)
        .unwrap_or(MissingReason::OneGlint)
}

/// The flat list of measured pixels (pupils first, then glints) and the observation they make.
fn observation(inputs: &Inputs, shift: Option<(usize, usize, f64)>) -> StereoObservation {
    let mut k = 0;
    let mut take = |m: &Measured| {
        let mut px = m.px;
        if let Some((index, axis, h)) = shift
            && index == k
        {
            px[axis] += h;
        }
        k += 1;
        px
    };
    let pupil_px = [take(&inputs.pupils[0]), take(&inputs.pupils[1])];
    let glints_px = [0, 1].map(|j| {
        inputs.glints[j]
            .iter()
            .map(|(led, m)| (*led, take(m)))
            .collect()
    });
    StereoObservation {
        pupil_px,
        glints_px,
    }
}

impl Solver {
    pub fn new(calibration: &Calibration, settings: Settings) -> Solver {
        let eye = calibration.eye.map_or(settings.eye, |e| EyeConstants {
            pupil_to_cornea_mm: e.pupil_to_cornea_centre_mm,
            ..settings.eye
        });
        let optics = calibration.eye.map_or(settings.optics, |e| EyeOptics {
            cornea_radius_mm: e.cornea_radius_mm,
            pupil_to_cornea_mm: e.pupil_to_cornea_centre_mm,
            refractive_index: e.refractive_index,
        });
        Solver {
            rig: RigGeometry::new(calibration),
            lenses: [
                calibration.cameras.left.clone(),
                calibration.cameras.right.clone(),
            ],
            settings: Settings {
                eye,
                optics,
                estimate_optics: settings
                    .estimate_optics
                    .filter(|_| calibration.eye.is_none()),
                ..settings
            },
            calibration_id: calibration.id(),
            reference: None,
            epoch: 0,
            announced: 0,
            optics_source: if calibration.eye.is_some() {
                OpticsSource::Calibration
            } else {
                OpticsSource::Defaults
            },
            optics_estimates: Default::default(),
            pending: None,
            visual_axis: calibration.subject,
        }
    }

    /// The subject's visual axis offset, if the calibration has one.
    pub fn visual_axis(&self) -> Option<calibration::subject::VisualAxis> {
        self.visual_axis
    }

    /// The R, K and n the refined model uses now, and where they come from.
    pub fn optics(&self) -> (EyeOptics, OpticsSource) {
        (self.settings.optics, self.optics_source)
    }

    /// Whether this sample is one to learn the optics from: a favourable one whose frame id
    /// is a multiple of `every`. By frame, not by a count of samples: a pair the live run
    /// lost to timing (and a re-processing does not) changes no other frame's choice.
    fn wants_optics(&self, linear: &LinearSolution, frame_id: u64) -> bool {
        let Some(window) = self.settings.estimate_optics else {
            return false;
        };
        linear.plane_angle_deg >= window.min_plane_angle_deg
            && frame_id.is_multiple_of(u64::from(window.every.max(1)))
    }

    /// Fits R and K on the last favourable sample [`Solver::solve`] kept, if any; once
    /// enough estimates are in, their median replaces the optics in use. Off the gating
    /// path: a fit with the optics free costs about 0.25 ms, so the node calls it after
    /// publishing the sample.
    pub fn learn(&mut self) {
        let Some((linear, evidence)) = self.pending.take() else {
            return;
        };
        let Some(window) = self.settings.estimate_optics else {
            return;
        };
        let Ok(fit) = estimate_optics(
            &self.rig,
            self.settings.optics,
            &linear.cornea_centre,
            &evidence,
        ) else {
            return;
        };
        if fit.sigma_mm.iter().any(|s| !(*s < window.max_sigma_mm)) {
            return;
        }
        if self.optics_estimates.len() == window.len {
            self.optics_estimates.pop_front();
        }
        self.optics_estimates
            .push_back([fit.cornea_radius_mm, fit.pupil_to_cornea_mm]);
        let n = self.optics_estimates.len();
        if n < window.min {
            return;
        }
        let median = |k: usize| {
            let mut v: Vec<f64> = self.optics_estimates.iter().map(|e| e[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        self.settings.optics.cornea_radius_mm = median(0);
        self.settings.optics.pupil_to_cornea_mm = median(1);
        self.settings.eye.pupil_to_cornea_mm = self.settings.optics.pupil_to_cornea_mm;
        self.optics_source = OpticsSource::Window(n);
    }

    /// The next valid sample becomes the reference (the operator's SetReference).
    pub fn retake_reference(&mut self) {
        self.reference = None;
    }

    /// A gaze message for what pairing decided about one frame.
    pub fn gaze(&mut self, paired: &Paired, now_ns: i64) -> Gaze {
        let (stamp, features_id) = match paired {
            Paired::Stereo { left, .. } => (left.stamp, left.calibration_id),
            Paired::Alone(f) => (f.stamp, f.calibration_id),
        };
        let leds = self.rig.leds.len();
        let mut epoch = 0;
        let solved = match paired {
            // More glints than LEDs is no camera's: refused before any work (the refined
            // model's cost grows with the square of the glints).
            Paired::Stereo { left, right }
                if left.glints.len() > leds || right.glints.len() > leds =>
            {
                Err(MissingReason::BadInput)
            }
            Paired::Stereo { left, right } => {
                // The arbiter's newest epoch, once both cameras measure against it,
                // re-bases; a sample says its epoch only when both cameras and this
                // reference share it (else 0, and the arbiter inhibits). A restarted solver
                // never adopts an epoch it did not see announced.
                let common =
                    (left.reference_epoch == right.reference_epoch).then_some(left.reference_epoch);
                if common == Some(self.announced) && self.epoch != self.announced {
                    self.retake_reference();
                    self.epoch = self.announced;
                }
                if common == Some(self.epoch) {
                    epoch = self.epoch;
                }
                self.solve(left, right)
            }
            Paired::Alone(_) => Err(MissingReason::NoStereo),
        };
        let (pose, confidence) = match solved {
            Ok((solution, confidence)) => (Ok(self.message_pose(&solution)), confidence),
            Err(reason) => (Err(reason), 0.0),
        };
        Gaze {
            stamp,
            produced_ns: now_ns,
            // The features' id: the arbiter refuses a sample whose inputs came from another
            // calibration than the one it holds; ours is checked at start.
            calibration_id: if features_id == CalibrationId::default() {
                self.calibration_id
            } else {
                features_id
            },
            plan_id: self.settings.plan_id,
            source: GazeSource::Stereo,
            pose,
            confidence,
            reference_epoch: epoch,
            optics_calibrated: self.optics_calibrated(),
        }
    }

    /// The arbiter announced a new reference epoch (`reference`, signed by it alone).
    pub fn announce(&mut self, epoch: u64) {
        self.announced = epoch;
    }

    /// Whether R and K are the subject's (calibrated, or learnt on favourable samples).
    pub fn optics_calibrated(&self) -> bool {
        !matches!(self.optics_source, OpticsSource::Defaults)
    }

    fn message_pose(&self, s: &Solution) -> EyePose {
        let arr = |v: &Vec3| [v.x, v.y, v.z];
        EyePose {
            cornea_centre_mm: arr(&s.pose.cornea_centre),
            pupil_centre_mm: arr(&s.pose.pupil_centre),
            rotation_centre_mm: arr(&s.pose.rotation_centre),
            optic_axis: arr(&s.pose.optic_axis),
            torsion_deg: s.pose.torsion_deg,
            tumour_mm: arr(&s.pose.tumour),
            tumour_displacement_mm: Some(s.tumour_displacement_mm),
            rotation_deg: Some(s.rotation_deg),
            uncertainty: s.uncertainty,
            conditioning: Conditioning {
                m2_condition: s.linear.m2_condition,
                plane_angle_deg: s.linear.plane_angle_deg,
                degenerate: false,
            },
        }
    }

    /// The stereo solution of one frame and its confidence, or why there is none.
    pub fn solve(
        &mut self,
        left: &Features,
        right: &Features,
    ) -> Result<(Solution, f32), MissingReason> {
        let inputs = inputs(left, right)?;
        let linear = solve_linear(&self.rig, &observation(&inputs, None)).map_err(|f| match f {
            LinearFailure::TooFewGlints => glint_reason(left, right),
        })?;
        let wanted = match self.settings.refine {
            Refine::Never => false,
            Refine::Always => true,
            Refine::Below { plane_angle_deg } => linear.plane_angle_deg < plane_angle_deg,
        };
        let learning = self.wants_optics(&linear, left.stamp.frame_id);
        let evidence = (wanted || learning).then(|| self.evidence(left, right, &inputs));
        if learning {
            self.pending = evidence.clone().map(|e| (linear, e));
        }
        let refined = match evidence.as_ref().filter(|_| wanted) {
            Some(evidence) => refine(
                &self.rig,
                self.settings.optics,
                &linear.cornea_centre,
                evidence,
            )
            .ok(),
            None => None,
        };
        let (method, chosen) = match &refined {
            Some(r) => (
                Method::Refined,
                LinearSolution {
                    cornea_centre: r.cornea_centre,
                    optic_axis: r.optic_axis,
                    ..linear
                },
            ),
            None if linear.plane_angle_deg >= self.settings.min_plane_angle_deg => {
                (Method::Linear, linear)
            }
            None => return Err(MissingReason::DegenerateGeometry),
        };
        let head = self
            .reference
            .map_or_else(|| head_frame(&chosen.optic_axis), |r| r.head);
        let (torsion, torsion_sigma) = self.eye_torsion(&inputs, &chosen, &head);
        // The reference pose is this sample's, torsion included (the detectors' torsion
        // reference may predate it): its own displacement is zero.
        let reference = *self.reference.get_or_insert_with(|| {
            let p = pose(
                &self.settings.eye,
                &head,
                &self.settings.tumour_eye_mm,
                &chosen.cornea_centre,
                &chosen.optic_axis,
                torsion,
            );
            Reference {
                head,
                orientation: p.orientation,
                tumour: p.tumour,
                tumour_cov: None,
            }
        });
        let solve_pose = |linear: &LinearSolution, torsion: f64| {
            pose(
                &self.settings.eye,
                &reference.head,
                &self.settings.tumour_eye_mm,
                &linear.cornea_centre,
                &linear.optic_axis,
                torsion,
            )
        };
        let pose_now = solve_pose(&chosen, torsion);
        let mut covariances = match &refined {
            Some(r) => refined_covariances(r, &pose_now, torsion_sigma, &solve_pose),
            None => self.propagate(&inputs, &pose_now, torsion_sigma, &solve_pose),
        };
        // The linear method does not use R and K (the glints' planes meet at the corneal
        // centre, the virtual pupil lies on the axis); the refined model does. Until they
        // are the subject's, its sigmas carry the population's spread of both.
        if let (Some(r), Some(evidence), false) =
            (&refined, evidence.as_ref(), self.optics_calibrated())
        {
            for (k, sigma) in POPULATION_SIGMA_MM.iter().enumerate() {
                let mut optics = self.settings.optics;
                match k {
                    0 => optics.cornea_radius_mm += sigma,
                    _ => optics.pupil_to_cornea_mm += sigma,
                }
                // A fit that fails one sigma away is no evidence of a small effect: the
                // sample is not solved.
                let Ok(other) = refine(&self.rig, optics, &linear.cornea_centre, evidence) else {
                    return Err(MissingReason::DegenerateGeometry);
                };
                let moved = LinearSolution {
                    cornea_centre: other.cornea_centre,
                    optic_axis: other.optic_axis,
                    ..linear
                };
                let dc = other.cornea_centre - r.cornea_centre;
                let ds = other.optic_axis.into_inner() - r.optic_axis.into_inner();
                let dt = solve_pose(&moved, torsion).tumour - pose_now.tumour;
                covariances.cornea += dc * dc.transpose();
                covariances.axis += ds * ds.transpose();
                covariances.tumour += dt * dt.transpose();
            }
        }
        // The displacement's covariance adds the reference position's (taken as independent).
        let reference_cov = match self.reference.as_mut() {
            Some(r) => *r.tumour_cov.get_or_insert(covariances.tumour),
            None => covariances.tumour,
        };
        let uncertainty = covariances.published(torsion_sigma, &reference_cov);
        let rotation_deg = (reference.orientation.inverse() * pose_now.orientation)
            .angle()
            .to_degrees();
        Ok((
            Solution {
                linear,
                refined,
                method,
                pose: pose_now,
                uncertainty,
                tumour_displacement_mm: (pose_now.tumour - reference.tumour).norm(),
                rotation_deg,
            },
            inputs.confidence,
        ))
    }

    /// The refined model's evidence: undistorted glints with their sigmas, the pupil contour
    /// undistorted, the ellipse's centre and size for the start.
    fn evidence(&self, left: &Features, right: &Features, inputs: &Inputs) -> [CameraEvidence; 2] {
        [left, right].map(|f| {
            let j = f.camera.index();
            let lens = &self.lenses[j];
            let (contour, semi_major) = match &f.pupil {
                Missing::Found(p) => (
                    // Only the points the fit uses: undistortion is iterative.
                    spread(&p.boundary_px, CONTOUR_POINTS)
                        .iter()
                        .map(|b| lens.undistort_pixel([f64::from(b[0]), f64::from(b[1])]))
                        .collect(),
                    p.ellipse.semi_axes_px[0],
                ),
                Missing::Missing(_) => (Vec::new(), 0.0),
            };
            CameraEvidence {
                glints: inputs.glints[j]
                    .iter()
                    .map(|(led, m)| (*led, m.px, ((m.cov[0] + m.cov[2]) / 2.0).sqrt().max(1e-3)))
                    .collect(),
                contour,
                pupil_centre: inputs.pupils[j].px,
                pupil_semi_major_px: semi_major,
            }
        })
    }

    /// The eye's torsion from the cameras' image-plane measurements: each camera sees the
    /// iris turn by the torsion plus the turn its oblique view adds as the eye rotates
    /// (false torsion), which the geometry predicts and removes.
    fn eye_torsion(
        &self,
        inputs: &Inputs,
        linear: &LinearSolution,
        head: &Rotation3<f64>,
    ) -> (f64, f64) {
        let (yaw, pitch) = fick_angles(head, &linear.optic_axis);
        let turned = orientation(head, yaw, pitch, 0.0);
        let p = linear.cornea_centre
            + linear.optic_axis.into_inner() * self.settings.eye.pupil_to_cornea_mm;
        let samples: Vec<(f64, f64)> = inputs
            .torsion
            .iter()
            .zip(&self.rig.cameras)
            .filter_map(|(sample, camera)| {
                let sample = sample.as_ref()?;
                let oblique = angle_difference_deg(
                    image_iris_rotation_deg(camera, &turned, &p),
                    image_iris_rotation_deg(camera, head, &p),
                );
                // The oblique view's turn is modelled without the cornea's refraction: to
                // about a tenth of itself on the rig (residuals 3-8 % over ±7° of gaze).
                let sigma = sample.sigma_deg.hypot(OBLIQUE_MODEL_SHARE * oblique);
                Some((sample.torsion_deg - oblique, sigma))
            })
            .collect();
        fuse_torsion(&samples)
    }

    /// First-order covariance of c, the axis and the tumour from the pixels' covariances
    /// (central differences), plus the torsion's share of the tumour's.
    fn propagate(
        &self,
        inputs: &Inputs,
        now: &Pose,
        torsion_sigma: f64,
        solve_pose: &dyn Fn(&LinearSolution, f64) -> Pose,
    ) -> Covariances {
        const H: f64 = 1e-3;
        let measured: Vec<&Measured> = inputs
            .pupils
            .iter()
            .chain(inputs.glints.iter().flatten().map(|(_, m)| m))
            .collect();
        let mut cov = SMatrix::<f64, 9, 9>::zeros();
        let torsion = now.torsion_deg;
        // Per measured point: its 9x2 Jacobian J, then J Σ Jᵀ (points are independent).
        for (k, m) in measured.iter().enumerate() {
            let mut jacobian = SMatrix::<f64, 9, 2>::zeros();
            for axis in 0..2 {
                let side = |h: f64| {
                    solve_linear(&self.rig, &observation(inputs, Some((k, axis, h))))
                        .ok()
                        .map(|l| {
                            let p = solve_pose(&l, torsion);
                            let a = p.optic_axis.into_inner();
                            let c = p.cornea_centre;
                            let t = p.tumour;
                            nalgebra::SVector::<f64, 9>::from_column_slice(&[
                                c.x, c.y, c.z, a.x, a.y, a.z, t.x, t.y, t.z,
                            ])
                        })
                };
                if let (Some(plus), Some(minus)) = (side(H), side(-H)) {
                    jacobian.set_column(axis, &((plus - minus) / (2.0 * H)));
                }
            }
            let sigma = nalgebra::Matrix2::new(m.cov[0], m.cov[1], m.cov[1], m.cov[2]);
            cov += jacobian * sigma * jacobian.transpose();
        }
        // The tumour turns with torsion about the axis: d(tumour)/d(torsion) in mm per degree.
        let linear_now = LinearSolution {
            cornea_centre: now.cornea_centre,
            optic_axis: now.optic_axis,
            m2_condition: 0.0,
            plane_angle_deg: 0.0,
        };
        let dt = (solve_pose(&linear_now, torsion + H).tumour
            - solve_pose(&linear_now, torsion - H).tumour)
            / (2.0 * H);
        Covariances {
            cornea: cov.fixed_view::<3, 3>(0, 0).into(),
            axis: cov.fixed_view::<3, 3>(3, 3).into(),
            tumour: Matrix3::from(cov.fixed_view::<3, 3>(6, 6))
                + dt * dt.transpose() * torsion_sigma.powi(2),
        }
    }
}

/// A sample's covariances before publication: c (mm²), the axis as a unit vector, the
/// tumour's position (mm²).
#[derive(Clone, Copy, Debug)]
struct Covariances {
    cornea: Matrix3<f64>,
    axis: Matrix3<f64>,
    tumour: Matrix3<f64>,
}

impl Covariances {
    /// The wire's uncertainty; scalar sigmas are distances' (sigma.rs).
    fn published(&self, torsion_sigma: f64, reference_tumour: &Matrix3<f64>) -> PoseUncertainty {
        let c = &self.cornea;
        PoseUncertainty {
            cornea_centre_cov_mm2: [
                c[(0, 0)],
                c[(0, 1)],
                c[(0, 2)],
                c[(1, 1)],
                c[(1, 2)],
                c[(2, 2)],
            ],
            // The axis error is an angle: the perturbation of the unit vector, in degrees.
            optic_axis_sigma_deg: radial_sigma(&self.axis).to_degrees(),
            torsion_sigma_deg: torsion_sigma,
            tumour_displacement_sigma_mm: radial_sigma(&(self.tumour + reference_tumour)),
        }
    }
}

/// A refined sample's uncertainty: c and the axis from the fit's covariance, the tumour
/// through the pose's Jacobian in them, plus the torsion's share.
fn refined_covariances(
    refined: &Refined,
    now: &Pose,
    torsion_sigma: f64,
    solve_pose: &dyn Fn(&LinearSolution, f64) -> Pose,
) -> Covariances {
    const H: f64 = 1e-6;
    let at = |c: Vec3, s: Vec3, torsion: f64| {
        solve_pose(
            &LinearSolution {
                cornea_centre: c,
                optic_axis: Unit::new_normalize(s),
                m2_condition: 0.0,
                plane_angle_deg: 0.0,
            },
            torsion,
        )
        .tumour
    };
    let (c, s, torsion) = (
        now.cornea_centre,
        now.optic_axis.into_inner(),
        now.torsion_deg,
    );
    let mut jacobian = SMatrix::<f64, 3, 6>::zeros();
    for k in 0..6 {
        let mut dc = Vec3::zeros();
        let mut ds = Vec3::zeros();
        if k < 3 {
            dc[k] = H;
        } else {
            ds[k - 3] = H;
        }
        let column = (at(c + dc, s + ds, torsion) - at(c - dc, s - ds, torsion)) / (2.0 * H);
        jacobian.set_column(k, &column);
    }
    let dt = (at(c, s, torsion + 1e-3) - at(c, s, torsion - 1e-3)) / 2e-3;
    Covariances {
        cornea: refined.cornea_cov,
        axis: refined.axis_cov,
        tumour: jacobian * refined.joint_cov * jacobian.transpose()
            + dt * dt.transpose() * torsion_sigma.powi(2),
    }
}
