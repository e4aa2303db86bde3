//! Least-squares conic fit of points to an ellipse (centre, semi-axes, angle), with Hartley
//! normalisation; used for the ground-truth ellipse of the refracted pupil contour.

use nalgebra::{DMatrix, Matrix2, Point2, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EllipseFit {
    pub centre_px: [f64; 2],
    /// Semi-major, semi-minor.
    pub semi_axes_px: [f64; 2],
    /// Angle of the major axis from +x, degrees in (-90, 90].
    pub angle_deg: f64,
}

pub fn fit(points: &[Point2<f64>]) -> Option<EllipseFit> {
    if points.len() < 5 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
    let scale = (points.iter().map(|p| (p.coords - mean).norm()).sum::<f64>() / n).max(1e-12);
    let mut design = DMatrix::zeros(points.len(), 6);
    for (i, p) in points.iter().enumerate() {
        let (x, y) = ((p.x - mean.x) / scale, (p.y - mean.y) / scale);
        let row = [x * x, x * y, y * y, x, y, 1.0];
        for (j, v) in row.iter().enumerate() {
            design[(i, j)] = *v;
        }
    }
    let svd = (design.transpose() * &design).symmetric_eigen();
    let (min_index, _) = svd
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = svd.eigenvectors.column(min_index);
    let (a, b, c, d, e, f) = (v[0], v[1], v[2], v[3], v[4], v[5]);
    // Centre: gradient of the conic vanishes.
    let m = Matrix2::new(2.0 * a, b, b, 2.0 * c);
    let centre = m.try_inverse()? * Vector2::new(-d, -e);
    let f0 = a * centre.x * centre.x
        + b * centre.x * centre.y
        + c * centre.y * centre.y
        + d * centre.x
        + e * centre.y
        + f;
    let q = Matrix2::new(a, b / 2.0, b / 2.0, c);
    let eig = q.symmetric_eigen();
    let (l0, l1) = (eig.eigenvalues[0], eig.eigenvalues[1]);
    let (r0, r1) = ((-f0 / l0).sqrt(), (-f0 / l1).sqrt());
    if !(r0.is_finite() && r1.is_finite()) {
        return None;
    }
    let (major, minor, axis) = if r0 >= r1 {
        (r0, r1, eig.eigenvectors.column(0))
    } else {
        (r1, r0, eig.eigenvectors.column(1))
    };
    let mut angle = axis[1].atan2(axis[0]).to_degrees();
    if angle <= -90.0 {
        angle += 180.0;
    } else if angle > 90.0 {
        angle -= 180.0;
    }
    Some(EllipseFit {
        centre_px: [centre.x * scale + mean.x, centre.y * scale + mean.y],
        semi_axes_px: [major * scale, minor * scale],
        angle_deg: angle,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_an_exact_ellipse() {
        let (cx, cy, a, b, t) = (640.3, 511.7, 55.0, 48.0, 20f64.to_radians());
        let points: Vec<_> = (0..64)
            .map(|i| {
                let u = i as f64 / 64.0 * std::f64::consts::TAU;
                let (x, y) = (a * u.cos(), b * u.sin());
                Point2::new(
                    cx + x * t.cos() - y * t.sin(),
                    cy + x * t.sin() + y * t.cos(),
                )
            })
            .collect();
        let e = fit(&points).unwrap();
        assert!(
            (e.centre_px[0] - cx).abs() < 1e-9 && (e.centre_px[1] - cy).abs() < 1e-9,
            "{e:?}"
        );
        assert!((e.semi_axes_px[0] - a).abs() < 1e-9 && (e.semi_axes_px[1] - b).abs() < 1e-9);
        assert!((e.angle_deg - 20.0).abs() < 1e-7);
    }
}
