//! The sensitivity report of a rig layout (thesis ch. 5): the conditioning of M2 (κ, θ and
//! the amplification factors of eq. 5-5), Monte-Carlo σ(||c||) and axis error against
//! perturbations of each LED and camera coordinate, and the optic-axis error against the
//! gaze's elevation out of the cameras' baseline plane, for the linear and refined models.
//!
//! Image points come from an exact forward model (the rig's reflection and refraction on a
//! spherical cornea) for the layout's cameras and LEDs, with Gaussian pixel noise where
//! stated. The curves are written as an SVG a physicist can open in a browser.

use std::fmt::Write as _;

use nalgebra::{Point3, Rotation3, Unit};
use rig::noise::Rng;

use calibration::Calibration;

use gaze::refine::{CameraEvidence, EyeOptics, refine};
use gaze::stereo::{PinholeCamera, RigGeometry, StereoObservation, Vec3, solve_linear};

/// Where the eye is and which way it looks for the report.
#[derive(Clone, Copy, Debug)]
pub struct Setup {
    /// Eye rotation centre, world mm.
    pub eye_mm: Vec3,
    /// Gaze (optic axis) for the conditioning and perturbation analyses.
    pub gaze: Vec3,
    pub pupil_radius_mm: f64,
    pub pixel_noise_px: f64,
    pub trials: usize,
    pub seed: u64,
}

/// The eye's geometry for a gaze.
struct Eye {
    c: Vec3,
    p: Vec3,
    axis: Vec3,
}

const CORNEA_TO_ROTATION_MM: f64 = 5.7;

fn eye(setup: &Setup, axis: &Vec3, optics: &EyeOptics) -> Eye {
    let axis = axis.normalize();
    let c = setup.eye_mm + axis * CORNEA_TO_ROTATION_MM;
    Eye {
        c,
        p: c + axis * optics.pupil_to_cornea_mm,
        axis,
    }
}

fn point(v: &Vec3) -> Point3<f64> {
    Point3::from(*v)
}

fn project(camera: &PinholeCamera, x: &Vec3) -> [f64; 2] {
    let local = camera.rotation.transpose() * (x - camera.centre);
    [
        camera.cx + camera.fx * local.x / local.z,
        camera.cy + camera.fy * local.y / local.z,
    ]
}

/// Exact undistorted image points of one eye: glints, pupil centre, pupil contour.
struct Images {
    glints: [Vec<(usize, [f64; 2])>; 2],
    pupil: [[f64; 2]; 2],
    contour: [Vec<[f64; 2]>; 2],
}

fn images(rig: &RigGeometry, optics: &EyeOptics, eye: &Eye, radius: f64) -> Option<Images> {
    let (r, n) = (optics.cornea_radius_mm, optics.refractive_index);
    let c = point(&eye.c);
    let mut glints = [Vec::new(), Vec::new()];
    let mut pupil = [[0.0; 2]; 2];
    let mut contour = [Vec::new(), Vec::new()];
    let helper = if eye.axis.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let e1 = eye.axis.cross(&helper).normalize();
    let e2 = eye.axis.cross(&e1);
    for (j, camera) in rig.cameras.iter().enumerate() {
        let o = point(&camera.centre);
        for (i, l) in rig.leds.iter().enumerate() {
            let q = rig::optics::glint_point(&c, r, &point(l), &o)?;
            glints[j].push((i, project(camera, &q.coords)));
        }
        let s = rig::optics::refraction_point(&c, r, n, &point(&eye.p), &o)?;
        pupil[j] = project(camera, &s.coords);
        for k in 0..32 {
            let phi = k as f64 / 32.0 * std::f64::consts::TAU;
            let rim = eye.p + (e1 * phi.cos() + e2 * phi.sin()) * radius;
            let s = rig::optics::refraction_point(&c, r, n, &point(&rim), &o)?;
            contour[j].push(project(camera, &s.coords));
        }
    }
    Some(Images {
        glints,
        pupil,
        contour,
    })
}

/// κ(M2), θ and the amplification factors of eq. 5-5 for exact image points.
#[derive(Clone, Copy, Debug)]
pub struct Conditioning {
    pub kappa: f64,
    pub theta_deg: f64,
    pub amplification_m2: f64,
    pub amplification_h: f64,
    pub plane_angle_deg: f64,
}

fn conditioning(rig: &RigGeometry, images: &Images) -> Option<Conditioning> {
    let mut rows = Vec::new();
    for (camera, glints) in rig.cameras.iter().zip(&images.glints) {
        for &(led, px) in glints {
            let n = (rig.leds[led] - camera.centre)
                .cross(&camera.ray(px))
                .normalize();
            rows.push((n, n.dot(&camera.centre)));
        }
    }
    let m = nalgebra::DMatrix::from_fn(rows.len(), 3, |r, c| rows[r].0[c]);
    let h = nalgebra::DVector::from_fn(rows.len(), |r, _| rows[r].1);
    let svd = m.clone().svd(true, true);
    let kappa = svd.singular_values.max() / svd.singular_values.min();
    let c = svd.solve(&h, 0.0).ok()?;
    let mc = &m * &c;
    let residual = &h - &mc;
    let theta = residual.norm().atan2(mc.norm());
    let linear = solve_linear(rig, &observation(images))
        .ok()
        .map_or(0.0, |l| l.plane_angle_deg);
    Some(Conditioning {
        kappa,
        theta_deg: theta.to_degrees(),
        amplification_m2: kappa * kappa * theta.tan() + kappa,
        amplification_h: kappa / theta.cos(),
        plane_angle_deg: linear,
    })
}

fn observation(images: &Images) -> StereoObservation {
    StereoObservation {
        pupil_px: images.pupil,
        glints_px: images.glints.clone(),
    }
}

fn angle_deg(a: &Vec3, b: &Vec3) -> f64 {
    let (a, b) = (a.normalize(), b.normalize());
    a.cross(&b).norm().atan2(a.dot(&b)).to_degrees()
}

fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q).round() as usize]
}

/// One curve: a name and (x, y) points.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

pub struct Report {
    #[cfg_attr(
        not(test),
        expect(dead_code, reason = "the text says it; the tests read it")
    )]
    pub conditioning: Conditioning,
    /// σ(||c||) (mm) against the perturbation σ (mm) of each coordinate.
    pub c_sigma: Vec<Series>,
    /// RMS optic-axis error (deg) against the same perturbations, linear method.
    pub axis_error: Vec<Series>,
    /// Optic-axis error (deg, median and p99) against elevation out of the baseline plane.
    pub elevation: Vec<Series>,
    pub text: String,
}

/// Perturbation sigmas, mm.
const PERTURBATIONS: [f64; 6] = [0.05, 0.1, 0.2, 0.5, 1.0, 2.0];
/// Gaze elevations out of the baseline plane, degrees.
const ELEVATIONS: [f64; 9] = [0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 15.0];

/// The unit normal of the plane through both cameras' centres and the eye.
fn baseline_normal(rig: &RigGeometry, eye: &Vec3) -> Vec3 {
    let [a, b] = [rig.cameras[0].centre, rig.cameras[1].centre];
    (b - a).cross(&(eye - a)).normalize()
}

pub fn report(calibration: &Calibration, setup: &Setup) -> anyhow::Result<Report> {
    let rig = RigGeometry::new(calibration);
    let optics = calibration.eye.map_or(EyeOptics::default(), |e| EyeOptics {
        cornea_radius_mm: e.cornea_radius_mm,
        pupil_to_cornea_mm: e.pupil_to_cornea_centre_mm,
        refractive_index: e.refractive_index,
    });
    let nominal = eye(setup, &setup.gaze, &optics);
    let exact = images(&rig, &optics, &nominal, setup.pupil_radius_mm).ok_or_else(|| {
        anyhow::anyhow!(
            "the cameras do not see both glints and the pupil of an eye at {:?} looking along {:?}",
            setup.eye_mm,
            setup.gaze
        )
    })?;
    let exact_conditioning = conditioning(&rig, &exact)
        .ok_or_else(|| anyhow::anyhow!("M2 is singular for this layout and gaze"))?;
    // The rig's generator: the same seed gives the same report on every machine.
    let mut rng = Rng::new(setup.seed);
    // θ (the residual's angle) is zero for exact points: the thesis measured it on real
    // glints, so take its median over noisy ones.
    let mut thetas: Vec<f64> = (0..200)
        .filter_map(|_| {
            let mut noisy = Images {
                glints: exact.glints.clone(),
                pupil: exact.pupil,
                contour: [Vec::new(), Vec::new()],
            };
            for g in noisy.glints.iter_mut().flatten() {
                g.1 = [
                    g.1[0] + setup.pixel_noise_px * rng.normal(),
                    g.1[1] + setup.pixel_noise_px * rng.normal(),
                ];
            }
            conditioning(&rig, &noisy).map(|c| c.theta_deg)
        })
        .collect();
    let theta = quantile(&mut thetas, 0.5).to_radians();
    let k = exact_conditioning.kappa;
    let conditioning = Conditioning {
        theta_deg: theta.to_degrees(),
        amplification_m2: k * k * theta.tan() + k,
        amplification_h: k / theta.cos(),
        ..exact_conditioning
    };

    // Perturbations of each LED and camera-2 coordinate (the world is camera 1's frame).
    let mut c_sigma = Vec::new();
    let mut axis_error = Vec::new();
    let names = ["x", "y", "z"];
    let mut targets: Vec<(String, usize, usize)> = Vec::new();
    for led in 0..rig.leds.len() {
        for (k, n) in names.iter().enumerate() {
            targets.push((format!("LED {} {n}", led + 1), led, k));
        }
    }
    for (k, n) in names.iter().enumerate() {
        targets.push((format!("camera 2 {n}"), usize::MAX, k));
    }
    let c_norm = nominal.c.norm();
    for (name, which, k) in &targets {
        let (mut cs, mut axes) = (Vec::new(), Vec::new());
        for &sigma in &PERTURBATIONS {
            let (mut norms, mut errors) = (Vec::new(), Vec::new());
            for _ in 0..setup.trials {
                let mut perturbed = rig.clone();
                let delta = sigma * rng.normal();
                if *which == usize::MAX {
                    perturbed.cameras[1].centre[*k] += delta;
                } else {
                    perturbed.leds[*which][*k] += delta;
                }
                if let Ok(l) = solve_linear(&perturbed, &observation(&exact)) {
                    norms.push(l.cornea_centre.norm() - c_norm);
                    errors.push(angle_deg(&l.optic_axis, &nominal.axis));
                }
            }
            let n = norms.len().max(1) as f64;
            let mean = norms.iter().sum::<f64>() / n;
            let sd = (norms.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            let rms =
                (errors.iter().map(|e| e * e).sum::<f64>() / errors.len().max(1) as f64).sqrt();
            cs.push((sigma, sd));
            axes.push((sigma, rms));
        }
        c_sigma.push(Series {
            name: name.clone(),
            points: cs,
        });
        axis_error.push(Series {
            name: name.clone(),
            points: axes,
        });
    }

    // The gaze tilted out of the baseline plane: exact images plus pixel noise.
    let normal = baseline_normal(&rig, &setup.eye_mm);
    let in_plane = (setup.gaze - normal * setup.gaze.dot(&normal)).normalize();
    let noise = setup.pixel_noise_px;
    let jitter =
        |px: [f64; 2], rng: &mut Rng| [px[0] + noise * rng.normal(), px[1] + noise * rng.normal()];
    let mut curves: [Vec<(f64, f64)>; 4] = Default::default();
    let mut lines = String::new();
    for &elevation in &ELEVATIONS {
        let tilt = Rotation3::from_axis_angle(
            &Unit::new_normalize(in_plane.cross(&normal)),
            -elevation.to_radians(),
        );
        let gaze = tilt * in_plane;
        let e = eye(setup, &gaze, &optics);
        let Some(exact) = images(&rig, &optics, &e, setup.pupil_radius_mm) else {
            continue;
        };
        let (mut linear_errors, mut refined_errors) = (Vec::new(), Vec::new());
        for _ in 0..setup.trials.min(200) {
            let glints = [0, 1].map(|j| {
                exact.glints[j]
                    .iter()
                    .map(|(led, px)| (*led, jitter(*px, &mut rng)))
                    .collect::<Vec<_>>()
            });
            let pupil = [
                jitter(exact.pupil[0], &mut rng),
                jitter(exact.pupil[1], &mut rng),
            ];
            let contour = [0, 1].map(|j| {
                exact.contour[j]
                    .iter()
                    .map(|px| jitter(*px, &mut rng))
                    .collect::<Vec<_>>()
            });
            let observation = StereoObservation {
                pupil_px: pupil,
                glints_px: glints.clone(),
            };
            let Ok(linear) = solve_linear(&rig, &observation) else {
                continue;
            };
            linear_errors.push(angle_deg(&linear.optic_axis, &e.axis));
            let evidence = [0, 1].map(|j| CameraEvidence {
                glints: glints[j]
                    .iter()
                    .map(|(led, px)| (*led, *px, setup.pixel_noise_px.max(1e-3)))
                    .collect(),
                contour: contour[j].clone(),
                pupil_centre: pupil[j],
                pupil_semi_major_px: setup.pupil_radius_mm * rig.cameras[j].fx
                    / (e.p - rig.cameras[j].centre).norm()
                    * 1.13,
            });
            if let Ok(r) = refine(&rig, optics, &linear.cornea_centre, &evidence) {
                refined_errors.push(angle_deg(&r.optic_axis, &e.axis));
            }
        }
        let lm = quantile(&mut linear_errors, 0.5);
        let lp = quantile(&mut linear_errors, 0.99);
        let rm = quantile(&mut refined_errors, 0.5);
        let rp = quantile(&mut refined_errors, 0.99);
        for (curve, v) in curves.iter_mut().zip([lm, lp, rm, rp]) {
            curve.push((elevation, v));
        }
        let _ = writeln!(
            lines,
            "  {elevation:>5.2}°: linear median {lm:.4}° p99 {lp:.4}°; refined median {rm:.4}° p99 {rp:.4}° ({} of {} refined fits converged)",
            refined_errors.len(),
            linear_errors.len()
        );
    }
    let [lm, lp, rm, rp] = curves;
    let elevation = vec![
        Series {
            name: "linear, median".into(),
            points: lm,
        },
        Series {
            name: "linear, p99".into(),
            points: lp,
        },
        Series {
            name: "refined, median".into(),
            points: rm,
        },
        Series {
            name: "refined, p99".into(),
            points: rp,
        },
    ];

    let mut text = String::new();
    let c = &conditioning;
    let _ = writeln!(
        text,
        "eye at [{:.1}, {:.1}, {:.1}] mm, gaze {:.1}° out of the baseline plane; the planes (o_j, v_j, c) meet at {:.2}°",
        setup.eye_mm.x,
        setup.eye_mm.y,
        setup.eye_mm.z,
        normal
            .dot(&setup.gaze.normalize())
            .asin()
            .to_degrees()
            .abs(),
        c.plane_angle_deg
    );
    let _ = writeln!(
        text,
        "M2 (unit-normal rows): κ {:.2}, θ {:.4}° (median over glints with the pixel noise), amplification of δM2 {:.2}, of δh {:.2} (eq. 5-5)",
        c.kappa, c.theta_deg, c.amplification_m2, c.amplification_h
    );
    let _ = writeln!(
        text,
        "σ(||c||) in mm for a perturbation σ of one coordinate ({} trials each):",
        setup.trials
    );
    write_rows(&mut text, &c_sigma);
    let _ = writeln!(
        text,
        "optic-axis error (linear, RMS deg) for the same perturbations:"
    );
    write_rows(&mut text, &axis_error);
    let _ = writeln!(
        text,
        "optic-axis error against the gaze's elevation out of the baseline plane ({} px noise):",
        setup.pixel_noise_px
    );
    text.push_str(&lines);
    Ok(Report {
        conditioning,
        c_sigma,
        axis_error,
        elevation,
        text,
    })
}

/// One line per series: "name  x mm: y, ...".
fn write_rows(text: &mut String, series: &[Series]) {
    for s in series {
        let row: Vec<String> = s
            .points
            .iter()
            .map(|(x, y)| format!("{x} mm: {y:.4}"))
            .collect();
        let _ = writeln!(text, "  {:<12} {}", s.name, row.join(", "));
    }
}

/// What a plot panel shows.
struct Panel<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    log_x: bool,
}

/// A log-log or lin-log plot panel in SVG at `origin` of `size`.
fn panel(out: &mut String, origin: (f64, f64), size: (f64, f64), p: &Panel, series: &[Series]) {
    let Panel {
        title,
        x_label,
        y_label,
        log_x,
    } = *p;
    const COLOURS: [&str; 9] = [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
        "#17becf",
    ];
    let points: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|(x, y)| y.is_finite() && *y > 0.0 && (!log_x || *x > 0.0))
        .collect();
    if points.is_empty() {
        return;
    }
    let fx = |x: f64| if log_x { x.max(1e-9).log10() } else { x };
    let fy = |y: f64| y.max(1e-12).log10();
    let (x0, x1) = points.iter().fold((f64::MAX, f64::MIN), |(a, b), p| {
        (a.min(fx(p.0)), b.max(fx(p.0)))
    });
    let (y0, y1) = points.iter().fold((f64::MAX, f64::MIN), |(a, b), p| {
        (a.min(fy(p.1)), b.max(fy(p.1)))
    });
    let (y0, y1) = (y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    let (ox, oy) = (origin.0 + 60.0, origin.1 + 30.0);
    let (w, h) = (size.0 - 230.0, size.1 - 80.0);
    let sx = |x: f64| ox + (fx(x) - x0) / (x1 - x0).max(1e-9) * w;
    let sy = |y: f64| oy + h - (fy(y) - y0) / (y1 - y0) * h;
    let _ = writeln!(
        out,
        r#"<text x="{}" y="{}" font-size="14" font-weight="bold">{title}</text>"#,
        origin.0 + 10.0,
        origin.1 + 18.0
    );
    let _ = writeln!(
        out,
        r##"<rect x="{ox}" y="{oy}" width="{w}" height="{h}" fill="none" stroke="#444"/>"##
    );
    let mut decade = y0;
    while decade <= y1 + 1e-9 {
        let y = oy + h - (decade - y0) / (y1 - y0) * h;
        let _ = writeln!(
            out,
            r##"<line x1="{ox}" y1="{y}" x2="{}" y2="{y}" stroke="#ddd"/><text x="{}" y="{}" font-size="10" text-anchor="end">1e{decade}</text>"##,
            ox + w,
            ox - 4.0,
            y + 3.0
        );
        decade += 1.0;
    }
    let mut xs: Vec<f64> = points.iter().map(|p| p.0).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let mut last_label = f64::MIN;
    for x in xs {
        let px = sx(x);
        // Labels closer than 24 px would overlap: the grid line stays, the label goes.
        if px - last_label < 24.0 {
            let _ = writeln!(
                out,
                r##"<line x1="{px}" y1="{}" x2="{px}" y2="{}" stroke="#eee"/>"##,
                oy,
                oy + h
            );
            continue;
        }
        last_label = px;
        let _ = writeln!(
            out,
            r##"<line x1="{px}" y1="{}" x2="{px}" y2="{}" stroke="#ddd"/><text x="{px}" y="{}" font-size="10" text-anchor="middle">{x}</text>"##,
            oy,
            oy + h,
            oy + h + 14.0
        );
    }
    let _ = writeln!(
        out,
        r#"<text x="{}" y="{}" font-size="11" text-anchor="middle">{x_label}</text>"#,
        ox + w / 2.0,
        oy + h + 32.0
    );
    let _ = writeln!(
        out,
        r#"<text x="{}" y="{}" font-size="11" transform="rotate(-90 {} {})" text-anchor="middle">{y_label}</text>"#,
        origin.0 + 14.0,
        oy + h / 2.0,
        origin.0 + 14.0,
        oy + h / 2.0
    );
    for (i, s) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let path: Vec<String> = s
            .points
            .iter()
            .filter(|(x, y)| y.is_finite() && *y > 0.0 && (!log_x || *x > 0.0))
            .map(|(x, y)| format!("{:.1},{:.1}", sx(*x), sy(*y)))
            .collect();
        let _ = writeln!(
            out,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="1.5"/>"#,
            path.join(" ")
        );
        let ly = oy + 12.0 + i as f64 * 14.0;
        let _ = writeln!(
            out,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{colour}" stroke-width="2"/><text x="{}" y="{}" font-size="10">{}</text>"#,
            ox + w + 10.0,
            ox + w + 30.0,
            ox + w + 34.0,
            ly + 3.0,
            s.name
        );
    }
}

/// The three panels as one SVG document.
pub fn svg(report: &Report, title: &str) -> String {
    let (width, height) = (760.0, 3.0 * 300.0 + 40.0);
    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif">"#
    );
    let _ = writeln!(out, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        out,
        r#"<text x="10" y="24" font-size="16" font-weight="bold">{title}</text>"#
    );
    panel(
        &mut out,
        (0.0, 40.0),
        (width, 300.0),
        &Panel {
            title: "σ(||c||) against the perturbation of one coordinate",
            x_label: "perturbation σ, mm",
            y_label: "σ(||c||), mm",
            log_x: true,
        },
        &report.c_sigma,
    );
    panel(
        &mut out,
        (0.0, 340.0),
        (width, 300.0),
        &Panel {
            title: "Optic-axis error (linear) against the same perturbations",
            x_label: "perturbation σ, mm",
            y_label: "RMS axis error, deg",
            log_x: true,
        },
        &report.axis_error,
    );
    panel(
        &mut out,
        (0.0, 640.0),
        (width, 300.0),
        &Panel {
            title: "Optic-axis error against the gaze's elevation out of the baseline plane",
            x_label: "elevation, deg",
            y_label: "axis error, deg",
            log_x: false,
        },
        &report.elevation,
    );
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup_of(layout: &rig::Layout) -> Setup {
        Setup {
            eye_mm: layout.eye_centre.coords,
            gaze: layout.fixation - layout.eye_centre,
            pupil_radius_mm: 2.0,
            pixel_noise_px: 0.05,
            trials: 60,
            seed: 1,
        }
    }

    #[test]
    fn the_thesis_layout_degenerates_for_the_linear_method_and_not_for_the_refined() {
        let layout = rig::Layout::named("thesis").unwrap();
        let report = report(&layout.calibration(), &setup_of(&layout)).unwrap();
        let at = |name: &str, elevation: f64| {
            report
                .elevation
                .iter()
                .find(|s| s.name == name)
                .and_then(|s| s.points.iter().find(|p| p.0 == elevation))
                .map(|p| p.1)
                .unwrap()
        };
        assert!(
            report.conditioning.plane_angle_deg < 0.1,
            "{:?}",
            report.conditioning
        );
        assert!(at("linear, p99", 0.0) > 5.0, "{}", report.text);
        assert!(at("refined, p99", 0.0) < 0.1, "{}", report.text);
        assert!(at("linear, p99", 10.0) < 0.5, "{}", report.text);
        let svg = svg(&report, "thesis");
        assert_eq!(svg.matches("<polyline").count(), 9 + 9 + 4);
    }

    #[test]
    fn the_default_layout_keeps_the_planes_apart() {
        let layout = rig::Layout::named("default").unwrap();
        let report = report(&layout.calibration(), &setup_of(&layout)).unwrap();
        assert!(
            report.conditioning.plane_angle_deg > 10.0,
            "{}",
            report.text
        );
        assert!(report.conditioning.theta_deg > 0.0, "{}", report.text);
    }
}
