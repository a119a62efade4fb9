//! Rotations: the exponential and logarithm maps of SO(3) and helpers.

use nalgebra::{Matrix3, Vector3};

/// The cross-product matrix `[v]x`, so that `skew(a) * b == a.cross(&b)`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Exponential map of SO(3): the rotation of angle `|w|` about `w / |w|`
/// (Rodrigues' formula, with a series near zero).
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = skew(w);
    let (a, b) = if theta2 < 1e-16 {
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0)
    } else {
        let theta = theta2.sqrt();
        (theta.sin() / theta, (1.0 - theta.cos()) / theta2)
    };
    Matrix3::identity() + k * a + k * k * b
}

/// Logarithm map of SO(3): the axis-angle vector of a rotation matrix,
/// with angle in `[0, pi]`. Accurate at small angles and near `pi`.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5;
    let sin = v.norm();
    let cos = (r.trace() - 1.0) * 0.5;
    if cos > -0.9 {
        let theta = sin.atan2(cos);
        // theta / sin(theta), with its series near zero.
        let k = if sin < 1e-8 {
            1.0 + theta * theta / 6.0
        } else {
            theta / sin
        };
        return v * k;
    }
    // Near pi: the axis from the symmetric part, R + R^T = 2 cos I + 2 (1 - cos) a a^T.
    let theta = sin.atan2(cos);
    let s = (r + r.transpose()) * 0.5 - Matrix3::identity() * cos;
    let (mut best, mut col) = (0, s[(0, 0)]);
    for i in 1..3 {
        if s[(i, i)] > col {
            best = i;
            col = s[(i, i)];
        }
    }
    let mut axis = s.column(best).into_owned().normalize();
    if axis.dot(&v) < 0.0 {
        axis = -axis;
    }
    axis * theta
}

/// Angle in degrees of the rotation `a^T b` that takes one rotation to the other.
pub fn angle_between_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let c = ((a.transpose() * b).trace() - 1.0) * 0.5;
    // acos loses precision near 0; use the log map there.
    if c > 0.999 {
        log_so3(&(a.transpose() * b)).norm().to_degrees()
    } else {
        c.clamp(-1.0, 1.0).acos().to_degrees()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn exp_log_round_trip() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..2000 {
            let axis = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let angle = rng.random_range(0.0..3.1);
            let w = axis * angle;
            let r = exp_so3(&w);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-13);
            assert!((r.determinant() - 1.0).abs() < 1e-13);
            assert!((log_so3(&r) - w).norm() < 1e-9 * (1.0 + angle));
            assert!((r - Rotation3::new(w).into_inner()).norm() < 1e-13);
        }
        let tiny = Vector3::new(1e-10, -2e-10, 3e-10);
        assert!((log_so3(&exp_so3(&tiny)) - tiny).norm() < 1e-18);
    }

    #[test]
    fn angle_between_small_and_large() {
        let a = exp_so3(&Vector3::new(0.1, 0.2, -0.3));
        for angle in [1e-7_f64, 1e-3, 0.5, 2.0, 3.0] {
            let b = a * exp_so3(&(Vector3::new(0.0, 0.6, 0.8) * angle));
            assert!((angle_between_deg(&a, &b) - angle.to_degrees()).abs() < 1e-9);
        }
    }
}
