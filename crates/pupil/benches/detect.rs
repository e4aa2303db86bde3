#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Detector speed on rig frames (1280x1024, treatment scenario, realistic noise): tracking
//! mode (pupil + glints + torsion), full-frame search, and a pipeline like the thesis's
//! (smoothing, adaptive threshold, OpenCV HoughCircles for the pupil at radii 40–95 px,
//! HoughCircles for the glints on a crop of 3 pupil radii) on the same frames. Before the
//! timings, both methods' accuracy against the ground truth is printed side by side.
//!
//! `cargo bench --workspace --bench detect`

use criterion::{Criterion, criterion_group, criterion_main};
use opencv::core::{Mat, Rect, Size, Vec3f, Vector};
use opencv::imgproc;

use pupil::{Detector, Image, Settings};
use rig::{FrameTruth, Rig, SensorSettings};

const W: usize = 1280;
const H: usize = 1024;
const FRAMES: usize = 24;

fn frames() -> (Vec<Vec<u8>>, Vec<FrameTruth>, calibration::Calibration) {
    let rig = Rig::load("treatment").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 9);
    let (mut images, mut truths) = (Vec::new(), Vec::new());
    for i in 0..FRAMES {
        let t = 2.0 + i as f64 / 224.0;
        let mut pixels = vec![0u8; W * H];
        renderer.render(&rig.exposure_states(t, 0.002), i as u64, &mut pixels);
        images.push(pixels);
        truths.push(rig.truth(i as u64, t));
    }
    (images, truths, rig.layout.calibration())
}

/// The pupil circle (centre x, y, radius) and glint centres the Hough pipeline found.
type HoughResult = Option<([f64; 3], Vec<[f64; 2]>)>;

/// The thesis's pipeline: pupil centre and radius, and up to two glint centres.
fn hough(pixels: &[u8]) -> opencv::Result<HoughResult> {
    let image = Mat::new_rows_cols_with_data(H as i32, W as i32, pixels)?;
    let mut smooth = Mat::default();
    imgproc::blur_def(&image, &mut smooth, Size::new(9, 9))?;
    let mut binary = Mat::default();
    imgproc::adaptive_threshold(
        &smooth,
        &mut binary,
        255.0,
        imgproc::ADAPTIVE_THRESH_MEAN_C,
        imgproc::THRESH_BINARY,
        151,
        25.0,
    )?;
    let mut circles = Vector::<Vec3f>::new();
    imgproc::hough_circles(
        &binary,
        &mut circles,
        imgproc::HOUGH_GRADIENT,
        2.0,
        200.0,
        100.0,
        30.0,
        40,
        95,
    )?;
    // OpenCV orders the circles by their votes: the first is the best supported.
    let Some(best) = circles.iter().next() else {
        return Ok(None);
    };
    let (cx, cy, r) = (f64::from(best[0]), f64::from(best[1]), f64::from(best[2]));
    // Glints on a crop of 3 pupil radii, enlarged twice.
    let reach = 3.0 * r;
    let x0 = (cx - reach).max(0.0) as i32;
    let y0 = (cy - reach).max(0.0) as i32;
    let x1 = ((cx + reach) as i32).min(W as i32);
    let y1 = ((cy + reach) as i32).min(H as i32);
    let crop = Mat::roi(&image, Rect::new(x0, y0, x1 - x0, y1 - y0))?;
    let mut large = Mat::default();
    imgproc::resize(
        &crop,
        &mut large,
        Size::new(0, 0),
        2.0,
        2.0,
        imgproc::INTER_LINEAR,
    )?;
    let mut bright = Mat::default();
    imgproc::threshold(&large, &mut bright, 200.0, 255.0, imgproc::THRESH_BINARY)?;
    let mut spots = Vector::<Vec3f>::new();
    imgproc::hough_circles(
        &bright,
        &mut spots,
        imgproc::HOUGH_GRADIENT,
        1.0,
        8.0,
        100.0,
        5.0,
        2,
        10,
    )?;
    let glints = spots
        .iter()
        .take(2)
        .map(|s| {
            [
                f64::from(x0) + f64::from(s[0]) / 2.0,
                f64::from(y0) + f64::from(s[1]) / 2.0,
            ]
        })
        .collect();
    Ok(Some(([cx, cy, r], glints)))
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn glint_error(truth: &FrameTruth, g: [f64; 2]) -> f64 {
    truth.cameras[0]
        .glints
        .iter()
        .map(|t| (t.image_px[0] - g[0]).hypot(t.image_px[1] - g[1]))
        .fold(f64::INFINITY, f64::min)
}

fn accuracy(images: &[Vec<u8>], truths: &[FrameTruth], calibration: &calibration::Calibration) {
    let mut detector = Detector::new(Settings::default(), Some(calibration), 0);
    let (mut ours, mut ours_glints, mut found) = (Vec::new(), Vec::new(), 0);
    let (mut theirs, mut theirs_glints, mut theirs_found) = (Vec::new(), Vec::new(), 0);
    for (pixels, truth) in images.iter().zip(truths) {
        let Some(e) = truth.cameras[0].pupil_ellipse else {
            continue;
        };
        let image = Image::new(pixels, W, H).unwrap();
        let d = detector.detect(&image, [0.0, 0.0]);
        if let Some(p) = d.pupil.found() {
            found += 1;
            let c = p.ellipse.centre_px;
            ours.push((c[0] - e.centre_px[0]).hypot(c[1] - e.centre_px[1]));
        }
        ours_glints.extend(d.glints.iter().map(|g| glint_error(truth, g.centre_px)));
        if let Ok(Some((circle, glints))) = hough(pixels) {
            theirs_found += 1;
            theirs.push((circle[0] - e.centre_px[0]).hypot(circle[1] - e.centre_px[1]));
            theirs_glints.extend(glints.iter().map(|g| glint_error(truth, *g)));
        }
    }
    eprintln!(
        "accuracy over {} frames (pupil centre vs the imaged pupil's ellipse, glints vs their true images):",
        images.len()
    );
    eprintln!(
        "  eyegate detector: pupil found {found}, centre median {:.4} px p99 {:.4} px; {} glints, median {:.4} px",
        quantile(&mut ours.clone(), 0.5),
        quantile(&mut ours, 0.99),
        ours_glints.len(),
        quantile(&mut ours_glints, 0.5)
    );
    eprintln!(
        "  thesis Hough:     pupil found {theirs_found}, centre median {:.4} px p99 {:.4} px; {} glints, median {:.4} px",
        quantile(&mut theirs.clone(), 0.5),
        quantile(&mut theirs, 0.99),
        theirs_glints.len(),
        quantile(&mut theirs_glints, 0.5)
    );
}

fn bench(c: &mut Criterion) {
    let (images, truths, calibration) = frames();
    accuracy(&images, &truths, &calibration);
    let mut group = c.benchmark_group("detector");
    let mut detector = Detector::new(Settings::default(), Some(&calibration), 0);
    detector.set_reference();
    let mut k = 0;
    group.bench_function("tracking (pupil, glints, torsion)", |b| {
        b.iter(|| {
            let image = Image::new(&images[k % FRAMES], W, H).unwrap();
            k += 1;
            detector.detect(&image, [0.0, 0.0])
        })
    });
    group.bench_function("full-frame search (pupil, glints, torsion)", |b| {
        b.iter(|| {
            let image = Image::new(&images[k % FRAMES], W, H).unwrap();
            k += 1;
            detector.lose_track();
            detector.detect(&image, [0.0, 0.0])
        })
    });
    group.bench_function("thesis Hough pipeline (pupil, glints)", |b| {
        b.iter(|| {
            let pixels = &images[k % FRAMES];
            k += 1;
            hough(pixels).unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
