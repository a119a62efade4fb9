//! Small linear-algebra helpers shared by the solvers.

use nalgebra::allocator::Allocator;
use nalgebra::{Const, DefaultAllocator, DimDiff, DimSub, Matrix3, SMatrix, SVector, Vector2, U1};

/// Eigenvectors of a symmetric matrix sorted by increasing eigenvalue
/// (columns of the returned matrix) and the sorted eigenvalues.
pub fn sorted_symmetric_eigen<const N: usize>(
    a: &SMatrix<f64, N, N>,
) -> (SMatrix<f64, N, N>, SVector<f64, N>)
where
    Const<N>: DimSub<U1>,
    DefaultAllocator: Allocator<DimDiff<Const<N>, U1>>,
{
    let eig = a.symmetric_eigen();
    let mut order: [usize; N] = std::array::from_fn(|i| i);
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let mut vecs = *a;
    let mut vals = eig.eigenvalues;
    for (k, &i) in order.iter().enumerate() {
        vecs.set_column(k, &eig.eigenvectors.column(i));
        vals[k] = eig.eigenvalues[i];
    }
    (vecs, vals)
}

/// Hartley's isotropic normalisation (H&Z alg. 4.2): the similarity `T` that
/// moves the centroid to the origin and makes the mean distance `sqrt(2)`.
/// `None` when all points coincide or any is not finite.
pub fn normalizing_transform(points: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mean_dist = points.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    if !(mean_dist.is_finite() && mean_dist > 1e-300) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// Applies a 2D projective transform to an inhomogeneous point.
#[inline]
pub fn transform2(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let q = t * p.push(1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

/// The rotation nearest to `m` in the Frobenius norm (orthogonal Procrustes).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some(u * d * vt)
}

/// An orthonormal basis `(b1, b2)` of the plane orthogonal to the unit vector `t`
/// (the tangent space of the sphere at `t`, for unit-translation updates).
pub fn tangent_basis(
    t: &nalgebra::Vector3<f64>,
) -> (nalgebra::Vector3<f64>, nalgebra::Vector3<f64>) {
    let helper = if t.x.abs() < 0.8 {
        nalgebra::Vector3::x()
    } else {
        nalgebra::Vector3::y()
    };
    let b1 = t.cross(&helper).normalize();
    let b2 = t.cross(&b1);
    (b1, b2)
}

/// Row-major 9-vector to 3x3 matrix.
#[inline]
pub fn mat3_from_row_major(v: &[f64]) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

/// True when every coordinate is finite.
pub fn all_finite2(points: &[Vector2<f64>]) -> bool {
    points.iter().all(|p| p.x.is_finite() && p.y.is_finite())
}

macro_rules! null_space_fn {
    ($name:ident, $n:literal) => {
        /// Orthonormal basis of the null space of `n < N` constraint rows, from the
        /// Householder QR of the transposed (zero-padded) constraint matrix: columns
        /// `n..N` of the returned matrix. More accurate than the eigenvectors of
        /// `A^T A` (no squaring of the condition number). The second value is the
        /// ratio of the smallest to the largest |R_kk|, near 0 for dependent rows.
        pub fn $name(rows: &[SVector<f64, $n>]) -> (SMatrix<f64, $n, $n>, f64) {
            debug_assert!(rows.len() < $n);
            let mut at = SMatrix::<f64, $n, $n>::zeros();
            for (k, r) in rows.iter().enumerate() {
                at.set_column(k, r);
            }
            let qr = at.qr();
            let r = qr.r();
            let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
            for k in 0..rows.len() {
                lo = lo.min(r[(k, k)].abs());
                hi = hi.max(r[(k, k)].abs());
            }
            (qr.q(), if hi > 0.0 { lo / hi } else { 0.0 })
        }
    };
}

null_space_fn!(null_space9, 9);
null_space_fn!(null_space12, 12);
