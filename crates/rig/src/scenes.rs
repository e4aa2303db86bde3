//! Calibration scenes rendered by the same cameras and sensor as the eye:
//! - a checkerboard (9x6 inner corners at 3.5 mm, like the thesis) in many poses, seen by both
//!   cameras, for Zhang's method and stereo calibration;
//! - the thesis's LED scene: a flat mirror in front of the rig, so both cameras see the
//!   virtual rig, with a small checkerboard of known pose fixed on a camera housing and the
//!   LEDs lit. The rig's field of view is narrow (49 x 39 mm at 400 mm), so one mirror pose
//!   shows one LED and its board: the scene has a view per LED, each with its own mirror.

use nalgebra::{Point2, Point3, Rotation3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Vec3};
use crate::layout::Layout;
use crate::noise::{Rng, mix};
use crate::render::SCALE;
use crate::sensor::{Sensor, SensorSettings};

const BLACK: f32 = 0.08;
const WHITE: f32 = 0.80;
const BACKDROP: f32 = 0.12;
const LED_DN: f32 = 1400.0;
const LED_RADIUS_MM: f64 = 1.5;

/// A planar checkerboard: inner corners at (i, j) * square in its own frame (z = 0 plane,
/// +z toward the cameras), with one square of border all round.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Board {
    pub inner_corners: [usize; 2],
    pub square_mm: f64,
}

impl Board {
    pub const THESIS: Board = Board {
        inner_corners: [9, 6],
        square_mm: 3.5,
    };
    /// The small board fixed on a camera housing for the mirror scene.
    pub const HOUSING: Board = Board {
        inner_corners: [4, 3],
        square_mm: 2.0,
    };

    /// Reflectance at board coordinates (mm), or `None` off the board.
    fn at(&self, u: f64, v: f64) -> Option<f32> {
        let (fu, fv) = (u / self.square_mm, v / self.square_mm);
        let (ni, nj) = (self.inner_corners[0] as f64, self.inner_corners[1] as f64);
        // A white margin around the pattern, as on a printed board.
        if fu < -1.75 || fv < -1.75 || fu > ni + 0.75 || fv > nj + 0.75 {
            return None;
        }
        if fu < -1.0 || fv < -1.0 || fu >= ni || fv >= nj {
            return Some(WHITE);
        }
        let (i, j) = (fu.floor() as i64, fv.floor() as i64);
        Some(if (i + j).rem_euclid(2) == 0 {
            BLACK
        } else {
            WHITE
        })
    }

    /// Distance (mm) to the nearest square edge, for supersampling.
    fn edge_distance(&self, u: f64, v: f64) -> f64 {
        let f = |x: f64| {
            let r = (x / self.square_mm).rem_euclid(1.0);
            r.min(1.0 - r) * self.square_mm
        };
        f(u).min(f(v))
    }

    pub fn corners(&self, pose: &Pose) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        for j in 0..self.inner_corners[1] {
            for i in 0..self.inner_corners[0] {
                out.push(pose.to_world(i as f64 * self.square_mm, j as f64 * self.square_mm));
            }
        }
        out
    }
}

/// World pose of a board: x_world = rotation · x_board + origin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rotation: [[f64; 3]; 3],
    pub origin_mm: [f64; 3],
}

impl Pose {
    fn new(rotation: Rotation3<f64>, origin: Point3<f64>) -> Pose {
        let m = rotation.matrix();
        Pose {
            rotation: [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ],
            origin_mm: origin.coords.into(),
        }
    }

    fn rotation(&self) -> Rotation3<f64> {
        let r = self.rotation;
        Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        ))
    }

    pub fn to_world(&self, u: f64, v: f64) -> Point3<f64> {
        Point3::from(self.origin_mm) + self.rotation() * Vec3::new(u, v, 0.0)
    }

    /// Board coordinates where a ray meets the board's plane, if in front of the origin.
    fn hit(&self, origin: &Point3<f64>, dir: &Vec3) -> Option<(f64, f64)> {
        let r = self.rotation();
        let normal = r * Vec3::z();
        let denom = dir.dot(&normal);
        if denom.abs() < 1e-12 {
            return None;
        }
        let t = (Point3::from(self.origin_mm) - origin).dot(&normal) / denom;
        if t <= 0.0 {
            return None;
        }
        let local = r.inverse() * (origin + dir * t - Point3::from(self.origin_mm));
        Some((local.x, local.y))
    }
}

/// A flat mirror: the plane through `point_mm` with unit `normal` (toward the rig).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mirror {
    pub normal: [f64; 3],
    pub point_mm: [f64; 3],
}

impl Mirror {
    /// The mirror that shows the real point `from` at the virtual point `to`.
    pub fn between(from: &Point3<f64>, to: &Point3<f64>) -> Mirror {
        let normal = (from - to).normalize();
        let mid = Point3::from((from.coords + to.coords) / 2.0);
        Mirror {
            normal: normal.into(),
            point_mm: mid.coords.into(),
        }
    }

    fn n(&self) -> Vec3 {
        Vec3::from(self.normal)
    }

    pub fn reflect_point(&self, x: &Point3<f64>) -> Point3<f64> {
        let n = self.n();
        x - n * (2.0 * (x - Point3::from(self.point_mm)).dot(&n))
    }

    fn reflect_dir(&self, d: &Vec3) -> Vec3 {
        let n = self.n();
        d - n * (2.0 * d.dot(&n))
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoardView {
    pub pose: Pose,
    /// Inner corners, row by row (i fastest), in each camera's image (px, distorted).
    pub corners_px: [Vec<[f64; 2]>; 2],
}

fn project_all(camera: &Camera, points: &[Point3<f64>]) -> Vec<[f64; 2]> {
    points
        .iter()
        .map(|p| camera.project(p).map_or([f64::NAN; 2], |q| [q.x, q.y]))
        .collect()
}

/// `n` board poses around the cameras' convergence point, every corner seen by both cameras.
pub fn board_poses(layout: &Layout, board: &Board, n: usize, seed: u64) -> Vec<Pose> {
    let mut rng = Rng::new(seed ^ 0xB0A2D);
    let size = Vec3::new(
        (board.inner_corners[0] - 1) as f64,
        (board.inner_corners[1] - 1) as f64,
        0.0,
    ) * board.square_mm;
    let target = Point3::new(0.0, 0.0, 400.0);
    let mut poses = Vec::new();
    let mut attempts = 0;
    while poses.len() < n && attempts < 10_000 {
        attempts += 1;
        let tilt_x = (rng.uniform() - 0.5) * 50f64.to_radians();
        let tilt_y = (rng.uniform() - 0.5) * 50f64.to_radians();
        let spin = (rng.uniform() - 0.5) * 40f64.to_radians();
        // Facing the cameras: the board's +z toward -z of the world.
        let rotation = Rotation3::from_euler_angles(std::f64::consts::PI + tilt_x, tilt_y, spin);
        let centre = target
            + Vec3::new(
                (rng.uniform() - 0.5) * 16.0,
                (rng.uniform() - 0.5) * 12.0,
                (rng.uniform() - 0.5) * 60.0,
            );
        let origin = centre - rotation * (size / 2.0);
        let pose = Pose::new(rotation, origin);
        let corners = board.corners(&pose);
        let inside = layout.cameras.iter().all(|cam| {
            corners.iter().all(|c| {
                cam.project(c).is_some_and(|p| {
                    p.x > 25.0
                        && p.y > 25.0
                        && p.x < cam.width_px as f64 - 26.0
                        && p.y < cam.height_px as f64 - 26.0
                })
            })
        });
        if inside {
            poses.push(pose);
        }
    }
    poses
}

/// What one camera sees along a world ray: reflectance x SCALE (DN before the sensor).
fn trace(
    camera: &Camera,
    dir: &Vec3,
    boards: &[(Board, Pose)],
    leds: &[Point3<f64>],
    mirror: Option<&Mirror>,
) -> (f32, bool) {
    let (origin, dir) = match mirror {
        Some(m) => {
            // Through the mirror: the reflected ray from the mirror point.
            let n = m.n();
            let denom = dir.dot(&n);
            if denom.abs() < 1e-12 {
                return (BACKDROP * SCALE, false);
            }
            let t = (Point3::from(m.point_mm) - camera.centre).dot(&n) / denom;
            if t <= 0.0 {
                return (BACKDROP * SCALE, false);
            }
            (camera.centre + dir * t, m.reflect_dir(dir))
        }
        None => (camera.centre, *dir),
    };
    for l in leds {
        // LEDs face the mirror (+z).
        let denom = dir.z;
        if denom.abs() > 1e-12 {
            let t = (l.z - origin.z) / denom;
            if t > 0.0 {
                let hit = origin + dir * t;
                let r = ((hit.x - l.x).powi(2) + (hit.y - l.y).powi(2)).sqrt();
                if r < LED_RADIUS_MM + 0.3 {
                    let edge = ((LED_RADIUS_MM + 0.3 - r) / 0.6).clamp(0.0, 1.0) as f32;
                    return (
                        LED_DN * edge + BACKDROP * SCALE * (1.0 - edge),
                        r > LED_RADIUS_MM - 0.3,
                    );
                }
            }
        }
    }
    for (board, pose) in boards {
        if let Some((u, v)) = pose.hit(&origin, &dir)
            && let Some(value) = board.at(u, v)
        {
            return (value * SCALE, board.edge_distance(u, v) < 0.08);
        }
    }
    (BACKDROP * SCALE, false)
}

/// Renders a calibration scene for one camera (4x4 supersampling at every edge).
pub fn render_scene(
    camera: &Camera,
    boards: &[(Board, Pose)],
    leds: &[Point3<f64>],
    mirror: Option<&Mirror>,
    sensor: SensorSettings,
    stream: u64,
) -> Vec<u8> {
    let (w, h) = (camera.width_px as usize, camera.height_px as usize);
    let sensor = Sensor::new(sensor, w, h);
    let mut out = vec![0u8; w * h];
    let mut row = vec![0f32; w];
    for y in 0..h {
        for (x, value) in row.iter_mut().enumerate() {
            let dir = camera.ray(Point2::new(x as f64, y as f64)).into_inner();
            let (v, edge) = trace(camera, &dir, boards, leds, mirror);
            *value = if edge {
                let mut sum = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let p = Point2::new(
                            x as f64 + (sx as f64 + 0.5) / 4.0 - 0.5,
                            y as f64 + (sy as f64 + 0.5) / 4.0 - 0.5,
                        );
                        sum += trace(camera, &camera.ray(p).into_inner(), boards, leds, mirror).0;
                    }
                }
                sum / 16.0
            } else {
                v
            };
        }
        sensor.expose_row(&row, y * w, mix(stream), &mut out[y * w..(y + 1) * w]);
    }
    out
}

/// The checkerboard views: poses and the exact corner pixels in both cameras.
pub fn checkerboard_views(layout: &Layout, board: &Board, n: usize, seed: u64) -> Vec<BoardView> {
    board_poses(layout, board, n, seed)
        .into_iter()
        .map(|pose| {
            let corners = board.corners(&pose);
            BoardView {
                pose,
                corners_px: [
                    project_all(&layout.cameras[0], &corners),
                    project_all(&layout.cameras[1], &corners),
                ],
            }
        })
        .collect()
}

/// One view of the LED scene: the mirror, the housing board and the LED it shows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MirrorView {
    pub led: usize,
    pub mirror: Mirror,
    pub board: Board,
    /// The housing board's real pose (known: it is fixed to the camera).
    pub board_pose: Pose,
    /// Virtual images of the board's inner corners in each camera (px).
    pub corners_px: [Vec<[f64; 2]>; 2],
    /// The LED's real position and its virtual image in each camera.
    pub led_mm: [f64; 3],
    pub led_px: [[f64; 2]; 2],
}

/// A housing board beside LED `led`, on the housing of the camera nearest to it.
fn housing_board(layout: &Layout, led: &Point3<f64>) -> Pose {
    let camera = layout
        .cameras
        .iter()
        .min_by(|a, b| (a.centre - led).norm().total_cmp(&(b.centre - led).norm()))
        .unwrap_or(&layout.cameras[0]);
    // Halfway between the lens and the LED, facing forward (+z): x along world x, y down.
    let centre = Point3::from((camera.centre.coords + led.coords) / 2.0) + Vec3::new(0.0, 0.0, 2.0);
    let size = Vec3::new(
        (Board::HOUSING.inner_corners[0] - 1) as f64,
        (Board::HOUSING.inner_corners[1] - 1) as f64,
        0.0,
    ) * Board::HOUSING.square_mm;
    let rotation = Rotation3::identity();
    Pose::new(rotation, centre - size / 2.0)
}

pub fn mirror_views(layout: &Layout) -> Vec<MirrorView> {
    let target = Point3::new(0.0, 0.0, 400.0);
    layout
        .leds
        .iter()
        .enumerate()
        .map(|(i, led)| {
            let board_pose = housing_board(layout, led);
            let board_centre = board_pose.to_world(
                (Board::HOUSING.inner_corners[0] - 1) as f64 * Board::HOUSING.square_mm / 2.0,
                (Board::HOUSING.inner_corners[1] - 1) as f64 * Board::HOUSING.square_mm / 2.0,
            );
            let middle = Point3::from((board_centre.coords + led.coords) / 2.0);
            let mirror = Mirror::between(&middle, &target);
            let corners: Vec<_> = Board::HOUSING
                .corners(&board_pose)
                .iter()
                .map(|c| mirror.reflect_point(c))
                .collect();
            let virtual_led = mirror.reflect_point(led);
            let led_px = [0, 1].map(|j| {
                layout.cameras[j]
                    .project(&virtual_led)
                    .map_or([f64::NAN; 2], |p| [p.x, p.y])
            });
            MirrorView {
                led: i,
                mirror,
                board: Board::HOUSING,
                board_pose,
                corners_px: [
                    project_all(&layout.cameras[0], &corners),
                    project_all(&layout.cameras[1], &corners),
                ],
                led_mm: led.coords.into(),
                led_px,
            }
        })
        .collect()
}

/// Renders one mirror view for camera `camera` (only the view's LED is lit).
pub fn render_mirror_view(
    layout: &Layout,
    view: &MirrorView,
    camera: usize,
    sensor: SensorSettings,
    stream: u64,
) -> Vec<u8> {
    let led = Point3::from(view.led_mm);
    render_scene(
        &layout.cameras[camera],
        &[(view.board, view.board_pose)],
        &[led],
        Some(&view.mirror),
        sensor,
        stream,
    )
}

pub fn render_board_view(
    layout: &Layout,
    board: &Board,
    view: &BoardView,
    camera: usize,
    sensor: SensorSettings,
    stream: u64,
) -> Vec<u8> {
    render_scene(
        &layout.cameras[camera],
        &[(*board, view.pose)],
        &[],
        None,
        sensor,
        stream,
    )
}
