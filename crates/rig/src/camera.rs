//! Pinhole camera with Brown–Conrady distortion (k1 k2 p1 p2 k3, OpenCV's model and order).

use nalgebra::{Matrix3, Point2, Point3, Rotation3, Unit, Vector3};

use calibration::{CameraCalibration, RigidTransform};

pub type Vec3 = Vector3<f64>;

#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub width_px: u32,
    pub height_px: u32,
    pub pixel_size_mm: f64,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1 k2 p1 p2 k3.
    pub distortion: [f64; 5],
    /// x_world = rotation · x_camera + centre.
    pub rotation: Rotation3<f64>,
    /// Optical centre (nodal point) in the world, mm.
    pub centre: Point3<f64>,
}

impl Camera {
    /// A camera at `centre` looking at `target`, image rows along +y (down) as far as possible.
    pub fn looking_at(
        centre: Point3<f64>,
        target: Point3<f64>,
        focal_mm: f64,
        pixel_size_mm: f64,
        distortion: [f64; 5],
    ) -> Camera {
        let z = (target - centre).normalize();
        let down = Vec3::y();
        let x = down.cross(&z).normalize();
        let y = z.cross(&x);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let f = focal_mm / pixel_size_mm;
        Camera {
            width_px: 1280,
            height_px: 1024,
            pixel_size_mm,
            fx: f,
            fy: f,
            cx: 639.5,
            cy: 511.5,
            distortion,
            rotation,
            centre,
        }
    }

    pub fn to_calibration(&self) -> CameraCalibration {
        let r = self.rotation.matrix();
        CameraCalibration {
            resolution_px: [self.width_px, self.height_px],
            pixel_size_mm: self.pixel_size_mm,
            camera_matrix: [
                [self.fx, 0.0, self.cx],
                [0.0, self.fy, self.cy],
                [0.0, 0.0, 1.0],
            ],
            distortion: self.distortion,
            world_from_camera: RigidTransform {
                rotation: [
                    [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                    [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                    [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
                ],
                translation_mm: [self.centre.x, self.centre.y, self.centre.z],
            },
        }
    }

    pub fn from_calibration(c: &CameraCalibration) -> Camera {
        let r = c.world_from_camera.rotation;
        let m = Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        );
        let t = c.world_from_camera.translation_mm;
        Camera {
            width_px: c.resolution_px[0],
            height_px: c.resolution_px[1],
            pixel_size_mm: c.pixel_size_mm,
            fx: c.camera_matrix[0][0],
            fy: c.camera_matrix[1][1],
            cx: c.camera_matrix[0][2],
            cy: c.camera_matrix[1][2],
            distortion: c.distortion,
            rotation: Rotation3::from_matrix_unchecked(m),
            centre: Point3::new(t[0], t[1], t[2]),
        }
    }

    /// Lens distortion of normalised image coordinates.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        calibration::lens::distort(&self.distortion, x, y)
    }

    /// Inverse of [`Camera::distort`].
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        calibration::lens::undistort(&self.distortion, xd, yd)
    }

    /// World point -> pixel (centre of the top-left pixel is (0, 0)); `None` behind the camera.
    pub fn project(&self, world: &Point3<f64>) -> Option<Point2<f64>> {
        let local = self.rotation.inverse() * (world - self.centre);
        if local.z <= 0.0 {
            return None;
        }
        let (x, y) = self.distort(local.x / local.z, local.y / local.z);
        Some(Point2::new(self.fx * x + self.cx, self.fy * y + self.cy))
    }

    /// Pixel with distortion removed (the ideal pinhole camera's pixel).
    pub fn undistort_pixel(&self, pixel: Point2<f64>) -> Point2<f64> {
        let (x, y) = self.undistort((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        Point2::new(self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// The world ray seen by `pixel`.
    pub fn ray(&self, pixel: Point2<f64>) -> Unit<Vec3> {
        let (x, y) = self.undistort((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        Unit::new_normalize(self.rotation * Vec3::new(x, y, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera::looking_at(
            Point3::new(100.0, -40.0, 0.0),
            Point3::new(0.0, 0.0, 400.0),
            50.0,
            0.0048,
            [-0.05, 0.1, 0.0002, -0.0001, 0.0],
        )
    }

    #[test]
    fn a_ray_through_a_projected_point_passes_through_it() {
        let cam = camera();
        let world = Point3::new(3.0, -2.0, 395.0);
        let pixel = cam.project(&world).unwrap();
        let ray = cam.ray(pixel);
        let to = (world - cam.centre).normalize();
        assert!((ray.into_inner() - to).norm() < 1e-12);
    }

    #[test]
    fn the_target_is_at_the_principal_point() {
        let cam = camera();
        let p = cam.project(&Point3::new(0.0, 0.0, 400.0)).unwrap();
        assert!((p.x - 639.5).abs() < 1e-9 && (p.y - 511.5).abs() < 1e-9);
    }

    #[test]
    fn calibration_round_trips() {
        let cam = camera();
        assert_eq!(
            Camera::from_calibration(&cam.to_calibration()).project(&Point3::new(1.0, 2.0, 390.0)),
            cam.project(&Point3::new(1.0, 2.0, 390.0))
        );
    }
}
