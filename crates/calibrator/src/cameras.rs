//! `eyegate calibrate cameras`: Zhang's method per camera, then a stereo calibration that
//! refines both cameras and their relative pose together (docs/design.md §1, §5).

use nalgebra::{Matrix3, Rotation3, Vector3};
use opencv::calib3d;
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::prelude::*;

use calibration::{CameraCalibration, Cameras, RigidTransform};

use crate::CalibrateError;
use crate::board::BoardSpec;

/// The corners of one stereo view, numbered alike in both images.
#[derive(Clone, Debug)]
pub struct ViewCorners {
    pub name: String,
    pub corners: [Vec<[f64; 2]>; 2],
}

/// Which distortion coefficients are fitted; the others are held at zero.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Distortion {
    /// k1 only. A narrow lens (the thesis's 50 mm on a 1/2" sensor sees ±4°) shows little
    /// more, but a real lens's decentring (p1 p2) is then taken up by the principal point.
    K1,
    K1K2,
    /// k1 k2 p1 p2: the default.
    K1K2P,
    /// k1 k2 p1 p2 k3 (wide lenses).
    Full,
}

impl Distortion {
    fn flags(self) -> i32 {
        match self {
            Distortion::K1 => {
                calib3d::CALIB_FIX_K2 | calib3d::CALIB_FIX_K3 | calib3d::CALIB_ZERO_TANGENT_DIST
            }
            Distortion::K1K2 => calib3d::CALIB_FIX_K3 | calib3d::CALIB_ZERO_TANGENT_DIST,
            Distortion::K1K2P => calib3d::CALIB_FIX_K3,
            Distortion::Full => 0,
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct Options {
    pub distortion: Distortion,
    pub pixel_size_mm: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            distortion: Distortion::K1K2P,
            pixel_size_mm: 0.0048,
        }
    }
}

/// Fewer usable views than this is refused; Zhang's method needs several distinct poses.
pub const MIN_VIEWS: usize = 6;

#[derive(Clone, Debug)]
pub struct ViewReport {
    pub name: String,
    /// RMS reprojection error (px) in the left and the right image after the stereo fit.
    pub rms_px: [f64; 2],
    /// The board's tilt from facing the left camera, degrees.
    pub tilt_deg: f64,
}

/// One standard deviation of the results, from leaving each view out in turn (jackknife).
#[derive(Clone, Copy, Debug, Default)]
pub struct Spread {
    pub focal_px: [[f64; 2]; 2],
    pub principal_px: [[f64; 2]; 2],
    pub baseline_mm: f64,
    pub rotation_deg: f64,
}

#[derive(Clone, Debug)]
pub struct CamerasResult {
    pub cameras: Cameras,
    /// Each camera's fx, fy, cx, cy standard deviation from its own Zhang fit (OpenCV's,
    /// from the fit's Jacobian and residuals), px.
    pub mono_sigma_px: [[f64; 4]; 2],
    pub views: Vec<ViewReport>,
    pub rms_px: f64,
    pub baseline_mm: f64,
    pub spread: Spread,
    pub warnings: Vec<String>,
}

fn criteria() -> opencv::Result<TermCriteria> {
    TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        200,
        1e-12,
    )
}

fn object_points(board: &BoardSpec, n: usize) -> Vector<Vector<Point3f>> {
    let one: Vector<Point3f> = (0..board.count())
        .map(|k| {
            let p = board.object_point(k);
            Point3f::new(p[0] as f32, p[1] as f32, 0.0)
        })
        .collect();
    (0..n).map(|_| one.clone()).collect()
}

fn image_points(views: &[ViewCorners], camera: usize) -> Vector<Vector<Point2f>> {
    views
        .iter()
        .map(|v| {
            v.corners[camera]
                .iter()
                .map(|p| Point2f::new(p[0] as f32, p[1] as f32))
                .collect()
        })
        .collect()
}

fn cv(e: opencv::Error) -> CalibrateError {
    CalibrateError::Failed(format!(
        "OpenCV could not fit the views ({}); are the poses degenerate (all facing the \
         camera, or all parallel)?",
        e.message
    ))
}

fn mat3(m: &Mat) -> Result<Matrix3<f64>, CalibrateError> {
    let mut out = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            out[(i, j)] = *m.at_2d::<f64>(i as i32, j as i32).map_err(cv)?;
        }
    }
    Ok(out)
}

fn vec_of(m: &Mat) -> Result<Vec<f64>, CalibrateError> {
    let n = m.total();
    (0..n)
        .map(|i| m.at::<f64>(i as i32).copied().map_err(cv))
        .collect()
}

/// The per-camera Zhang fits: (camera matrix, distortion, board normals in the camera).
struct Mono {
    k: Mat,
    d: Mat,
    normals: Vec<Vector3<f64>>,
    rel_sigma_f: f64,
    /// OpenCV's standard deviations of fx, fy, cx, cy (px).
    sigma: [f64; 4],
}

fn mono(
    board: &BoardSpec,
    views: &[ViewCorners],
    camera: usize,
    size: Size,
    flags: i32,
) -> Result<Mono, CalibrateError> {
    let mut k = Mat::default();
    let mut d = Mat::default();
    let mut rvecs = Vector::<Mat>::new();
    let mut tvecs = Vector::<Mat>::new();
    let mut sd_int = Mat::default();
    let mut sd_ext = Mat::default();
    let mut per_view = Mat::default();
    calib3d::calibrate_camera_extended(
        &object_points(board, views.len()),
        &image_points(views, camera),
        size,
        &mut k,
        &mut d,
        &mut rvecs,
        &mut tvecs,
        &mut sd_int,
        &mut sd_ext,
        &mut per_view,
        flags,
        criteria().map_err(cv)?,
    )
    .map_err(cv)?;
    let mut normals = Vec::new();
    for r in rvecs.iter() {
        let v = vec_of(&r)?;
        let rot = Rotation3::new(Vector3::new(v[0], v[1], v[2]));
        normals.push(rot * Vector3::z());
    }
    let kk = mat3(&k)?;
    let sd = vec_of(&sd_int)?;
    let rel_sigma_f = sd.first().copied().unwrap_or(f64::INFINITY) / kk[(0, 0)];
    let sigma = [0, 1, 2, 3].map(|i| sd.get(i).copied().unwrap_or(f64::NAN));
    Ok(Mono {
        k,
        d,
        normals,
        rel_sigma_f,
        sigma,
    })
}

struct Stereo {
    k: [Matrix3<f64>; 2],
    d: [[f64; 5]; 2],
    r: Matrix3<f64>,
    t: Vector3<f64>,
    rms: f64,
    per_view: Vec<[f64; 2]>,
}

fn stereo(
    board: &BoardSpec,
    views: &[ViewCorners],
    size: Size,
    guess: [(&Mat, &Mat); 2],
    flags: i32,
) -> Result<Stereo, CalibrateError> {
    let (mut k1, mut d1) = (guess[0].0.clone(), guess[0].1.clone());
    let (mut k2, mut d2) = (guess[1].0.clone(), guess[1].1.clone());
    let (mut r, mut t, mut e, mut f, mut per_view) = (
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
    );
    let rms = calib3d::stereo_calibrate_extended(
        &object_points(board, views.len()),
        &image_points(views, 0),
        &image_points(views, 1),
        &mut k1,
        &mut d1,
        &mut k2,
        &mut d2,
        size,
        &mut r,
        &mut t,
        &mut e,
        &mut f,
        &mut per_view,
        flags | calib3d::CALIB_USE_INTRINSIC_GUESS,
        criteria().map_err(cv)?,
    )
    .map_err(cv)?;
    let dist = |m: &Mat| -> Result<[f64; 5], CalibrateError> {
        let v = vec_of(m)?;
        let mut out = [0.0; 5];
        for (o, x) in out.iter_mut().zip(v) {
            *o = x;
        }
        Ok(out)
    };
    let pv = vec_of(&per_view)?;
    let tv = vec_of(&t)?;
    Ok(Stereo {
        k: [mat3(&k1)?, mat3(&k2)?],
        d: [dist(&d1)?, dist(&d2)?],
        r: mat3(&r)?,
        t: Vector3::new(tv[0], tv[1], tv[2]),
        rms,
        per_view: pv.chunks(2).map(|c| [c[0], c[1]]).collect(),
    })
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
}

/// Calibrates both cameras from views of `board` (each view's corners in both images).
pub fn calibrate(
    board: &BoardSpec,
    views: &[ViewCorners],
    resolution_px: [u32; 2],
    options: Options,
) -> Result<CamerasResult, CalibrateError> {
    if views.len() < MIN_VIEWS {
        return Err(CalibrateError::Input(format!(
            "{} usable views (board found in both images); at least {MIN_VIEWS} are needed, \
             15-20 in varied poses are recommended",
            views.len()
        )));
    }
    let size = Size::new(resolution_px[0] as i32, resolution_px[1] as i32);
    let flags = options.distortion.flags();
    let left = mono(board, views, 0, size, flags)?;
    let right = mono(board, views, 1, size, flags)?;

    // Degenerate poses first: every later number would be meaningless.
    let spread_deg = max_pairwise_angle_deg(&left.normals);
    if spread_deg < 5.0 || !(left.rel_sigma_f < 0.01) || !(right.rel_sigma_f < 0.01) {
        return Err(CalibrateError::Degenerate(format!(
            "the board's orientation varies by only {spread_deg:.1} degrees across the views \
             (focal length uncertain by {:.1} % / {:.1} %); tilt the board 20-30 degrees \
             about both of its axes, in different directions, between views",
            100.0 * left.rel_sigma_f,
            100.0 * right.rel_sigma_f
        )));
    }
    let full = stereo(
        board,
        views,
        size,
        [(&left.k, &left.d), (&right.k, &right.d)],
        flags,
    )?;
    let cameras = to_cameras(&full, resolution_px, options.pixel_size_mm);

    let mut warnings = Vec::new();
    if spread_deg < 15.0 {
        warnings.push(format!(
            "the board's orientation varies by only {spread_deg:.1} degrees across the \
             views: the focal lengths are poorly constrained; tilt it more"
        ));
    }
    warnings.extend(similar_views(views, &left.normals));
    warnings.extend(coverage(views, resolution_px));
    if views.len() < 10 {
        warnings.push(format!("only {} views: 15-20 are recommended", views.len()));
    }

    let spread = jackknife(board, views, size, &full, flags)?;
    let pp = spread
        .principal_px
        .iter()
        .flatten()
        .fold(0.0f64, |a, &b| a.max(b));
    if pp > 2.0 {
        warnings.push(format!(
            "the principal points are uncertain by up to ±{pp:.1} px: with a narrow lens they \
             trade against the lens decentring and the cameras' rotation, which keeps the rays \
             (and triangulation) right; more views, tilted further and nearer the image edges, \
             pin them down"
        ));
    }
    let reports = views
        .iter()
        .zip(&full.per_view)
        .zip(&left.normals)
        .map(|((v, e), n)| ViewReport {
            name: v.name.clone(),
            rms_px: *e,
            tilt_deg: n.z.abs().clamp(-1.0, 1.0).acos().to_degrees(),
        })
        .collect();
    Ok(CamerasResult {
        cameras,
        mono_sigma_px: [left.sigma, right.sigma],
        views: reports,
        rms_px: full.rms,
        baseline_mm: full.t.norm(),
        spread,
        warnings,
    })
}

fn to_cameras(s: &Stereo, resolution_px: [u32; 2], pixel_size_mm: f64) -> Cameras {
    // World = left camera. x_right = R x_left + T, so world_from_right = (Rᵀ, -Rᵀ T).
    let rt = s.r.transpose();
    let origin = -(rt * s.t);
    let camera = |i: usize, rotation: [[f64; 3]; 3], translation_mm: [f64; 3]| CameraCalibration {
        resolution_px,
        pixel_size_mm,
        camera_matrix: rows(&s.k[i]),
        distortion: s.d[i],
        world_from_camera: RigidTransform {
            rotation,
            translation_mm,
        },
    };
    Cameras {
        left: camera(0, rows(&Matrix3::identity()), [0.0; 3]),
        right: camera(1, rows(&rt), [origin.x, origin.y, origin.z]),
    }
}

fn max_pairwise_angle_deg(normals: &[Vector3<f64>]) -> f64 {
    let mut max: f64 = 0.0;
    for (i, a) in normals.iter().enumerate() {
        for b in &normals[i + 1..] {
            max = max.max(a.angle(b).to_degrees());
        }
    }
    max
}

/// Pairs of views whose board poses nearly coincide: they add no information.
fn similar_views(views: &[ViewCorners], normals: &[Vector3<f64>]) -> Vec<String> {
    let mut out = Vec::new();
    for i in 0..views.len() {
        for j in i + 1..views.len() {
            let angle = normals[i].angle(&normals[j]).to_degrees();
            let shift = views[i].corners[0]
                .iter()
                .zip(&views[j].corners[0])
                .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
                .fold(0.0, f64::max);
            if angle < 1.0 && shift < 20.0 {
                out.push(format!(
                    "views {} and {} show nearly the same pose ({angle:.2} degrees, corners \
                     within {shift:.0} px): one of them adds nothing",
                    views[i].name, views[j].name
                ));
            }
        }
    }
    out
}

/// Which image edges the corners never reach: distortion is unconstrained there.
fn coverage(views: &[ViewCorners], resolution_px: [u32; 2]) -> Vec<String> {
    let mut out = Vec::new();
    for (camera, name) in ["left", "right"].iter().enumerate() {
        let (w, h) = (f64::from(resolution_px[0]), f64::from(resolution_px[1]));
        let (mut x0, mut x1, mut y0, mut y1) = (w, 0.0f64, h, 0.0f64);
        for v in views {
            for p in &v.corners[camera] {
                x0 = x0.min(p[0]);
                x1 = x1.max(p[0]);
                y0 = y0.min(p[1]);
                y1 = y1.max(p[1]);
            }
        }
        let margin = 0.1;
        let mut missed = Vec::new();
        if x0 > margin * w {
            missed.push("left");
        }
        if x1 < (1.0 - margin) * w {
            missed.push("right");
        }
        if y0 > margin * h {
            missed.push("top");
        }
        if y1 < (1.0 - margin) * h {
            missed.push("bottom");
        }
        if !missed.is_empty() {
            out.push(format!(
                "{name} camera: the corners never come within 10 % of the image's {} edge \
                 (they span x {x0:.0}-{x1:.0}, y {y0:.0}-{y1:.0} px): the lens distortion \
                 there is extrapolated; add views with the board near those edges",
                missed.join(", ")
            ));
        }
    }
    out
}

/// Leave-one-out (jackknife) standard deviation of the stereo result.
fn jackknife(
    board: &BoardSpec,
    views: &[ViewCorners],
    size: Size,
    full: &Stereo,
    flags: i32,
) -> Result<Spread, CalibrateError> {
    let n = views.len();
    let mut samples: Vec<[f64; 10]> = Vec::with_capacity(n);
    for leave in 0..n {
        let subset: Vec<ViewCorners> = views
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != leave)
            .map(|(_, v)| v.clone())
            .collect();
        // The whole procedure again, from scratch: started from the full fit, the optimiser
        // barely moves along the weakly determined directions and the spread would flatter.
        let l = mono(board, &subset, 0, size, flags)?;
        let r = mono(board, &subset, 1, size, flags)?;
        let s = stereo(board, &subset, size, [(&l.k, &l.d), (&r.k, &r.d)], flags)?;
        let angle = Rotation3::from_matrix_unchecked(s.r * full.r.transpose()).angle();
        samples.push([
            s.k[0][(0, 0)],
            s.k[0][(1, 1)],
            s.k[1][(0, 0)],
            s.k[1][(1, 1)],
            s.k[0][(0, 2)],
            s.k[0][(1, 2)],
            s.k[1][(0, 2)],
            s.k[1][(1, 2)],
            s.t.norm(),
            angle.to_degrees(),
        ]);
    }
    let sd = |i: usize| {
        let mean = samples.iter().map(|s| s[i]).sum::<f64>() / n as f64;
        let ss: f64 = samples.iter().map(|s| (s[i] - mean).powi(2)).sum();
        ((n as f64 - 1.0) / n as f64 * ss).sqrt()
    };
    // The rotation's spread: its RMS angle from the full fit.
    let rot =
        ((n as f64 - 1.0) / n as f64 * samples.iter().map(|s| s[9] * s[9]).sum::<f64>()).sqrt();
    Ok(Spread {
        focal_px: [[sd(0), sd(1)], [sd(2), sd(3)]],
        principal_px: [[sd(4), sd(5)], [sd(6), sd(7)]],
        baseline_mm: sd(8),
        rotation_deg: rot,
    })
}
