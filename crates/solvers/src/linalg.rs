//! Small linear-algebra helpers shared by the solvers.

use nalgebra::allocator::Allocator;
use nalgebra::{
    Complex, Const, DefaultAllocator, DimDiff, DimSub, Matrix3, SMatrix, SVector, Schur,
    SymmetricEigen, Vector2, SVD, U1, U3,
};

/// Iteration cap of nalgebra's iterative decompositions. Its defaults (`svd()`,
/// `symmetric_eigen()`, `complex_eigenvalues()`) iterate without a cap, and some
/// inputs — any with a NaN, and rare finite ones (nalgebra issues #611, #764,
/// #1291) — make them loop forever; with the cap they report failure instead.
const MAX_ITERATIONS: usize = 2000;

fn finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// SVD of a 3x3 matrix, `None` where it has non-finite entries or the iterations
/// do not converge.
pub fn svd3(m: &Matrix3<f64>, compute_u: bool, compute_v: bool) -> Option<SVD<f64, U3, U3>> {
    if !finite(m) {
        return None;
    }
    SVD::try_new(*m, compute_u, compute_v, f64::EPSILON, MAX_ITERATIONS)
}

/// Eigen-decomposition of a symmetric matrix, `None` where it has non-finite
/// entries or the iterations do not converge.
pub fn symmetric_eigen<const N: usize>(
    a: &SMatrix<f64, N, N>,
) -> Option<SymmetricEigen<f64, Const<N>>>
where
    Const<N>: DimSub<U1>,
    DefaultAllocator: Allocator<DimDiff<Const<N>, U1>>,
{
    if !finite(a) {
        return None;
    }
    SymmetricEigen::<f64, Const<N>>::try_new(*a, f64::EPSILON, MAX_ITERATIONS)
}

/// All (complex) eigenvalues of a square matrix by the real Schur decomposition,
/// `None` where it has non-finite entries or the iterations do not converge.
pub fn complex_eigenvalues<const N: usize>(
    a: &SMatrix<f64, N, N>,
) -> Option<SVector<Complex<f64>, N>>
where
    Const<N>: DimSub<U1>,
    DefaultAllocator: Allocator<DimDiff<Const<N>, U1>> + Allocator<Const<N>, DimDiff<Const<N>, U1>>,
{
    if !finite(a) || a.iter().all(|&v| v == 0.0) {
        return None;
    }
    Some(Schur::<f64, Const<N>>::try_new(*a, f64::EPSILON, MAX_ITERATIONS)?.complex_eigenvalues())
}

/// Eigenvectors of a symmetric matrix sorted by increasing eigenvalue
/// (columns of the returned matrix) and the sorted eigenvalues; `None` as
/// [`symmetric_eigen`] says.
pub fn sorted_symmetric_eigen<const N: usize>(
    a: &SMatrix<f64, N, N>,
) -> Option<(SMatrix<f64, N, N>, SVector<f64, N>)>
where
    Const<N>: DimSub<U1>,
    DefaultAllocator: Allocator<DimDiff<Const<N>, U1>>,
{
    let eig = symmetric_eigen(a)?;
    let mut order: [usize; N] = std::array::from_fn(|i| i);
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let mut vecs = *a;
    let mut vals = eig.eigenvalues;
    for (k, &i) in order.iter().enumerate() {
        vecs.set_column(k, &eig.eigenvectors.column(i));
        vals[k] = eig.eigenvalues[i];
    }
    Some((vecs, vals))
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
    let svd = svd3(m, true, true)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Inputs on which nalgebra's uncapped decompositions never return: they must
    /// come back (with `None` or an answer) here.
    #[test]
    fn decompositions_terminate_on_hard_inputs() {
        // The companion matrix of x^11 - 1.7748... (nalgebra issue #611).
        let mut c = SMatrix::<f64, 11, 11>::zeros();
        c[(0, 10)] = 1.7748092111017977;
        for k in 1..11 {
            c[(k, k - 1)] = 1.0;
        }
        if let Some(ev) = complex_eigenvalues(&c) {
            let r = 1.7748092111017977f64.powf(1.0 / 11.0);
            for l in ev.iter() {
                assert!((l.norm() - r).abs() < 1e-6, "{l}");
            }
        }
        // All zeros (#1291) and non-finite entries.
        assert!(complex_eigenvalues(&SMatrix::<f64, 10, 10>::zeros()).is_none());
        let mut nan = Matrix3::identity();
        nan[(1, 2)] = f64::NAN;
        assert!(complex_eigenvalues(&nan).is_none());
        assert!(svd3(&nan, true, true).is_none());
        assert!(symmetric_eigen(&nan).is_none());
        assert!(sorted_symmetric_eigen(&Matrix3::from_element(f64::INFINITY)).is_none());
        assert!(nearest_rotation(&nan).is_none());
        // Ordinary inputs still decompose.
        let m = Matrix3::new(2.0, 1.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0, 4.0);
        let (_, vals) = sorted_symmetric_eigen(&m).unwrap();
        assert!((vals.sum() - 9.0).abs() < 1e-12 && vals[0] < vals[1] && vals[1] < vals[2]);
        let s = svd3(&m, true, true).unwrap();
        assert!((s.singular_values.product() - m.determinant()).abs() < 1e-9);
        let ev = complex_eigenvalues(&m).unwrap();
        assert!((ev.iter().map(|l| l.re).sum::<f64>() - 9.0).abs() < 1e-9);
    }
}
