//! The pinhole-plus-Brown–Conrady lens of a calibrated camera: pixels to ideal (undistorted)
//! pixels and world points to pixels, as every consumer of image positions needs them.

use crate::CameraCalibration;

/// Brown–Conrady distortion (OpenCV's model, k1 k2 p1 p2 k3) of normalised image
/// coordinates: the one lens model of the project (the rig renders with it too).
pub fn distort(distortion: &[f64; 5], x: f64, y: f64) -> (f64, f64) {
    let [k1, k2, p1, p2, k3] = *distortion;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )
}

/// Inverse of [`distort`] by fixed-point iteration (converges for realistic lenses).
pub fn undistort(distortion: &[f64; 5], xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let (dx, dy) = distort(distortion, x, y);
        x -= dx - xd;
        y -= dy - yd;
    }
    (x, y)
}

impl CameraCalibration {
    fn intrinsics(&self) -> (f64, f64, f64, f64) {
        let k = self.camera_matrix;
        (k[0][0], k[1][1], k[0][2], k[1][2])
    }

    /// Lens distortion of normalised image coordinates.
    pub fn distort_normalised(&self, x: f64, y: f64) -> (f64, f64) {
        distort(&self.distortion, x, y)
    }

    /// Distortion removed from normalised image coordinates.
    pub fn undistort_normalised(&self, xd: f64, yd: f64) -> (f64, f64) {
        undistort(&self.distortion, xd, yd)
    }

    /// A pixel of the real camera as the pixel of the ideal pinhole camera with the same
    /// camera matrix.
    pub fn undistort_pixel(&self, pixel: [f64; 2]) -> [f64; 2] {
        let (fx, fy, cx, cy) = self.intrinsics();
        let (x, y) = self.undistort_normalised((pixel[0] - cx) / fx, (pixel[1] - cy) / fy);
        [fx * x + cx, fy * y + cy]
    }

    /// A point in the camera's own frame (mm) to its pixel; `None` behind the camera.
    pub fn project_camera_point(&self, local: [f64; 3]) -> Option<[f64; 2]> {
        if !(local[2] > 0.0) {
            return None;
        }
        let (fx, fy, cx, cy) = self.intrinsics();
        let (x, y) = self.distort_normalised(local[0] / local[2], local[1] / local[2]);
        Some([fx * x + cx, fy * y + cy])
    }

    /// A world point (mm) in the camera's frame.
    pub fn camera_from_world(&self, world: [f64; 3]) -> [f64; 3] {
        let r = self.world_from_camera.rotation;
        let t = self.world_from_camera.translation_mm;
        let d = [world[0] - t[0], world[1] - t[1], world[2] - t[2]];
        // The inverse of a rotation is its transpose.
        [0, 1, 2].map(|i| r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2])
    }

    /// A world point (mm) to its pixel; `None` behind the camera.
    pub fn project_world(&self, world: [f64; 3]) -> Option<[f64; 2]> {
        self.project_camera_point(self.camera_from_world(world))
    }

    /// The camera's nodal point (centre of projection) in the world, mm.
    pub fn centre_mm(&self) -> [f64; 3] {
        self.world_from_camera.translation_mm
    }

    /// The world direction (unit) of the ray seen by `pixel`.
    pub fn ray_world(&self, pixel: [f64; 2]) -> [f64; 3] {
        let (fx, fy, cx, cy) = self.intrinsics();
        let (x, y) = self.undistort_normalised((pixel[0] - cx) / fx, (pixel[1] - cy) / fy);
        let r = self.world_from_camera.rotation;
        let d = [0, 1, 2].map(|i| r[i][0] * x + r[i][1] * y + r[i][2]);
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        d.map(|v| v / n)
    }
}

impl crate::Calibration {
    /// The point of camera `camera`'s (0 left, 1 right) optical axis closest to the other
    /// camera's axis: where the rig puts the eye. `None` for parallel axes or a point
    /// behind the camera.
    pub fn axes_meet_mm(&self, camera: usize) -> Option<[f64; 3]> {
        let cams = [&self.cameras.left, &self.cameras.right];
        let (this, other) = (cams[camera.min(1)], cams[1 - camera.min(1)]);
        let axis = |c: &CameraCalibration| {
            let k = c.camera_matrix;
            (c.centre_mm(), c.ray_world([k[0][2], k[1][2]]))
        };
        let ((o1, d1), (o2, d2)) = (axis(this), axis(other));
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let w = [o1[0] - o2[0], o1[1] - o2[1], o1[2] - o2[2]];
        let (b, d, e) = (dot(d1, d2), dot(d1, w), dot(d2, w));
        let denom = 1.0 - b * b;
        if !(denom > 1e-9) {
            return None;
        }
        let t = (b * e - d) / denom;
        (t > 0.0).then(|| [0, 1, 2].map(|i| o1[i] + d1[i] * t))
    }
}

#[cfg(test)]
mod tests {
    use crate::{CameraCalibration, RigidTransform};

    fn camera() -> CameraCalibration {
        CameraCalibration {
            resolution_px: [1280, 1024],
            pixel_size_mm: 0.0048,
            camera_matrix: [
                [10417.0, 0.0, 639.5],
                [0.0, 10410.0, 511.5],
                [0.0, 0.0, 1.0],
            ],
            distortion: [-0.3, 0.9, 0.0004, -0.0003, 0.0],
            world_from_camera: RigidTransform {
                rotation: [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]],
                translation_mm: [10.0, -5.0, 3.0],
            },
        }
    }

    #[test]
    fn undistortion_inverts_distortion_to_a_micro_pixel() {
        let c = camera();
        for world in [[400.0, 20.0, -30.0], [390.0, -25.0, 8.0], [410.0, 0.0, 0.0]] {
            let local = c.camera_from_world(world);
            let ideal = [
                10417.0 * local[0] / local[2] + 639.5,
                10410.0 * local[1] / local[2] + 511.5,
            ];
            let Some(pixel) = c.project_world(world) else {
                panic!("{world:?} is in front of the camera");
            };
            let back = c.undistort_pixel(pixel);
            assert!((back[0] - ideal[0]).abs() < 1e-6 && (back[1] - ideal[1]).abs() < 1e-6);
            // The ray through the pixel passes through the point.
            let ray = c.ray_world(pixel);
            let o = c.centre_mm();
            let v = [0, 1, 2].map(|i| world[i] - o[i]);
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            for i in 0..3 {
                assert!((v[i] / n - ray[i]).abs() < 1e-9, "{ray:?} vs {v:?}");
            }
        }
    }
}
