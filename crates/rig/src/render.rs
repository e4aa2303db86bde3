//! The renderer of one camera: a ray per pixel through the lens model into the eye, with
//! refraction at the cornea for the iris and pupil, the sclera and lids around them, the
//! LEDs' glints added analytically, then the sensor.
//!
//! Cached between frames: the ray of every pixel (the camera does not move) and the skin
//! background. Per frame only the eye's region is traced; pixels at the pupil edge and the
//! lid margins are supersampled 4x4 so sub-pixel ground truth holds in the picture too.

use nalgebra::Point3;

use crate::camera::{Camera, Vec3};
use crate::eye::{EyeGeometry, EyeModel, EyeState};
use crate::iris::Iris;
use crate::noise::{lattice, mix};

use crate::cornea::Cornea;
use crate::optics::{ray_sphere, refract};
use crate::sensor::{Sensor, SensorSettings};

/// DN per unit reflectance at nominal exposure (shared with the calibration scenes).
pub(crate) const SCALE: f32 = 215.0;
const SKIN: f32 = 0.62;
// Lids are the same skin as around the eye.
const LID: f32 = SKIN;
const LASH: f32 = 0.32;
const SCLERA: f32 = 0.80;
const PUPIL: f32 = 0.035;
const LIMBUS: f32 = 0.25;
/// Corneal reflection of the dim surroundings, added to what is seen through the cornea.
const CORNEAL_SHEEN: f32 = 0.01;
const GLINT_PEAK_DN: f32 = 1100.0;
const GLINT_SIGMA_PX: f64 = 1.1;
/// A sample this close to an edge (mm, on the surface it lies on) is supersampled.
/// About 1.5 px on the eye: wider than a pixel's footprint at 400 mm.
const EDGE_MM: f64 = 0.06;
/// Samples per side at the pupil edge (the detector's sub-pixel truth) and at lid margins.
const SUPER_PUPIL: usize = 4;
const SUPER_LID: usize = 2;

pub struct Renderer {
    model: EyeModel,
    camera: Camera,
    leds: Vec<Point3<f64>>,
    width: usize,
    height: usize,
    rays: Vec<Vec3>,
    background: Vec<f32>,
    iris: Iris,
    sensor: Sensor,
    seed: u64,
    region: Vec<f32>,
}

/// One shaded sample: reflectance, and whether it lies close to an edge.
struct Sample {
    value: f32,
    /// Samples per side this pixel needs: 1, or more at an edge.
    samples: usize,
}

impl Renderer {
    pub fn new(
        model: EyeModel,
        camera: Camera,
        leds: Vec<Point3<f64>>,
        sensor: SensorSettings,
        seed: u64,
    ) -> Renderer {
        let (width, height) = (camera.width_px as usize, camera.height_px as usize);
        let mut rays = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                rays.push(
                    camera
                        .ray(nalgebra::Point2::new(x as f64, y as f64))
                        .into_inner(),
                );
            }
        }
        let background: Vec<f32> = (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64, (i / width) as f64);
                let coarse = smooth2(seed ^ 0x51, x / 97.0, y / 97.0);
                let fine = smooth2(seed ^ 0x52, x / 9.0, y / 9.0);
                (SKIN + 0.05 * coarse as f32 + 0.015 * fine as f32) * SCALE
            })
            .collect();
        let sensor = Sensor::new(sensor, width, height);
        Renderer {
            model,
            sensor,
            camera,
            leds,
            width,
            height,
            rays,
            background,
            iris: Iris::new(seed ^ 0x1215, 0.8, 6.0),
            seed,
            region: Vec::new(),
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Renders the frame exposed over `states` (one state for a still eye, several spread
    /// over the exposure for motion blur) into `out` (width x height Mono8).
    pub fn render(&mut self, states: &[EyeState], stream: u64, out: &mut [u8]) {
        let geometries: Vec<EyeGeometry> = states.iter().map(|s| s.geometry(&self.model)).collect();
        let (x0, y0, x1, y1) = self.region_of(states, &geometries);
        let (rw, rh) = (x1 - x0, y1 - y0);
        self.region.clear();
        self.region.resize(rw * rh, 0.0);
        let weight = 1.0 / states.len() as f32;
        for (state, g) in states.iter().zip(&geometries) {
            let cornea = &Cornea::new(&self.model, g);
            for ry in 0..rh {
                for rx in 0..rw {
                    let (x, y) = (x0 + rx, y0 + ry);
                    let dir = self.rays[y * self.width + x];
                    let sample = self.shade(state, g, cornea, &dir, (x, y));
                    let value = if sample.samples > 1 {
                        self.supersample(state, g, cornea, x, y, sample.samples)
                    } else {
                        sample.value
                    };
                    self.region[ry * rw + rx] += value * weight * SCALE;
                }
            }
            self.add_glints(g, weight, (x0, y0, rw, rh));
        }
        let stream = mix(self.seed ^ stream);
        let mut row = vec![0f32; self.width];
        for y in 0..self.height {
            let start = y * self.width;
            let line = &mut out[start..start + self.width];
            if y >= y0 && y < y1 {
                row.copy_from_slice(&self.background[start..start + self.width]);
                row[x0..x1].copy_from_slice(&self.region[(y - y0) * rw..(y - y0 + 1) * rw]);
                self.sensor.expose_row(&row, start, stream, line);
            } else {
                let background = &self.background[start..start + self.width];
                self.sensor.expose_row(background, start, stream, line);
            }
        }
    }

    /// Pixel bounds of what the eye can change: the eyeball between the lid margins (with
    /// the lashes) and the corneal bulge. Everything else is the cached skin.
    fn region_of(
        &self,
        states: &[EyeState],
        geometries: &[EyeGeometry],
    ) -> (usize, usize, usize, usize) {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let mut grow = |p: Option<nalgebra::Point2<f64>>| {
            if let Some(p) = p {
                x0 = x0.min(p.x);
                x1 = x1.max(p.x);
                y0 = y0.min(p.y);
                y1 = y1.max(p.y);
            }
        };
        let m = &self.model;
        let r = m.eyeball_radius_mm;
        for (state, g) in states.iter().zip(geometries) {
            let (upper, lower) = crate::eye::lid_angles(m, state.lid_closure);
            let (hx, hy, hz) = (
                state.head * Vec3::x(),
                state.head * Vec3::y(),
                state.head * Vec3::z(),
            );
            // Lid margin arcs on the eyeball, a little beyond the margins for the lashes; the
            // upper lid never rises above its open position.
            let up = (upper.max(-lower) + 3.0)
                .min(m.upper_lid_open_deg + 3.0)
                .to_radians();
            let down = (lower + 2.0).to_radians();
            for k in 0..=32 {
                let theta = (k as f64 / 32.0 - 0.5) * std::f64::consts::PI;
                let (s, c) = theta.sin_cos();
                let above = hy * -up.sin() + hz * up.cos();
                let below = hy * down.sin() + hz * down.cos();
                grow(
                    self.camera
                        .project(&(g.d + (hx * s + above * c) * (r + 0.3))),
                );
                grow(
                    self.camera
                        .project(&(g.d + (hx * s + below * c) * (r + 0.3))),
                );
            }
            // The cornea stands out of the eyeball sphere.
            for k in 0..16 {
                let phi = k as f64 / 16.0 * std::f64::consts::TAU;
                let limbus = g.c + g.axis.into_inner() * m.limbus_offset_mm();
                let rim = (g.iris_x * phi.cos() + g.iris_y * phi.sin())
                    * (m.cornea_radius_mm.powi(2) - m.limbus_offset_mm().powi(2)).sqrt();
                grow(self.camera.project(&(limbus + rim)));
            }
            grow(
                self.camera
                    .project(&(g.c + g.axis.into_inner() * m.cornea_radius_mm)),
            );
        }
        let clamp = |v: f64, hi: usize| (v.max(0.0) as usize).min(hi);
        (
            clamp(x0 - 3.0, self.width),
            clamp(y0 - 3.0, self.height),
            clamp(x1 + 4.0, self.width),
            clamp(y1 + 4.0, self.height),
        )
    }

    /// The world ray at a (sub-)pixel position, interpolated from the cached table.
    fn ray_at(&self, x: f64, y: f64) -> Vec3 {
        let xi = (x.floor().max(0.0) as usize).min(self.width - 2);
        let yi = (y.floor().max(0.0) as usize).min(self.height - 2);
        let (fx, fy) = (x - xi as f64, y - yi as f64);
        let at = |xx: usize, yy: usize| self.rays[yy * self.width + xx];
        let top = at(xi, yi) * (1.0 - fx) + at(xi + 1, yi) * fx;
        let bottom = at(xi, yi + 1) * (1.0 - fx) + at(xi + 1, yi + 1) * fx;
        (top * (1.0 - fy) + bottom * fy).normalize()
    }

    fn supersample(
        &self,
        state: &EyeState,
        g: &EyeGeometry,
        cornea: &Cornea,
        x: usize,
        y: usize,
        n: usize,
    ) -> f32 {
        let mut sum = 0.0;
        for sy in 0..n {
            for sx in 0..n {
                let (ox, oy) = (
                    (sx as f64 + 0.5) / n as f64 - 0.5,
                    (sy as f64 + 0.5) / n as f64 - 0.5,
                );
                let dir = self.ray_at(x as f64 + ox, y as f64 + oy);
                sum += self.shade(state, g, cornea, &dir, (x, y)).value;
            }
        }
        sum / (n * n) as f32
    }

    fn lid_or_skin(&self, g: &EyeGeometry, x: &Point3<f64>, pixel: (usize, usize)) -> Sample {
        let v = x - g.d;
        let upper = v.dot(&g.upper_lid);
        let lower = v.dot(&g.lower_lid);
        let margin = upper.max(lower);
        // Lashes darken the upper lid's margin.
        // The lid is skin: the same texture as around the eye, so its edge over the eyeball
        // does not show; lashes darken the upper margin, a thin line the lower one.
        let skin = self.background[pixel.1 * self.width + pixel.0] / SCALE * (LID / SKIN);
        let value = if upper > 0.0 && upper < 0.35 {
            LASH
        } else if lower > 0.0 && lower < 0.12 {
            0.5 * (LASH + skin)
        } else {
            skin
        };
        Sample {
            value,
            samples: if margin < EDGE_MM || (upper - 0.35).abs() < EDGE_MM {
                SUPER_LID
            } else {
                1
            },
        }
    }

    fn shade(
        &self,
        state: &EyeState,
        g: &EyeGeometry,
        cornea: &Cornea,
        dir: &Vec3,
        pixel: (usize, usize),
    ) -> Sample {
        let origin = self.camera.centre;
        let m = &self.model;
        let Some(t_ball) = ray_sphere(&origin, dir, &g.d, m.eyeball_radius_mm) else {
            let skin = self.background[pixel.1 * self.width + pixel.0] / SCALE;
            return Sample {
                value: skin,
                samples: 1,
            };
        };
        if let Some((s, normal)) = cornea.intersect(&origin, dir) {
            if g.lid_covers(&s) {
                return self.lid_or_skin(g, &s, pixel);
            }
            let lid_margin = (s - g.d).dot(&g.upper_lid).max((s - g.d).dot(&g.lower_lid));
            let Some(inside) = refract(dir, &normal, 1.0, m.refractive_index) else {
                return Sample {
                    value: LIMBUS,
                    samples: 1,
                };
            };
            let denom = inside.dot(&g.axis);
            let t_iris = (g.p - s).dot(&g.axis) / denom;
            let x = s + inside * t_iris;
            let local = x - g.p;
            let rho = local.norm();
            let samples = if (rho - state.pupil_radius_mm).abs() < EDGE_MM {
                SUPER_PUPIL
            } else if lid_margin > -EDGE_MM {
                SUPER_LID
            } else {
                1
            };
            let value = if rho < state.pupil_radius_mm {
                PUPIL
            } else if rho < m.iris_radius_mm {
                let phi = local.dot(&g.iris_y).atan2(local.dot(&g.iris_x));
                self.iris.sample(rho, phi) as f32
            } else {
                LIMBUS
            };
            return Sample {
                value: value + CORNEAL_SHEEN,
                samples,
            };
        }
        let x = origin + dir * t_ball;
        if g.lid_covers(&x) {
            return self.lid_or_skin(g, &x, pixel);
        }
        let lid_margin = (x - g.d).dot(&g.upper_lid).max((x - g.d).dot(&g.lower_lid));
        // Sclera, darker towards the limbus and where the surface turns away.
        let normal = (x - g.d) / m.eyeball_radius_mm;
        let facing = (-dir.dot(&normal)).max(0.0) as f32;
        Sample {
            value: SCLERA * (0.55 + 0.45 * facing),
            samples: if lid_margin > -EDGE_MM { SUPER_LID } else { 1 },
        }
    }

    fn add_glints(&mut self, g: &EyeGeometry, weight: f32, region: (usize, usize, usize, usize)) {
        let (x0, y0, rw, rh) = region;
        let cornea = Cornea::new(&self.model, g);
        for l in &self.leds {
            let Some(q) = cornea.glint_point(l, &self.camera.centre) else {
                continue;
            };
            if !cornea.on_cap(&q) || g.lid_covers(&q) {
                continue;
            }
            let Some(px) = self.camera.project(&q) else {
                continue;
            };
            let reach = (6.0 * GLINT_SIGMA_PX).ceil() as i64;
            let (cx, cy) = (px.x.round() as i64, px.y.round() as i64);
            for y in cy - reach..=cy + reach {
                for x in cx - reach..=cx + reach {
                    let (rx, ry) = (x - x0 as i64, y - y0 as i64);
                    if rx < 0 || ry < 0 || rx >= rw as i64 || ry >= rh as i64 {
                        continue;
                    }
                    let d2 = (x as f64 - px.x).powi(2) + (y as f64 - px.y).powi(2);
                    let v = GLINT_PEAK_DN
                        * (-d2 / (2.0 * GLINT_SIGMA_PX * GLINT_SIGMA_PX)).exp() as f32;
                    self.region[ry as usize * rw + rx as usize] += v * weight;
                }
            }
        }
    }
}

/// Smooth 2-D value noise in [-1, 1].
fn smooth2(seed: u64, x: f64, y: f64) -> f64 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let at = |i: f64, j: f64| {
        lattice(
            seed,
            (i as i64).wrapping_mul(73_856_093) ^ (j as i64).wrapping_mul(19_349_663),
        )
    };
    let top = at(xi, yi) + (at(xi + 1.0, yi) - at(xi, yi)) * sx;
    let bottom = at(xi, yi + 1.0) + (at(xi + 1.0, yi + 1.0) - at(xi, yi + 1.0)) * sx;
    top + (bottom - top) * sy
}
