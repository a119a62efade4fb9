//! Homographies: the normalised DLT (H&Z alg. 4.2), the symmetric transfer
//! error, the decomposition into `(R, t, n)` (Ma, Soatto, Košecká & Sastry,
//! "An Invitation to 3-D Vision", §5.3.3), and the rotation of a purely
//! rotating camera ("visual compass", `H = K2 R K1^-1`).

use crate::essential::point_in_front;
use crate::linalg::{
    all_finite2, nearest_rotation, normalizing_transform, sorted_symmetric_eigen, transform2,
};
use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};

/// Normalised DLT for `x2 ~ H x1` from 4 or more correspondences. `None` when
/// the points do not determine H (e.g. three of four collinear). Unit Frobenius norm.
pub fn homography_dlt(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if x1.len() < 4 || x1.len() != x2.len() || !all_finite2(x1) || !all_finite2(x2) {
        return None;
    }
    let t1 = normalizing_transform(x1)?;
    let t2 = normalizing_transform(x2)?;
    let rows = |a: &Vector2<f64>, b: &Vector2<f64>| {
        let p = transform2(&t1, a);
        let q = transform2(&t2, b);
        (
            SVector::<f64, 9>::from([-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x]),
            SVector::<f64, 9>::from([0.0, 0.0, 0.0, -p.x, -p.y, -1.0, q.y * p.x, q.y * p.y, q.y]),
        )
    };
    let v = if x1.len() == 4 {
        let p: [Vector2<f64>; 4] = std::array::from_fn(|i| transform2(&t1, &x1[i]));
        let q: [Vector2<f64>; 4] = std::array::from_fn(|i| transform2(&t2, &x2[i]));
        let hn = four_point_homography(&p, &q)?;
        SVector::<f64, 9>::from_fn(|k, _| hn[(k / 3, k % 3)])
    } else {
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for (a, b) in x1.iter().zip(x2) {
            let (r1, r2) = rows(a, b);
            ata.syger(1.0, &r1, &r1, 1.0);
            ata.syger(1.0, &r2, &r2, 1.0);
        }
        ata.fill_upper_triangle_with_lower_triangle();
        let (vecs, vals) = sorted_symmetric_eigen(&ata)?;
        if vals[1] <= 1e-12 * vals[8] {
            return None;
        }
        vecs.column(0).into_owned()
    };
    let hn = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
    let h = t2.try_inverse()? * hn * t1;
    if hn.determinant().abs() < 1e-10 * hn.norm().powi(3) {
        return None; // rank-deficient: collinear configuration
    }
    let n = h.norm();
    let h = h / n;
    let imax = h.iamax_full();
    let h = if h[imax] < 0.0 { -h } else { h };
    h.iter().all(|x| x.is_finite()).then_some(h)
}

/// The homography through four correspondences in general position, by the
/// canonical projective basis (H&Z §2.3; Semple & Kneebone): with `M` the matrix
/// of the first three homogeneous points, the map from the basis `e1, e2, e3,
/// (1, 1, 1)` to an image's four points is `M diag(λ)`, `λ = M^-1 x4`, so
/// `H ~ M2 diag(λ2 / λ1) M1^-1`. By Cramer's rule `λ_i = D_i / D`, the
/// signed doubled areas of the four triangles; the ratio `λ2 / λ1` is taken
/// without dividing by `D`, and `M1^-1` up to scale is its adjugate. `None` when
/// three of the four points are (nearly) collinear in either image, relative to
/// the points' spread. An exact interpolant, like the 8 x 9 DLT's null vector,
/// at a tenth of its work.
fn four_point_homography(x1: &[Vector2<f64>; 4], x2: &[Vector2<f64>; 4]) -> Option<Matrix3<f64>> {
    // Columns: the first three points, homogeneous; and the areas with each
    // column replaced by the fourth point.
    let basis = |x: &[Vector2<f64>; 4]| {
        let m = Matrix3::new(
            x[0].x, x[1].x, x[2].x, x[0].y, x[1].y, x[2].y, 1.0, 1.0, 1.0,
        );
        let p4 = Vector3::new(x[3].x, x[3].y, 1.0);
        let d: [f64; 3] = std::array::from_fn(|i| {
            let mut mi = m;
            mi.set_column(i, &p4);
            mi.determinant()
        });
        let spread = x.iter().map(|p| p.norm_squared()).sum::<f64>().max(1e-300);
        let det = m.determinant();
        let tiny = 1e-10 * spread;
        (d.iter().all(|v| v.abs() > tiny) && det.abs() > tiny).then_some((m, d))
    };
    let (m1, d1) = basis(x1)?;
    let (m2, d2) = basis(x2)?;
    let adj1 = Matrix3::new(
        m1[(1, 1)] * m1[(2, 2)] - m1[(1, 2)] * m1[(2, 1)],
        m1[(0, 2)] * m1[(2, 1)] - m1[(0, 1)] * m1[(2, 2)],
        m1[(0, 1)] * m1[(1, 2)] - m1[(0, 2)] * m1[(1, 1)],
        m1[(1, 2)] * m1[(2, 0)] - m1[(1, 0)] * m1[(2, 2)],
        m1[(0, 0)] * m1[(2, 2)] - m1[(0, 2)] * m1[(2, 0)],
        m1[(0, 2)] * m1[(1, 0)] - m1[(0, 0)] * m1[(1, 2)],
        m1[(1, 0)] * m1[(2, 1)] - m1[(1, 1)] * m1[(2, 0)],
        m1[(0, 1)] * m1[(2, 0)] - m1[(0, 0)] * m1[(2, 1)],
        m1[(0, 0)] * m1[(1, 1)] - m1[(0, 1)] * m1[(1, 0)],
    );
    let mut b = m2;
    for i in 0..3 {
        let scale = d2[i] / d1[i];
        b.column_mut(i).scale_mut(scale);
    }
    let h = b * adj1;
    let n = h.norm();
    (n.is_finite() && n > 0.0).then(|| h / n)
}

/// Symmetric transfer error `|x2 - H x1|^2 + |x1 - H^-1 x2|^2` (H&Z eq. 4.7).
#[inline]
pub fn symmetric_transfer_error_sq(
    h: &Matrix3<f64>,
    h_inv: &Matrix3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> f64 {
    let p = h * Vector3::new(x1.x, x1.y, 1.0);
    let q = h_inv * Vector3::new(x2.x, x2.y, 1.0);
    if p.z == 0.0 || q.z == 0.0 {
        return f64::INFINITY;
    }
    let e1 = Vector2::new(p.x / p.z - x2.x, p.y / p.z - x2.y);
    let e2 = Vector2::new(q.x / q.z - x1.x, q.y / q.z - x1.y);
    e1.norm_squared() + e2.norm_squared()
}

/// One candidate of a homography decomposition: `H ~ R + t n^T` for the plane
/// `n . X1 = 1` (so `t` is the translation divided by the plane's distance).
#[derive(Clone, Copy, Debug)]
pub struct HomographyPose {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
    /// Unit plane normal in the frame of camera 1.
    pub normal: Vector3<f64>,
}

/// Decomposes a *calibrated* homography `Hn = K2^-1 H K1` into its four
/// `(R, t, n)` candidates (Ma et al. §5.3.3); a pure rotation gives one with `t = 0`.
/// The sign of `Hn` must make `x2^T Hn x1 > 0` (see [`pose_from_homography`]).
pub fn decompose_homography(hn: &Matrix3<f64>) -> Vec<HomographyPose> {
    let Some(svd) = crate::linalg::svd3(hn, false, false) else {
        return vec![];
    };
    let s2 = {
        let mut s = svd.singular_values;
        s.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
        s[1]
    };
    if !(s2.is_finite() && s2 > 0.0) {
        return vec![];
    }
    // A physical homography has det > 0 (both cameras on the same side of the plane).
    let h = if hn.determinant() < 0.0 {
        -hn / s2
    } else {
        hn / s2
    };
    let Some((v, l)) = sorted_symmetric_eigen(&(h.transpose() * h)) else {
        return vec![];
    };
    // Descending: sigma1^2 >= 1 >= sigma3^2.
    let (v1, v2, v3) = (
        v.column(2).into_owned(),
        v.column(1).into_owned(),
        v.column(0).into_owned(),
    );
    let (s1, s3) = (l[2], l[0]);
    if s1 - s3 < 1e-12 {
        if let Some(r) = nearest_rotation(&h) {
            return vec![HomographyPose {
                rotation: r,
                translation: Vector3::zeros(),
                normal: Vector3::z(),
            }];
        }
        return vec![];
    }
    let (v1, v3) = if v1.cross(&v2).dot(&v3) < 0.0 {
        (v1, -v3)
    } else {
        (v1, v3)
    };
    let a = (1.0 - s3).max(0.0).sqrt();
    let b = (s1 - 1.0).max(0.0).sqrt();
    let norm = (s1 - s3).sqrt();
    let u1 = (v1 * a + v3 * b) / norm;
    let u2 = (v1 * a - v3 * b) / norm;
    let mut out = Vec::with_capacity(4);
    for u in [u1, u2] {
        let uu = Matrix3::from_columns(&[v2, u, v2.cross(&u)]);
        let hv2 = h * v2;
        let hu = h * u;
        let w = Matrix3::from_columns(&[hv2, hu, hv2.cross(&hu)]);
        let r = w * uu.transpose();
        let n = v2.cross(&u);
        let t = (h - r) * n;
        out.push(HomographyPose {
            rotation: r,
            translation: t,
            normal: n,
        });
        out.push(HomographyPose {
            rotation: r,
            translation: -t,
            normal: -n,
        });
    }
    out
}

/// The relative pose of a calibrated homography from normalised correspondences:
/// the candidate with the most points in front of both cameras and of the plane.
/// Returns the candidate and that count.
pub fn pose_from_homography(
    hn: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
) -> Option<(HomographyPose, usize)> {
    let positive = x1
        .iter()
        .zip(x2)
        .filter(|(p, q)| Vector3::new(q.x, q.y, 1.0).dot(&(hn * Vector3::new(p.x, p.y, 1.0))) > 0.0)
        .count();
    let h = if 2 * positive >= x1.len() { *hn } else { -hn };
    let mut best: Option<(HomographyPose, usize)> = None;
    for cand in decompose_homography(&h) {
        let count = if cand.translation.norm() == 0.0 {
            x1.len()
        } else {
            x1.iter()
                .zip(x2)
                .filter(|(p, q)| {
                    let in_front = matches!(point_in_front(&cand.rotation, &cand.translation, p, q), Some((a, b)) if a > 0.0 && b > 0.0);
                    in_front && cand.normal.dot(&Vector3::new(p.x, p.y, 1.0)) > 0.0
                })
                .count()
        };
        if best.as_ref().is_none_or(|b| count > b.1) {
            best = Some((cand, count));
        }
    }
    best
}

/// The rotation of a camera that only rotates: `H = K2 R K1^-1` (H&Z §8.4.2),
/// projected onto SO(3).
pub fn rotation_from_homography(
    h: &Matrix3<f64>,
    k1: &Matrix3<f64>,
    k2: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let m = k2.try_inverse()? * h * k1;
    let d = m.determinant();
    if !d.is_finite() || d == 0.0 {
        return None;
    }
    nearest_rotation(&(m / d.cbrt()))
}
