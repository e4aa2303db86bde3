//! Exact optics of the corneal sphere: the specular reflection point of a light (a glint) and
//! the refracted path from a point inside the cornea to a camera. Both solutions lie in the
//! plane through the sphere's centre, the camera and the other point, so each is a 1-D root
//! of a monotone function, found by bisection to machine precision.

use nalgebra::{Point3, Unit};

use crate::camera::Vec3;

/// Ray-sphere intersection: the nearest `t >= 0` with |o + t d - c| = r.
pub fn ray_sphere(
    origin: &Point3<f64>,
    dir: &Vec3,
    centre: &Point3<f64>,
    radius: f64,
) -> Option<f64> {
    let oc = origin - centre;
    let b = oc.dot(dir);
    let c = oc.norm_squared() - radius * radius;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let t0 = -b - s;
    if t0 >= 0.0 {
        Some(t0)
    } else if -b + s >= 0.0 {
        Some(-b + s)
    } else {
        None
    }
}

/// Refracts unit `dir` at a surface with unit `normal` (pointing against `dir`), going from
/// index `n1` into `n2`; `None` on total internal reflection.
pub fn refract(dir: &Vec3, normal: &Vec3, n1: f64, n2: f64) -> Option<Vec3> {
    let eta = n1 / n2;
    let cos_i = -dir.dot(normal);
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    (k >= 0.0).then(|| eta * dir + (eta * cos_i - k.sqrt()) * normal)
}

/// Orthonormal basis of the plane through `c` containing `a` (first axis) and `b`.
fn plane_basis(c: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> (Vec3, Vec3) {
    let e1 = (a - c).normalize();
    let rest = (b - c) - e1 * (b - c).dot(&e1);
    let e2 = if rest.norm() > 1e-12 {
        rest.normalize()
    } else {
        // `b` on the line through c and a: any perpendicular will do.
        let helper = if e1.x.abs() < 0.9 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        e1.cross(&helper).normalize()
    };
    (e1, e2)
}

fn bisect(mut lo: f64, mut hi: f64, f: impl Fn(f64) -> f64) -> Option<f64> {
    let (mut flo, fhi) = (f(lo), f(hi));
    if flo == 0.0 {
        return Some(lo);
    }
    if fhi == 0.0 {
        return Some(hi);
    }
    if flo.signum() == fhi.signum() {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let fm = f(mid);
        if fm == 0.0 {
            return Some(mid);
        }
        if fm.signum() == flo.signum() {
            lo = mid;
            flo = fm;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// The point on a convex mirror sphere (centre `c`, radius `r`) where light from `light`
/// reflects into `camera`: the first Purkinje image's source point q (law of reflection).
pub fn glint_point(
    c: &Point3<f64>,
    r: f64,
    light: &Point3<f64>,
    camera: &Point3<f64>,
) -> Option<Point3<f64>> {
    let (e1, e2) = plane_basis(c, camera, light);
    let angle_to = |p: &Point3<f64>| (p - c).dot(&e2).atan2((p - c).dot(&e1));
    let light_angle = angle_to(light);
    // Along the arc from the camera's direction to the light's, the tangential components of
    // the two unit vectors toward camera and light cancel exactly once: that is the bisector.
    let f = |theta: f64| {
        let n = e1 * theta.cos() + e2 * theta.sin();
        let q = c + n * r;
        let t = e2 * theta.cos() - e1 * theta.sin();
        (camera - q).normalize().dot(&t) + (light - q).normalize().dot(&t)
    };
    let theta = bisect(0.0, light_angle, f)?;
    Some(c + (e1 * theta.cos() + e2 * theta.sin()) * r)
}

/// The point on a refracting sphere (centre `c`, radius `r`, inside index `n`, outside 1)
/// through which `inner` (a point inside the sphere) is seen from `camera`.
pub fn refraction_point(
    c: &Point3<f64>,
    r: f64,
    n: f64,
    inner: &Point3<f64>,
    camera: &Point3<f64>,
) -> Option<Point3<f64>> {
    let (e1, e2) = plane_basis(c, camera, inner);
    let inner_angle = (inner - c).dot(&e2).atan2((inner - c).dot(&e1));
    if inner_angle.abs() < 1e-15 {
        return Some(c + e1 * r);
    }
    let grazing = (r / (camera - c).norm()).acos() - 1e-9;
    // The refracted ray from the surface point must pass through `inner`: the sign of the
    // 2-D cross product between the refracted direction and the direction to `inner`.
    let f = |theta: f64| {
        let normal = e1 * theta.cos() + e2 * theta.sin();
        let s = c + normal * r;
        let incoming = (s - camera).normalize();
        match refract(&incoming, &normal, 1.0, n) {
            Some(d) => {
                let w = inner - s;
                d.dot(&e1) * w.dot(&e2) - d.dot(&e2) * w.dot(&e1)
            }
            None => f64::NAN,
        }
    };
    let theta = bisect(0.0, grazing.min(std::f64::consts::FRAC_PI_2), f)?;
    Some(c + (e1 * theta.cos() + e2 * theta.sin()) * r)
}

/// Unit vector.
pub fn unit(v: Vec3) -> Unit<Vec3> {
    Unit::new_normalize(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> (Point3<f64>, Point3<f64>, Point3<f64>) {
        (
            Point3::new(1.0, -2.0, 395.0),
            Point3::new(100.0, -40.0, 0.0),
            Point3::new(-30.0, 25.0, 5.0),
        )
    }

    #[test]
    fn glints_obey_the_law_of_reflection_and_coplanarity() {
        let (c, o, l) = scene();
        let q = glint_point(&c, 7.8, &l, &o).unwrap();
        assert!(((q - c).norm() - 7.8).abs() < 1e-9);
        let n = (q - c).normalize();
        let to_o = (o - q).normalize();
        let to_l = (l - q).normalize();
        // Equal angles to the normal, and the mirrored light direction points at the camera.
        assert!((n.dot(&to_o) - n.dot(&to_l)).abs() < 1e-9);
        let reflected = 2.0 * n.dot(&to_l) * n - to_l;
        assert!((reflected - to_o).norm() < 1e-9);
        // l, q, c, o coplanar.
        let volume = (l - c).dot(&(q - c).cross(&(o - c)));
        assert!(volume.abs() / ((l - c).norm() * (q - c).norm() * (o - c).norm()) < 1e-9);
    }

    #[test]
    fn refracted_rays_obey_snells_law() {
        let (c, o, _) = scene();
        let axis = (o - c).normalize();
        let inner = c + axis * 4.2 + Vec3::new(0.0, 2.0, 0.0);
        let n = 1.3375;
        let s = refraction_point(&c, 7.8, n, &inner, &o).unwrap();
        let normal = (s - c).normalize();
        let incoming = (s - o).normalize();
        let inside = (inner - s).normalize();
        let sin_i = incoming.cross(&normal).norm();
        let sin_r = inside.cross(&normal).norm();
        assert!((sin_i - n * sin_r).abs() < 1e-9, "{sin_i} vs {}", n * sin_r);
        // Incoming ray, normal and refracted ray are coplanar.
        assert!(incoming.cross(&normal).normalize().dot(&inside).abs() < 1e-9);
    }

    #[test]
    fn a_point_on_the_axis_is_seen_straight_through() {
        let (c, o, _) = scene();
        let inner = c + (o - c).normalize() * 4.2;
        let s = refraction_point(&c, 7.8, 1.3375, &inner, &o).unwrap();
        assert!(((s - c).normalize() - (o - c).normalize()).norm() < 1e-12);
    }
}
