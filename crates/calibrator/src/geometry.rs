//! Stereo triangulation through the calibrated lenses, shared by the LED method and the check.

use calibration::Cameras;
use nalgebra::{Point3, Vector3};

/// The midpoint of the closest approach of the two cameras' rays through `left` and `right`
/// (distorted pixels), and the rays' gap there (mm). `None` for parallel rays.
pub fn triangulate(
    cameras: &Cameras,
    left: [f64; 2],
    right: [f64; 2],
) -> Option<(Point3<f64>, f64)> {
    let o1 = Point3::from(cameras.left.centre_mm());
    let o2 = Point3::from(cameras.right.centre_mm());
    let d1 = Vector3::from(cameras.left.ray_world(left));
    let d2 = Vector3::from(cameras.right.ray_world(right));
    let w = o1 - o2;
    let (b, d, e) = (d1.dot(&d2), d1.dot(&w), d2.dot(&w));
    let denom = 1.0 - b * b;
    if !(denom > 1e-12) {
        return None;
    }
    let s = (b * e - d) / denom;
    let t = (e - b * d) / denom;
    let p1 = o1 + d1 * s;
    let p2 = o2 + d2 * t;
    Some((
        Point3::from((p1.coords + p2.coords) / 2.0),
        (p1 - p2).norm(),
    ))
}

/// Distance (px) of `right` from the epipolar curve of `left`: the right image's distance
/// between `right` and the projection of the closest point of the left ray.
pub fn epipolar_error_px(cameras: &Cameras, left: [f64; 2], right: [f64; 2]) -> Option<f64> {
    let (point, _) = triangulate(cameras, left, right)?;
    let o1 = Point3::from(cameras.left.centre_mm());
    let d1 = Vector3::from(cameras.left.ray_world(left));
    // The left ray's point nearest to the triangulated point, seen by the right camera.
    let on_ray = o1 + d1 * (point - o1).dot(&d1);
    let o2 = Point3::from(cameras.right.centre_mm());
    let d2 = Vector3::from(cameras.right.ray_world(right));
    // Perpendicular distance in the right image of the left ray from the right ray, in px:
    // the gap at the left ray's point, over its depth, times the focal length.
    let depth = (on_ray - o2).dot(&d2).max(1e-9);
    let gap = ((on_ray - o2) - d2 * (on_ray - o2).dot(&d2)).norm();
    Some(gap / depth * cameras.right.camera_matrix[0][0])
}
