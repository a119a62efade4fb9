//! Rigid transforms named by the frames they connect.
//!
//! A transform is named `b_from_a`: it maps coordinates in frame `a` to frame
//! `b`, `x_b = R x_a + t`. A camera pose is `cam_from_world`, as in COLMAP.

use nalgebra::{Matrix3, Matrix3x4, Point3, UnitQuaternion, Vector3};

/// A proper rigid transform `x -> R x + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Rigid3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From a rotation matrix and a translation. The matrix must be a rotation up
    /// to rounding (the quaternion is renormalised); use
    /// [`Rigid3::from_rt_orthonormalized`] for a matrix that is only near one.
    pub fn from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        let rot = nalgebra::Rotation3::from_matrix_unchecked(*r);
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        Self {
            rotation: UnitQuaternion::new_normalize(q.into_inner()),
            translation: *t,
        }
    }

    /// From any matrix near a rotation (projected onto SO(3) first) and a translation.
    pub fn from_rt_orthonormalized(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        let rot =
            nalgebra::Rotation3::from_matrix_eps(r, 1e-15, 100, nalgebra::Rotation3::identity());
        Self {
            rotation: UnitQuaternion::from_rotation_matrix(&rot),
            translation: *t,
        }
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// `[R | t]` as a 3x4 matrix.
    pub fn matrix3x4(&self) -> Matrix3x4<f64> {
        let mut m = Matrix3x4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.rotation_matrix());
        m.set_column(3, &self.translation);
        m
    }

    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    pub fn transform_point3(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.transform_point(&p.coords))
    }

    /// `a_from_b` given `b_from_a`.
    pub fn inverse(&self) -> Self {
        let inv = self.rotation.inverse();
        Self {
            rotation: inv,
            translation: -(inv * self.translation),
        }
    }

    /// `c_from_a = self(c_from_b) * b_from_a`.
    pub fn compose(&self, b_from_a: &Rigid3) -> Self {
        Self {
            rotation: self.rotation * b_from_a.rotation,
            translation: self.rotation * b_from_a.translation + self.translation,
        }
    }

    /// For a `cam_from_world` transform: the camera centre in world coordinates, `-R^T t`.
    pub fn center(&self) -> Vector3<f64> {
        -(self.rotation.inverse() * self.translation)
    }
}

impl std::ops::Mul for Rigid3 {
    type Output = Rigid3;
    fn mul(self, rhs: Rigid3) -> Rigid3 {
        self.compose(&rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exp_so3;

    #[test]
    fn inverse_and_compose() {
        let a = Rigid3::from_rt(
            &exp_so3(&Vector3::new(0.3, -0.2, 0.9)),
            &Vector3::new(1.0, 2.0, -3.0),
        );
        let b = Rigid3::from_rt(
            &exp_so3(&Vector3::new(-1.1, 0.4, 0.2)),
            &Vector3::new(-0.5, 0.1, 4.0),
        );
        let p = Vector3::new(0.7, -1.3, 2.2);
        assert!((a.inverse().transform_point(&a.transform_point(&p)) - p).norm() < 1e-14);
        assert!(
            ((a * b).transform_point(&p) - a.transform_point(&b.transform_point(&p))).norm()
                < 1e-13
        );
        assert!(a.transform_point(&a.center()).norm() < 1e-14);
        let m = a.matrix3x4();
        assert!((m * p.push(1.0) - a.transform_point(&p)).norm() < 1e-14);
    }
}
