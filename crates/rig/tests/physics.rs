#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! The rendered pictures agree with the analytic ground truth: physics, not just pictures.

use nalgebra::Point2;

use rig::eye::orientation;
use rig::{EyeState, Renderer, Rig, SensorSettings};

const W: usize = 1280;
const H: usize = 1024;

fn rig() -> Rig {
    Rig::load("treatment").unwrap()
}

fn render(renderer: &mut Renderer, state: &EyeState, stream: u64) -> Vec<u8> {
    let mut out = vec![0u8; W * H];
    renderer.render(std::slice::from_ref(state), stream, &mut out);
    out
}

fn px(image: &[u8], x: i64, y: i64) -> f64 {
    f64::from(image[y as usize * W + x as usize])
}

/// Centroid of brightness above the pupil's level in a 9x9 window: where a glint is.
fn bright_centroid(image: &[u8], at: [f64; 2]) -> [f64; 2] {
    let (cx, cy) = (at[0].round() as i64, at[1].round() as i64);
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    for y in cy - 4..=cy + 4 {
        for x in cx - 4..=cx + 4 {
            let w = (px(image, x, y) - 30.0).max(0.0);
            sx += w * x as f64;
            sy += w * y as f64;
            sw += w;
        }
    }
    [sx / sw, sy / sw]
}

/// Centroid of darkness around `centre` within `radius`: pupil pixels weigh 1, iris 0.
fn dark_centroid(image: &[u8], centre: [f64; 2], radius: f64) -> [f64; 2] {
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    let r = radius.ceil() as i64;
    let (cx, cy) = (centre[0].round() as i64, centre[1].round() as i64);
    for y in cy - r..=cy + r {
        for x in cx - r..=cx + r {
            if ((x as f64 - centre[0]).powi(2) + (y as f64 - centre[1]).powi(2)).sqrt() > radius {
                continue;
            }
            let w = ((45.0 - px(image, x, y)) / (45.0 - 9.7)).clamp(0.0, 1.0);
            sx += w * x as f64;
            sy += w * y as f64;
            sw += w;
        }
    }
    [sx / sw, sy / sw]
}

#[test]
fn the_rendered_pupil_is_where_the_truth_ellipse_is() {
    let rig = rig();
    for (camera, t) in [(0usize, 1.0), (1, 1.0), (0, 9.0), (1, 27.05)] {
        let (state, _) = rig.state_at(t);
        let truth = rig.truth(0, t);
        let ellipse = truth.cameras[camera].pupil_ellipse.unwrap();
        // Without LEDs: the glints would punch holes into the dark disc.
        let mut renderer = Renderer::new(
            rig.model,
            rig.layout.cameras[camera].clone(),
            vec![],
            SensorSettings::noiseless(),
            1,
        );
        let image = render(&mut renderer, &state, 0);
        let c = dark_centroid(&image, ellipse.centre_px, ellipse.semi_axes_px[0] + 4.0);
        let error =
            ((c[0] - ellipse.centre_px[0]).powi(2) + (c[1] - ellipse.centre_px[1]).powi(2)).sqrt();
        assert!(
            error < 0.1,
            "camera {camera} at {t} s: rendered pupil {c:?} vs truth {:?}: {error} px",
            ellipse.centre_px
        );
    }
}

#[test]
fn rendered_glints_are_where_the_analytic_reflection_points_project() {
    let rig = rig();
    for camera in 0..2 {
        let (state, _) = rig.state_at(1.0);
        let truth = rig.truth(0, 1.0);
        let mut renderer = rig.renderer(camera, SensorSettings::noiseless(), 1);
        let image = render(&mut renderer, &state, 0);
        let glints = &truth.cameras[camera].glints;
        assert_eq!(
            glints.iter().filter(|g| g.visible).count(),
            2,
            "both glints visible"
        );
        for g in glints {
            let (cx, cy) = (g.image_px[0].round() as i64, g.image_px[1].round() as i64);
            let c = bright_centroid(&image, g.image_px);
            let error = ((c[0] - g.image_px[0]).powi(2) + (c[1] - g.image_px[1]).powi(2)).sqrt();
            assert!(
                error < 0.15,
                "camera {camera} led {}: {c:?} vs {:?}: {error} px",
                g.led,
                g.image_px
            );
            assert_eq!(px(&image, cx, cy), 255.0, "a glint saturates");
        }
    }
}

#[test]
fn a_closed_eye_hides_pupil_and_glints() {
    let rig = Rig::load("blinks").unwrap();
    // Blink at 4.0 s for 0.2 s: closed from 30 % to 40 % of it.
    let t = 4.07;
    let (state, phase) = rig.state_at(t);
    assert_eq!(phase, rig::Phase::Closed);
    let truth = rig.truth(0, t);
    for camera in 0..2 {
        let mut renderer = rig.renderer(camera, SensorSettings::noiseless(), 1);
        let image = render(&mut renderer, &state, 0);
        assert_eq!(truth.cameras[camera].pupil_visible_fraction, 0.0);
        assert!(truth.cameras[camera].glints.iter().all(|g| !g.visible));
        let darkest = image.iter().copied().min().unwrap();
        let brightest = image.iter().copied().max().unwrap();
        assert!(darkest > 40, "no pupil-dark pixel may remain: {darkest}");
        assert!(brightest < 250, "no glint may remain: {brightest}");
    }
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let rig = rig();
    let states = rig.exposure_states(2.0, 0.002);
    let frame = |seed: u64, stream: u64| {
        let mut renderer = rig.renderer(1, SensorSettings::default(), seed);
        let mut out = vec![0u8; W * H];
        renderer.render(&states, stream, &mut out);
        out
    };
    assert_eq!(frame(5, 9), frame(5, 9));
    assert_ne!(frame(5, 9), frame(6, 9));
    assert_ne!(frame(5, 9), frame(5, 10));
}

/// Brightness along a circle of the iris around the image of the pupil centre.
fn iris_signature(image: &[u8], centre: [f64; 2], radius: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let a = i as f64 / n as f64 * std::f64::consts::TAU;
            let (x, y) = (centre[0] + radius * a.cos(), centre[1] + radius * a.sin());
            // Bilinear sample.
            let (x0, y0) = (x.floor() as i64, y.floor() as i64);
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            let top = px(image, x0, y0) * (1.0 - fx) + px(image, x0 + 1, y0) * fx;
            let bottom = px(image, x0, y0 + 1) * (1.0 - fx) + px(image, x0 + 1, y0 + 1) * fx;
            top * (1.0 - fy) + bottom * fy
        })
        .collect()
}

#[test]
fn the_iris_pattern_rotates_with_torsion() {
    let rig = Rig::load("fixation").unwrap();
    let (state, _) = rig.state_at(0.0);
    let twisted = |torsion: f64| EyeState {
        orientation: orientation(&state.head, 0.0, 0.0, torsion),
        torsion_deg: torsion,
        ..state
    };
    let mut renderer = Renderer::new(
        rig.model,
        rig.layout.cameras[0].clone(),
        vec![],
        SensorSettings::noiseless(),
        1,
    );
    let truth = rig::truth::frame_truth(
        &rig.model,
        &rig.layout,
        &twisted(0.0),
        rig::Phase::Open,
        0,
        0.0,
    );
    let centre = truth.cameras[0].pupil_centre_image_px;
    let n = 3600;
    // Between the pupil and the upper lid on every side.
    let radius = 75.0;
    let reference = iris_signature(&render(&mut renderer, &twisted(0.0), 0), centre, radius, n);
    let turned = iris_signature(&render(&mut renderer, &twisted(4.0), 0), centre, radius, n);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (ma, mb) = (mean(&reference), mean(&turned));
    let best = (0..n)
        .max_by(|&a, &b| {
            let score = |s: usize| {
                (0..n)
                    .map(|i| (reference[i] - ma) * (turned[(i + s) % n] - mb))
                    .sum::<f64>()
            };
            score(a).total_cmp(&score(b))
        })
        .unwrap();
    let shift_deg = {
        let s = best as f64 * 360.0 / n as f64;
        if s > 180.0 { s - 360.0 } else { s }
    };
    // The eye looks ~13° away from the camera, so the image angle differs slightly from 4°.
    assert!(
        (shift_deg.abs() - 4.0).abs() < 0.5,
        "iris turned by {shift_deg}° in the image"
    );
}

#[test]
fn the_ellipse_centre_and_the_refracted_pupil_centre_differ_as_in_a_real_rig() {
    // Thesis-like rig, gaze swept over ±15°: the imaged contour's ellipse centre is not the
    // image of the refracted pupil centre (v_j); the difference should be ~0.2 px median and
    // up to ~0.7 px at the largest angles.
    let rig = Rig::new(
        rig::Scenario::parse(
            "name = \"sweep\"\nduration_s = 1\nlayout = \"thesis\"\n",
            "sweep",
        )
        .unwrap(),
    );
    let (base, _) = rig.state_at(0.0);
    let mut differences = Vec::new();
    for yaw in (-15..=15).step_by(3) {
        for pitch in (-15..=15).step_by(3) {
            let state = EyeState {
                orientation: orientation(&base.head, yaw as f64, pitch as f64, 0.0),
                ..base
            };
            let truth =
                rig::truth::frame_truth(&rig.model, &rig.layout, &state, rig::Phase::Open, 0, 0.0);
            for camera in &truth.cameras {
                let e = camera.pupil_ellipse.unwrap();
                let v = camera.pupil_centre_image_px;
                differences.push(
                    Point2::from(e.centre_px)
                        .coords
                        .metric_distance(&Point2::from(v).coords),
                );
            }
        }
    }
    differences.sort_by(f64::total_cmp);
    let median = differences[differences.len() / 2];
    let max = *differences.last().unwrap();
    println!(
        "ellipse centre vs v_j: median {median:.3} px, max {max:.3} px over {} views",
        differences.len()
    );
    assert!((0.05..0.5).contains(&median), "median {median}");
    assert!((0.3..1.5).contains(&max), "max {max}");
}

#[test]
fn checkerboard_views_are_seen_whole_by_both_cameras_and_render_where_projected() {
    use rig::scenes::{Board, checkerboard_views, render_board_view};
    let rig = rig();
    let views = checkerboard_views(&rig.layout, &Board::THESIS, 18, 1);
    assert_eq!(views.len(), 18);
    let view = &views[0];
    let image = render_board_view(
        &rig.layout,
        &Board::THESIS,
        view,
        0,
        SensorSettings::noiseless(),
        0,
    );
    // At each inner corner the four quadrants alternate black and white.
    for c in view.corners_px[0].iter().step_by(7) {
        let q = |dx: f64, dy: f64| {
            px(
                &image,
                (c[0] + dx).round() as i64,
                (c[1] + dy).round() as i64,
            )
        };
        let (a, b, d, e) = (q(-4.0, -4.0), q(4.0, -4.0), q(-4.0, 4.0), q(4.0, 4.0));
        assert!(
            (a - e).abs() < 30.0 && (b - d).abs() < 30.0 && (a - b).abs() > 100.0,
            "corner {c:?}: {a} {b} {d} {e}"
        );
    }
}

#[test]
fn the_mirror_shows_each_led_where_its_reflection_projects() {
    use rig::scenes::{mirror_views, render_mirror_view};
    let rig = rig();
    for view in mirror_views(&rig.layout) {
        for camera in 0..2 {
            let truth = view.led_px[camera];
            assert!(
                truth[0] > 20.0 && truth[0] < 1260.0 && truth[1] > 20.0 && truth[1] < 1004.0,
                "led {} off camera {camera}: {truth:?}",
                view.led
            );
            for c in &view.corners_px[camera] {
                assert!(
                    c[0] > 0.0 && c[0] < 1280.0 && c[1] > 0.0 && c[1] < 1024.0,
                    "board corner off camera {camera}: {c:?}"
                );
            }
            let image =
                render_mirror_view(&rig.layout, &view, camera, SensorSettings::noiseless(), 0);
            let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
            let (cx, cy) = (truth[0].round() as i64, truth[1].round() as i64);
            for y in cy - 60..=cy + 60 {
                for x in cx - 60..=cx + 60 {
                    let w = (px(&image, x, y) - 200.0).max(0.0);
                    sx += w * x as f64;
                    sy += w * y as f64;
                    sw += w;
                }
            }
            let centroid = [sx / sw, sy / sw];
            let error =
                ((centroid[0] - truth[0]).powi(2) + (centroid[1] - truth[1]).powi(2)).sqrt();
            // The disc's image is an ellipse whose centroid is the projected centre to
            // well under a pixel at this size.
            assert!(
                error < 0.3,
                "led {} camera {camera}: {centroid:?} vs {truth:?}: {error}",
                view.led
            );
        }
    }
}

#[test]
fn an_aspheric_cornea_renders_its_glints_where_its_truth_says() {
    let rig = Rig::new(
        rig::Scenario::parse(
            "name = \"aspheric\"\nduration_s = 10\n[eye]\ncornea_asphericity = -0.26\n",
            "aspheric",
        )
        .unwrap(),
    );
    assert_eq!(rig.model.cornea_asphericity, -0.26);
    let spherical =
        Rig::new(rig::Scenario::parse("name = \"sphere\"\nduration_s = 10\n", "sphere").unwrap());
    let (state, _) = rig.state_at(1.0);
    let truth = rig.truth(0, 1.0);
    let sphere_truth = spherical.truth(0, 1.0);
    let mut renderer = rig.renderer(0, SensorSettings::noiseless(), 1);
    let image = render(&mut renderer, &state, 0);
    for (g, s) in truth.cameras[0]
        .glints
        .iter()
        .zip(&sphere_truth.cameras[0].glints)
    {
        let c = bright_centroid(&image, g.image_px);
        let error = ((c[0] - g.image_px[0]).powi(2) + (c[1] - g.image_px[1]).powi(2)).sqrt();
        assert!(error < 0.15, "led {}: {error} px", g.led);
        let shift = ((g.image_px[0] - s.image_px[0]).powi(2)
            + (g.image_px[1] - s.image_px[1]).powi(2))
        .sqrt();
        println!(
            "led {}: aspheric glint {shift:.3} px from the spherical one",
            g.led
        );
    }
}
