#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Solves per second on one core: the linear stereo solution, the refined model, and whole
//! samples (pose and uncertainty included) with and without the refined model.

use criterion::{Criterion, criterion_group, criterion_main};

use gaze::refine::{CameraEvidence, EyeOptics, estimate_optics, refine};
use gaze::solve::{Refine, Settings, Solver};
use gaze::stereo::{RigGeometry, StereoObservation, solve_linear};
use messages::{CameraId, Features, FrameStamp, Glint, Missing, Pupil, TorsionSample};
use rig::Rig;

fn features(
    calibration: &calibration::Calibration,
    truth: &rig::FrameTruth,
    camera: usize,
) -> Features {
    let lens = if camera == 0 {
        &calibration.cameras.left
    } else {
        &calibration.cameras.right
    };
    let t = &truth.cameras[camera];
    let cov = [0.0025, 0.0, 0.0025];
    Features {
        camera: if camera == 0 {
            CameraId::Left
        } else {
            CameraId::Right
        },
        stamp: FrameStamp::default(),
        reference_epoch: 0,
        produced_ns: 0,
        processing_ns: 0,
        calibration_id: calibration.id(),
        pupil: Missing::Found(Pupil {
            ellipse: Default::default(),
            centre_cov_px2: cov,
            undistorted_centre_px: lens.undistort_pixel(t.pupil_centre_image_px),
            boundary_px: t
                .pupil_contour_px
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32])
                .collect(),
            confidence: 1.0,
        }),
        glints: t
            .glints
            .iter()
            .map(|g| Glint {
                led: g.led as u8,
                centre_px: g.image_px,
                undistorted_centre_px: lens.undistort_pixel(g.image_px),
                centre_cov_px2: cov,
                confidence: 1.0,
            })
            .collect(),
        glints_missing: None,
        torsion: Missing::Found(TorsionSample {
            torsion_deg: 0.0,
            sigma_deg: 0.05,
            confidence: 1.0,
        }),
    }
}

fn bench(c: &mut Criterion) {
    let rig = Rig::load("treatment").unwrap();
    let calibration = rig.layout.calibration();
    let truth = rig.truth(0, 1.0);
    let (left, right) = (
        features(&calibration, &truth, 0),
        features(&calibration, &truth, 1),
    );
    let geometry = RigGeometry::new(&calibration);
    let observation = StereoObservation {
        pupil_px: [0, 1].map(|j| {
            let f = if j == 0 { &left } else { &right };
            f.pupil.found().unwrap().undistorted_centre_px
        }),
        glints_px: [&left, &right].map(|f| {
            f.glints
                .iter()
                .map(|g| (usize::from(g.led), g.undistorted_centre_px))
                .collect()
        }),
    };
    c.bench_function("linear stereo solution", |b| {
        b.iter(|| solve_linear(&geometry, std::hint::black_box(&observation)).unwrap())
    });
    let linear = solve_linear(&geometry, &observation).unwrap();
    let lenses = [&calibration.cameras.left, &calibration.cameras.right];
    let evidence = [0, 1].map(|j| {
        let cam = &truth.cameras[j];
        CameraEvidence {
            glints: observation.glints_px[j]
                .iter()
                .map(|(led, px)| (*led, *px, 0.005))
                .collect(),
            contour: cam
                .pupil_contour_px
                .iter()
                .map(|p| lenses[j].undistort_pixel(*p))
                .collect(),
            pupil_centre: observation.pupil_px[j],
            pupil_semi_major_px: cam.pupil_ellipse.as_ref().unwrap().semi_axes_px[0],
        }
    });
    c.bench_function(
        "refined model (LM on glints and 2 x 32 contour points)",
        |b| {
            b.iter(|| {
                refine(
                    &geometry,
                    EyeOptics::default(),
                    std::hint::black_box(&linear.cornea_centre),
                    &evidence,
                )
                .unwrap()
            })
        },
    );
    c.bench_function(
        "subject's optics on a favourable sample (LM with R and K free, off the gating path)",
        |b| {
            b.iter(|| {
                estimate_optics(
                    &geometry,
                    EyeOptics::default(),
                    std::hint::black_box(&linear.cornea_centre),
                    &evidence,
                )
                .unwrap()
            })
        },
    );
    // Samples as the node solves them, learning aside (it runs after publication).
    let mut solver = Solver::new(
        &calibration,
        Settings {
            refine: Refine::Never,
            estimate_optics: None,
            ..Settings::default()
        },
    );
    c.bench_function("sample, linear: solution + pose + uncertainty", |b| {
        b.iter(|| solver.solve(std::hint::black_box(&left), &right).unwrap())
    });
    let mut solver = Solver::new(
        &calibration,
        Settings {
            refine: Refine::Always,
            estimate_optics: None,
            ..Settings::default()
        },
    );
    c.bench_function(
        "sample, refined: linear start + refined model + pose + uncertainty",
        |b| b.iter(|| solver.solve(std::hint::black_box(&left), &right).unwrap()),
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
