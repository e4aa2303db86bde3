//! Exact ground truth of a frame, computed analytically from the eye state and the rig: what
//! every accuracy claim of the project is measured against.

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::cornea::Cornea;
use crate::ellipse::{self, EllipseFit};
use crate::eye::{EyeGeometry, EyeModel, EyeState, lid_angles};
use crate::layout::Layout;
use crate::scenario::Phase;

/// Points on the pupil boundary used for the imaged contour.
pub const CONTOUR_POINTS: usize = 72;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlintTruth {
    pub led: usize,
    /// The reflection point q on the cornea, world mm.
    pub cornea_point_mm: [f64; 3],
    /// Its image (with lens distortion), px.
    pub image_px: [f64; 2],
    /// False when a lid covers q or q lies beyond the corneal cap.
    pub visible: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraTruth {
    /// v_j of Guestrin & Eizenman: the image of the refracted ray from the pupil centre p.
    pub pupil_centre_image_px: [f64; 2],
    /// The imaged pupil boundary (refracted through the cornea), visible points only.
    pub pupil_contour_px: Vec<[f64; 2]>,
    /// The ellipse fitted to the whole (unoccluded) imaged boundary: what a detector sees.
    pub pupil_ellipse: Option<EllipseFit>,
    /// Fraction of the boundary not hidden by a lid.
    pub pupil_visible_fraction: f64,
    pub glints: Vec<GlintTruth>,
    /// Where the iris pattern appears turned in the image, degrees, in the pupil-ellipse-
    /// normalised frame, signed to grow with torsion. A detector's torsion against a
    /// reference frame is this minus the reference frame's (it differs from `torsion_deg`
    /// by the turn that the camera's oblique view adds as the eye rotates).
    pub iris_rotation_deg: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    pub frame: u64,
    pub t_s: f64,
    pub phase: Phase,
    pub rotation_centre_mm: [f64; 3],
    pub cornea_centre_mm: [f64; 3],
    pub pupil_centre_mm: [f64; 3],
    pub optic_axis: [f64; 3],
    pub torsion_deg: f64,
    pub pupil_radius_mm: f64,
    pub lid_closure: f64,
    /// Upper lid margin elevation and lower lid margin depression, degrees.
    pub lid_apertures_deg: [f64; 2],
    pub cameras: [CameraTruth; 2],
}

fn arr(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

pub fn camera_truth(
    model: &EyeModel,
    state: &EyeState,
    g: &EyeGeometry,
    camera: &Camera,
    leds: &[Point3<f64>],
) -> CameraTruth {
    let cornea = Cornea::new(model, g);
    let image = |inner: &Point3<f64>| -> Option<(Point3<f64>, Point2<f64>)> {
        let s = cornea.refraction_point(inner, &camera.centre)?;
        Some((s, camera.project(&s)?))
    };
    let centre = image(&g.p)
        .map(|(_, px)| [px.x, px.y])
        .unwrap_or([f64::NAN; 2]);
    let mut all = Vec::with_capacity(CONTOUR_POINTS);
    let mut visible = Vec::with_capacity(CONTOUR_POINTS);
    for i in 0..CONTOUR_POINTS {
        let phi = i as f64 / CONTOUR_POINTS as f64 * std::f64::consts::TAU;
        let boundary = g.p + (g.iris_x * phi.cos() + g.iris_y * phi.sin()) * state.pupil_radius_mm;
        if let Some((s, px)) = image(&boundary) {
            all.push(px);
            if !g.lid_covers(&s) {
                visible.push([px.x, px.y]);
            }
        }
    }
    let glints = leds
        .iter()
        .enumerate()
        .filter_map(|(led, l)| {
            let q = cornea.glint_point(l, &camera.centre)?;
            let px = camera.project(&q)?;
            Some(GlintTruth {
                led,
                cornea_point_mm: arr(&q),
                image_px: [px.x, px.y],
                visible: cornea.on_cap(&q) && !g.lid_covers(&q),
            })
        })
        .collect();
    let pupil_ellipse = ellipse::fit(&all);
    let iris_rotation_deg = pupil_ellipse
        .map(|e| iris_rotation(state, g, &e, &image))
        .unwrap_or(f64::NAN);
    CameraTruth {
        pupil_centre_image_px: centre,
        pupil_visible_fraction: visible.len() as f64 / CONTOUR_POINTS as f64,
        pupil_ellipse,
        pupil_contour_px: visible,
        glints,
        iris_rotation_deg,
    }
}

/// An eye point to its refraction point on the cornea and its pixel.
type Imaging<'a> = dyn Fn(&Point3<f64>) -> Option<(Point3<f64>, Point2<f64>)> + 'a;

/// The circular mean, over iris points at 1.1–1.8 pupil radii, of (image angle in the
/// ellipse-normalised frame + eye-frame angle), negated: the image shows the iris mirrored,
/// so a turn of the iris by t moves its image angles by -t.
fn iris_rotation(state: &EyeState, g: &EyeGeometry, e: &EllipseFit, image: &Imaging) -> f64 {
    let theta = e.angle_deg.to_radians();
    let (s, c) = theta.sin_cos();
    let (mut sum_sin, mut sum_cos) = (0.0, 0.0);
    for scale in [1.1, 1.4, 1.8] {
        for k in 0..36 {
            let phi = k as f64 / 36.0 * std::f64::consts::TAU;
            let radius = state.pupil_radius_mm * scale;
            let point = g.p + (g.iris_x * phi.cos() + g.iris_y * phi.sin()) * radius;
            let Some((_, px)) = image(&point) else {
                continue;
            };
            let (dx, dy) = (px.x - e.centre_px[0], px.y - e.centre_px[1]);
            let (u, v) = (
                (dx * c + dy * s) / e.semi_axes_px[0],
                (-dx * s + dy * c) / e.semi_axes_px[1],
            );
            let psi = v.atan2(u) + theta;
            sum_sin += (psi + phi).sin();
            sum_cos += (psi + phi).cos();
        }
    }
    -sum_sin.atan2(sum_cos).to_degrees()
}

pub fn frame_truth(
    model: &EyeModel,
    layout: &Layout,
    state: &EyeState,
    phase: Phase,
    frame: u64,
    t_s: f64,
) -> FrameTruth {
    let g = state.geometry(model);
    let (upper, lower) = lid_angles(model, state.lid_closure);
    FrameTruth {
        frame,
        t_s,
        phase,
        rotation_centre_mm: arr(&g.d),
        cornea_centre_mm: arr(&g.c),
        pupil_centre_mm: arr(&g.p),
        optic_axis: [g.axis.x, g.axis.y, g.axis.z],
        torsion_deg: state.torsion_deg,
        pupil_radius_mm: state.pupil_radius_mm,
        lid_closure: state.lid_closure,
        lid_apertures_deg: [upper, lower],
        cameras: [
            camera_truth(model, state, &g, &layout.cameras[0], &layout.leds),
            camera_truth(model, state, &g, &layout.cameras[1], &layout.leds),
        ],
    }
}
