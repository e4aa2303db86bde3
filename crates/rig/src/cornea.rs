//! The corneal surface: a sphere (the Guestrin–Eizenman model) or, for model-mismatch tests,
//! a conicoid with asphericity Q (ρ² = 2Rw − (1+Q)w², w measured from the apex into the eye;
//! Q ≈ −0.26 for a real cornea, 0 for the sphere). Glints and refracted image points on the
//! conicoid are found by Fermat's principle: the stationary (shortest) optical path over the
//! surface, by Newton's method in the surface's two coordinates.

use nalgebra::{Matrix2, Point3, Vector2};

use crate::camera::Vec3;
use crate::eye::{EyeGeometry, EyeModel};
use crate::optics;

#[derive(Clone, Copy, Debug)]
pub struct Cornea {
    pub centre: Point3<f64>,
    pub apex: Point3<f64>,
    pub axis: Vec3,
    x: Vec3,
    y: Vec3,
    pub radius_mm: f64,
    pub asphericity: f64,
    pub refractive_index: f64,
    /// Depth of the limbus behind the apex.
    limbus_depth_mm: f64,
}

impl Cornea {
    pub fn new(model: &EyeModel, g: &EyeGeometry) -> Cornea {
        let axis = g.axis.into_inner();
        Cornea {
            centre: g.c,
            apex: g.c + axis * model.cornea_radius_mm,
            axis,
            x: g.iris_x,
            y: g.iris_y,
            radius_mm: model.cornea_radius_mm,
            asphericity: model.cornea_asphericity,
            refractive_index: model.refractive_index,
            limbus_depth_mm: model.cornea_radius_mm - model.limbus_offset_mm(),
        }
    }

    fn spherical(&self) -> bool {
        self.asphericity == 0.0
    }

    /// Depth below the apex of a point.
    fn depth(&self, x: &Point3<f64>) -> f64 {
        -(x - self.apex).dot(&self.axis)
    }

    /// Whether a surface point lies on the visible cap, in front of the limbus.
    pub fn on_cap(&self, x: &Point3<f64>) -> bool {
        self.depth(x) <= self.limbus_depth_mm
    }

    /// Outward unit normal at a surface point.
    pub fn normal(&self, x: &Point3<f64>) -> Vec3 {
        let rel = x - self.apex;
        let w = -rel.dot(&self.axis);
        (rel + self.axis * (self.radius_mm - self.asphericity * w)).normalize()
    }

    /// Surface point from lateral coordinates (a, b) in the eye frame.
    fn at(&self, ab: Vector2<f64>) -> Option<Point3<f64>> {
        let rho2 = ab.norm_squared();
        let k = 1.0 + self.asphericity;
        let disc = self.radius_mm * self.radius_mm - k * rho2;
        if disc < 0.0 {
            return None;
        }
        let w = rho2 / (self.radius_mm + disc.sqrt());
        Some(self.apex + self.x * ab.x + self.y * ab.y - self.axis * w)
    }

    fn lateral(&self, x: &Point3<f64>) -> Vector2<f64> {
        let rel = x - self.apex;
        Vector2::new(rel.dot(&self.x), rel.dot(&self.y))
    }

    /// First intersection of a ray with the cap: the point and its outward normal.
    pub fn intersect(&self, origin: &Point3<f64>, dir: &Vec3) -> Option<(Point3<f64>, Vec3)> {
        let t = if self.spherical() {
            optics::ray_sphere(origin, dir, &self.centre, self.radius_mm)?
        } else {
            let (q, r) = (self.asphericity, self.radius_mm);
            let r0 = origin - self.apex;
            let (w0, wd) = (-r0.dot(&self.axis), -dir.dot(&self.axis));
            let a = 1.0 + q * wd * wd;
            let b = 2.0 * r0.dot(dir) + 2.0 * q * w0 * wd - 2.0 * r * wd;
            let c = r0.norm_squared() + q * w0 * w0 - 2.0 * r * w0;
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                return None;
            }
            let s = disc.sqrt();
            let roots = [(-b - s) / (2.0 * a), (-b + s) / (2.0 * a)];
            // The front sheet: depth between 0 and the conicoid's equator.
            roots.into_iter().filter(|t| *t >= 0.0).find(|t| {
                let w = w0 + t * wd;
                w >= 0.0 && (q <= -1.0 || w <= r / (1.0 + q))
            })?
        };
        let x = origin + dir * t;
        self.on_cap(&x).then(|| (x, self.normal(&x)))
    }

    /// Newton's method for the stationary point of `f` over the surface, from `start`.
    fn stationary(
        &self,
        start: &Point3<f64>,
        f: impl Fn(&Point3<f64>) -> f64,
    ) -> Option<Point3<f64>> {
        let g = |ab: Vector2<f64>| self.at(ab).map(|x| f(&x));
        let mut ab = self.lateral(start);
        let h = 1e-4;
        for _ in 0..50 {
            let e = |dx: f64, dy: f64| g(ab + Vector2::new(dx, dy));
            let (f0, fxp, fxm, fyp, fym) = (
                e(0.0, 0.0)?,
                e(h, 0.0)?,
                e(-h, 0.0)?,
                e(0.0, h)?,
                e(0.0, -h)?,
            );
            let (fpp, fpm, fmp, fmm) = (e(h, h)?, e(h, -h)?, e(-h, h)?, e(-h, -h)?);
            let grad = Vector2::new(fxp - fxm, fyp - fym) / (2.0 * h);
            let hess = Matrix2::new(
                (fxp - 2.0 * f0 + fxm) / (h * h),
                (fpp - fpm - fmp + fmm) / (4.0 * h * h),
                (fpp - fpm - fmp + fmm) / (4.0 * h * h),
                (fyp - 2.0 * f0 + fym) / (h * h),
            );
            let step = hess.try_inverse()? * grad;
            ab -= step;
            if step.norm() < 1e-13 {
                break;
            }
        }
        self.at(ab)
    }

    /// The specular reflection point of `light` into `camera` (the glint's source point).
    pub fn glint_point(&self, light: &Point3<f64>, camera: &Point3<f64>) -> Option<Point3<f64>> {
        let sphere = optics::glint_point(&self.centre, self.radius_mm, light, camera)?;
        if self.spherical() {
            return Some(sphere);
        }
        self.stationary(&sphere, |x| (x - light).norm() + (x - camera).norm())
    }

    /// The surface point through which `inner` (inside the cornea) is seen from `camera`.
    pub fn refraction_point(
        &self,
        inner: &Point3<f64>,
        camera: &Point3<f64>,
    ) -> Option<Point3<f64>> {
        let sphere = optics::refraction_point(
            &self.centre,
            self.radius_mm,
            self.refractive_index,
            inner,
            camera,
        )?;
        if self.spherical() {
            return Some(sphere);
        }
        let n = self.refractive_index;
        self.stationary(&sphere, |x| (x - camera).norm() + n * (x - inner).norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eye::{EyeState, head_frame, orientation};

    fn cornea(q: f64) -> Cornea {
        let model = EyeModel {
            cornea_asphericity: q,
            ..EyeModel::default()
        };
        let d = Point3::new(0.0, 0.0, 413.5);
        let head = head_frame(&d, &Point3::new(50.0, 80.0, 0.0));
        let state = EyeState {
            rotation_centre: d,
            orientation: orientation(&head, 3.0, -2.0, 1.0),
            head,
            pupil_radius_mm: 2.0,
            lid_closure: 0.0,
            torsion_deg: 1.0,
        };
        Cornea::new(&model, &state.geometry(&model))
    }

    #[test]
    fn an_aspheric_glint_obeys_the_law_of_reflection() {
        let c = cornea(-0.26);
        let (o, l) = (Point3::new(100.0, -60.0, 0.0), Point3::new(-5.7, 28.4, 0.0));
        let q = c.glint_point(&l, &o).unwrap();
        let n = c.normal(&q);
        let (to_o, to_l) = ((o - q).normalize(), (l - q).normalize());
        let reflected = 2.0 * n.dot(&to_l) * n - to_l;
        assert!(
            (reflected - to_o).norm() < 1e-9,
            "{}",
            (reflected - to_o).norm()
        );
        // It differs from the sphere's glint: the model mismatch is real.
        let sphere = cornea(0.0).glint_point(&l, &o).unwrap();
        assert!((q - sphere).norm() > 1e-3);
    }

    #[test]
    fn aspheric_refraction_obeys_snells_law() {
        let c = cornea(-0.26);
        let o = Point3::new(0.0, 0.0, 0.0);
        let inner = c.centre + c.axis * 4.2 + c.x * 1.5;
        let s = c.refraction_point(&inner, &o).unwrap();
        let n = c.normal(&s);
        let (incoming, inside) = ((s - o).normalize(), (inner - s).normalize());
        let (sin_i, sin_r) = (incoming.cross(&n).norm(), inside.cross(&n).norm());
        assert!((sin_i - c.refractive_index * sin_r).abs() < 1e-9);
        assert!(incoming.cross(&n).normalize().dot(&inside).abs() < 1e-9);
    }

    #[test]
    fn a_ray_meets_the_conicoid_on_its_surface() {
        let c = cornea(-0.26);
        let o = Point3::new(0.0, 0.0, 0.0);
        let dir = (c.apex + c.x * 2.0 - o).normalize();
        let (x, _) = c.intersect(&o, &dir).unwrap();
        let rel = x - c.apex;
        let w = -rel.dot(&c.axis);
        let rho2 = rel.norm_squared() - w * w;
        assert!((rho2 - (2.0 * c.radius_mm * w - (1.0 + c.asphericity) * w * w)).abs() < 1e-9);
    }
}
