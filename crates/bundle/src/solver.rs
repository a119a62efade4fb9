//! Levenberg–Marquardt with the Schur complement on the points.

use crate::problem::{BundleProblem, Observation};
use crate::reduced::{
    BlockPattern, CgOptions, LinearSolver, ReducedMatrix, ReducedSolver, TileColumn, TiledMatrix,
    MAXK,
};
use nalgebra::{DMatrix, Matrix2, Matrix2x3, Matrix3, SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::{exp_so3, skew, Rigid3};
use rayon::prelude::*;
use std::sync::Arc;

/// Options of [`solve`]. Defaults follow Ceres' trust-region LM: at most 50
/// iterations, initial damping 1e-4, stop when the cost changes by less than 1e-6
/// (relative), the gradient falls below 1e-10 or the step below 1e-8 (relative).
/// The reduced camera system is solved as [`LinearSolver::Auto`] chooses by size;
/// conjugate gradients stop at a relative residual of 1e-6 or after 500 iterations.
#[derive(Clone, Debug)]
pub struct BundleOptions {
    pub max_iterations: usize,
    pub initial_lambda: f64,
    pub function_tolerance: f64,
    pub gradient_tolerance: f64,
    pub parameter_tolerance: f64,
    pub linear_solver: LinearSolver,
    pub cg_max_iterations: usize,
    pub cg_tolerance: f64,
}

impl Default for BundleOptions {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            initial_lambda: 1e-4,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            linear_solver: LinearSolver::Auto,
            cg_max_iterations: 500,
            cg_tolerance: 1e-6,
        }
    }
}

#[derive(Clone, Debug)]
pub struct BundleSummary {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub initial_rmse_px: f64,
    pub final_rmse_px: f64,
    /// LM iterations (accepted and rejected steps).
    pub iterations: usize,
    pub accepted_steps: usize,
    /// Why it stopped.
    pub termination: &'static str,
    /// How the reduced camera system was solved.
    pub linear_solver: &'static str,
}

/// Residual and Jacobians of one observation, already scaled by the robust loss
/// (iteratively reweighted least squares).
#[derive(Clone, Copy)]
struct ObsJacobian<const K: usize> {
    r: Vector2<f64>,
    pose: SMatrix<f64, 2, 6>,
    intr: SMatrix<f64, 2, K>,
    point: Matrix2x3<f64>,
    valid: bool,
}

/// Parameter layout of the reduced camera system.
struct Layout {
    pose_offset: Vec<Option<usize>>,
    intr_offset: Vec<usize>,
    /// Free parameter indices of each camera.
    intr_free: Vec<Vec<usize>>,
    size: usize,
}

impl Layout {
    /// The parameter blocks `(offset, width)` in order: the free poses, then each
    /// camera's free intrinsics.
    fn blocks(&self) -> Vec<(usize, usize)> {
        let mut blocks: Vec<(usize, usize)> =
            self.pose_offset.iter().flatten().map(|&o| (o, 6)).collect();
        blocks.extend(
            self.intr_offset
                .iter()
                .zip(&self.intr_free)
                .filter(|(_, f)| !f.is_empty())
                .map(|(&o, f)| (o, f.len())),
        );
        blocks.sort_unstable();
        blocks
    }

    fn new(p: &BundleProblem) -> Self {
        let mut size = 0;
        let pose_offset = (0..p.poses.len())
            .map(|i| {
                if p.fixed_poses.get(i).copied().unwrap_or(false) {
                    None
                } else {
                    size += 6;
                    Some(size - 6)
                }
            })
            .collect();
        let intr_free: Vec<Vec<usize>> = p
            .cameras
            .iter()
            .enumerate()
            .map(|(c, cam)| {
                (0..cam.model.num_params())
                    .filter(|&k| {
                        p.camera_free
                            .get(c)
                            .and_then(|f| f.get(k))
                            .copied()
                            .unwrap_or(false)
                    })
                    .collect()
            })
            .collect();
        let intr_offset = intr_free
            .iter()
            .map(|f| {
                size += f.len();
                size - f.len()
            })
            .collect();
        Self {
            pose_offset,
            intr_offset,
            intr_free,
            size,
        }
    }
}

fn evaluate<const K: usize>(
    p: &BundleProblem,
    o: &Observation,
    layout: &Layout,
    rotations: &[Matrix3<f64>],
) -> ObsJacobian<K> {
    let c = p.image_camera[o.image];
    let cam = &p.cameras[c];
    let pose = &p.poses[o.image];
    let rot = &rotations[o.image];
    let rx = rot * p.points[o.point];
    let xc = rx + pose.translation;
    let mut j = ObsJacobian {
        r: Vector2::zeros(),
        pose: SMatrix::zeros(),
        intr: SMatrix::zeros(),
        point: Matrix2x3::zeros(),
        valid: false,
    };
    let Some(proj) = cam.project_with_jacobians_any_depth(&xc) else {
        return j;
    };
    // Weighted residual; the loss's IRLS weight applies to it, the Jacobians carry
    // both factors.
    let r = o.shape * (proj.pixel - o.pixel) * o.weight;
    let w = p.loss.weight(r.norm_squared());
    j.r = r * w.sqrt();
    let sw = o.shape * (w.sqrt() * o.weight);
    let d_point = sw * proj.d_point;
    // d xc / d(delta_w, delta_t) for R <- exp(delta_w) R, t <- t + delta_t; a fixed
    // pose (most of a local adjustment's) has no block to fill.
    if layout.pose_offset[o.image].is_some() {
        let mut dxc = SMatrix::<f64, 3, 6>::zeros();
        dxc.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&rx)));
        dxc.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        j.pose = d_point * dxc;
    }
    j.point = d_point * rot;
    for (k, &pi) in layout.intr_free[c].iter().enumerate() {
        j.intr.set_column(k, &(sw * proj.d_params.column(pi)));
    }
    j.valid = true;
    j
}

/// The camera-side blocks an observation touches: (offset, width, Jacobian padded to
/// K columns); the pose block is absent for fixed poses, the intrinsics block when
/// nothing of the camera is refined.
#[inline]
fn camera_blocks<const K: usize>(
    j: &ObsJacobian<K>,
    o: &Observation,
    p: &BundleProblem,
    layout: &Layout,
) -> [(Option<usize>, usize, SMatrix<f64, 2, K>); 2] {
    let c = p.image_camera[o.image];
    let k = layout.intr_free[c].len();
    let mut pose = SMatrix::<f64, 2, K>::zeros();
    pose.fixed_view_mut::<2, 6>(0, 0).copy_from(&j.pose);
    [
        (layout.pose_offset[o.image], 6, pose),
        (
            if k > 0 {
                Some(layout.intr_offset[c])
            } else {
                None
            },
            k,
            j.intr,
        ),
    ]
}

/// One image's share of the normal equations: its pose's gradient and `J^T J`
/// block, the block coupling the pose with its camera's free intrinsics, and its
/// observations' share of the intrinsics' own gradient and block.
struct ImageNormal<const K: usize> {
    gradient: SVector<f64, 6>,
    pose: SMatrix<f64, 6, 6>,
    coupling: SMatrix<f64, K, 6>,
    intrinsics_gradient: SVector<f64, K>,
    intrinsics: SMatrix<f64, K, K>,
}

impl<const K: usize> ImageNormal<K> {
    fn add(&mut self, other: &Self) {
        self.gradient += other.gradient;
        self.pose += other.pose;
        self.coupling += other.coupling;
        self.intrinsics_gradient += other.intrinsics_gradient;
        self.intrinsics += other.intrinsics;
    }
}

impl<const K: usize> Default for ImageNormal<K> {
    fn default() -> Self {
        Self {
            gradient: SVector::zeros(),
            pose: SMatrix::zeros(),
            coupling: SMatrix::zeros(),
            intrinsics_gradient: SVector::zeros(),
            intrinsics: SMatrix::zeros(),
        }
    }
}

/// `a[.., ..wa]^T b[.., ..wb]` of two two-row Jacobians, zero beyond: each entry
/// `a[0, i] b[0, j] + a[1, i] b[1, j]`, as nalgebra's `tr_mul` sums it.
#[inline(always)]
fn gram<const R: usize, const C: usize>(
    a: &SMatrix<f64, 2, R>,
    b: &SMatrix<f64, 2, C>,
    wa: usize,
    wb: usize,
) -> SMatrix<f64, R, C> {
    let mut m = SMatrix::<f64, R, C>::zeros();
    for jc in 0..wb {
        for i in 0..wa {
            m[(i, jc)] = a[(0, i)] * b[(0, jc)] + a[(1, i)] * b[(1, jc)];
        }
    }
    m
}

/// Solves a bundle adjustment problem in place.
pub fn solve(p: &mut BundleProblem, opt: &BundleOptions) -> BundleSummary {
    solve_padded(p, opt, None)
}

/// The Gauss–Newton covariance of each camera's free intrinsics at the problem's
/// current parameters (H&Z §5.2.3 / A6.4: the inverse of the reduced camera
/// system, the points eliminated and the poses marginalised), in units where the
/// whitened residuals have unit variance: scale it by their variance. Rows and
/// columns follow the camera's free parameters in order. The priors on intrinsics
/// count as observations. Undamped: with one pose fixed, the scale gauge is held
/// by holding one coordinate of another pose's translation, which the intrinsics,
/// invariant to the gauge, do not see. A system singular beyond that (a pose its
/// points do not fix) is damped by `1e-9` of its diagonal. `linear_solver` as in
/// [`BundleOptions`] (`Auto` by the problem's size; conjugate gradients run to a
/// relative residual of `1e-10`). `None` for a camera without free intrinsics, and
/// for all where even the damped system is not positive definite.
pub fn intrinsics_covariance(
    p: &BundleProblem,
    linear_solver: LinearSolver,
) -> Vec<Option<DMatrix<f64>>> {
    linearised(p, linear_solver, None)
        .into_iter()
        .map(|c| c.map(|c| c.covariance))
        .collect()
}

/// One camera's [`intrinsics_sensitivity`].
#[derive(Clone, Debug)]
pub struct IntrinsicsSensitivity {
    /// As [`intrinsics_covariance`] gives it.
    pub covariance: DMatrix<f64>,
    /// For each free intrinsic (the covariance's order), the caller's reduction of
    /// the observations' influence on it.
    pub influence: Vec<Vec<f64>>,
}

/// A linear reduction of one free intrinsic's influence: given each observation's
/// influence `g_k` (indexed like the problem's observations; zero where one does not
/// project), whatever the caller keeps of it, e.g. `sum_k g_k . b_k` for an error
/// pattern `b`, the intrinsic's first-order response to it.
pub type InfluenceReduction<'a> = &'a (dyn Fn(&[Vector2<f64>]) -> Vec<f64> + Sync);

/// [`intrinsics_covariance`], and how the observations' errors move each free
/// intrinsic: the rows of `H^-1 J^T W` of the adjusted problem (H&Z A6.4), each
/// observation's influence (Hampel's influence function, linearised): moving the
/// observed pixels by `b_k` moves the intrinsic by `sum_k g_k . b_k` to first order,
/// everything else re-adjusted. They give the intrinsics' response to any pattern of
/// errors, systematic ones included (Förstner 1987, the sensitivity of an estimate
/// to undetected model errors), where the covariance answers for independent errors
/// only. Each intrinsic's influence is computed in turn and handed to `reduce`,
/// whose result alone is kept (the influences of a camera per photo over many
/// photos would not fit in memory). The same gauge and damping as
/// [`intrinsics_covariance`]; the influence does not depend on the gauge.
pub fn intrinsics_sensitivity(
    p: &BundleProblem,
    linear_solver: LinearSolver,
    reduce: InfluenceReduction,
) -> Vec<Option<IntrinsicsSensitivity>> {
    linearised(p, linear_solver, Some(reduce))
}

/// [`intrinsics_covariance`], with the observations' influence reduced by `reduce`.
fn linearised(
    p: &BundleProblem,
    linear_solver: LinearSolver,
    reduce: Option<InfluenceReduction>,
) -> Vec<Option<IntrinsicsSensitivity>> {
    let mut q = p.clone();
    let mut out = Linearised {
        cameras: vec![None; p.cameras.len()],
        reduce,
    };
    let opt = BundleOptions {
        max_iterations: 1,
        initial_lambda: 0.0,
        linear_solver,
        ..Default::default()
    };
    solve_padded(&mut q, &opt, Some(&mut out));
    out.cameras
}

/// What [`solve_padded`] computes instead of a step when asked for the covariance.
struct Linearised<'a> {
    cameras: Vec<Option<IntrinsicsSensitivity>>,
    /// What to keep of the observations' influence, where it is wanted.
    reduce: Option<InfluenceReduction<'a>>,
}

/// The damping, relative to the diagonal, of a reduced camera system that is
/// singular beyond its gauge when [`intrinsics_covariance`] inverts it.
const SINGULAR_DAMPING: f64 = 1e-9;

/// [`solve`], or with `covariance` the intrinsics' covariance at the start (no
/// step taken).
fn solve_padded(
    p: &mut BundleProblem,
    opt: &BundleOptions,
    covariance: Option<&mut Linearised<'_>>,
) -> BundleSummary {
    // Parameter blocks are padded to a fixed width in the inner products: 6 (a pose)
    // unless some camera refines more intrinsics than that.
    let widest = (0..p.cameras.len())
        .map(|c| {
            p.camera_free
                .get(c)
                .map_or(0, |f| f.iter().filter(|&&x| x).count())
        })
        .max()
        .unwrap_or(0);
    // OPENCV's eight intrinsics get a width of their own, so that only FULL_OPENCV's
    // twelve pay for the widest padding.
    if widest <= 6 {
        solve_blocks::<6>(p, opt, covariance)
    } else if widest <= 8 {
        solve_blocks::<8>(p, opt, covariance)
    } else {
        solve_blocks::<MAXK>(p, opt, covariance)
    }
}

/// [`solve`] with parameter blocks padded to `K` columns (`6 <= K <= MAXK`).
fn solve_blocks<const K: usize>(
    p: &mut BundleProblem,
    opt: &BundleOptions,
    mut covariance: Option<&mut Linearised<'_>>,
) -> BundleSummary {
    let layout = Layout::new(p);
    let n = layout.size;
    let np = p.points.len();
    let mut obs_of_point: Vec<Vec<usize>> = vec![Vec::new(); np];
    for (k, o) in p.observations.iter().enumerate() {
        obs_of_point[o.point].push(k);
    }
    let (initial_cost, initial_rmse) = p.cost();
    let mut cost = initial_cost;
    let mut lambda = opt.initial_lambda;
    let mut nu = 2.0;
    let mut iterations = 0;
    let mut accepted = 0;
    let mut termination = "maximum iterations";
    let mut jac: Vec<ObsJacobian<K>> = Vec::with_capacity(p.observations.len());
    let mut recompute = true;
    // Ranges of the observations whose normal equations are summed side by side:
    // one per 16384 observations, at most 16, and at most 64 MiB of per-image sums.
    let normal_chunks = (p.observations.len() / 16384)
        .min((64 << 20) / (std::mem::size_of::<ImageNormal<K>>() * p.poses.len()).max(1))
        .clamp(1, 16);
    let mut image_partials: Vec<ImageNormal<K>> = (0..normal_chunks * p.poses.len())
        .map(|_| ImageNormal::default())
        .collect();
    let mut camera_normals: Vec<(SVector<f64, K>, SMatrix<f64, K, K>)> =
        vec![(SVector::zeros(), SMatrix::zeros()); p.cameras.len()];
    let mut point_blocks = PointBlocks::new(p, &layout, &obs_of_point);
    let mut pattern = None;
    let linear_solver = opt
        .linear_solver
        .resolve(n, || pattern.insert(point_blocks.pattern(&layout)).nnz());
    // Undamped normal equations, kept across rejected steps.
    let mut u = match linear_solver {
        LinearSolver::DenseCholesky | LinearSolver::Auto => {
            ReducedMatrix::dense(n, &layout.blocks())
        }
        _ => {
            let pattern = pattern.unwrap_or_else(|| point_blocks.pattern(&layout));
            point_blocks.locate_pairs(&pattern);
            ReducedMatrix::sparse(Arc::new(pattern))
        }
    };
    // The damped reduced system, rebuilt from `u` at every step.
    let mut s = u.clone();
    let mut reduced_solver = ReducedSolver::default();
    let cg = CgOptions {
        max_iterations: opt.cg_max_iterations,
        tolerance: opt.cg_tolerance,
    };
    // Multiply-adds of the Schur complement: 3 K^2 per pair of a point's blocks.
    let schur_work: usize = (0..np)
        .map(|j| {
            let k = point_blocks.blocks(j).len();
            k * (k + 1) / 2 * 3 * K * K
        })
        .sum();
    // Per-chunk sums of the parallel assembly (block-sparse storage), reused across
    // iterations.
    let mut scratch: Vec<(ReducedMatrix, Vec<f64>)> = Vec::new();
    // The dense assembly's points of each block column, and its per-point terms.
    let blocks = layout.blocks();
    let mut columns: Option<BlockColumns> = None;
    let mut terms: Vec<PointBlockTerms<K>> = Vec::new();
    let mut gc = vec![0.0; n];
    let mut v: Vec<Matrix3<f64>> = vec![Matrix3::zeros(); np];
    let mut gp: Vec<Vector3<f64>> = vec![Vector3::zeros(); np];
    let mut vinv: Vec<Option<Matrix3<f64>>> = Vec::with_capacity(np);
    let (mut old_poses, mut old_cams, mut old_points) =
        (p.poses.clone(), p.cameras.clone(), p.points.clone());
    while iterations < opt.max_iterations {
        iterations += 1;
        if recompute {
            jac.clear();
            let rotations: Vec<Matrix3<f64>> =
                p.poses.iter().map(|q| q.rotation_matrix()).collect();
            p.observations
                .par_iter()
                .map(|o| evaluate(p, o, &layout, &rotations))
                .collect_into_vec(&mut jac);
            u.fill_zero();
            gc.iter_mut().for_each(|x| *x = 0.0);
            // J^T J and J^T r (only the lower triangle: the Cholesky factorisation
            // reads no more; the products skip the intrinsics' padding columns).
            // Each image's share is summed over fixed ranges of the observations,
            // side by side, each range in order into its own compact per-image
            // sums (the Jacobians are read in the order they are stored); the
            // ranges are then added in order, so the sums are the same at any
            // thread count.
            let step = p.observations.len().div_ceil(normal_chunks).max(1);
            image_partials
                .par_chunks_mut(p.poses.len().max(1))
                .enumerate()
                .for_each(|(chunk, sums)| {
                    sums.iter_mut().for_each(|s| *s = ImageNormal::default());
                    let range = (chunk * step).min(p.observations.len())
                        ..((chunk + 1) * step).min(p.observations.len());
                    for (j, o) in jac[range.clone()].iter().zip(&p.observations[range]) {
                        if !j.valid {
                            continue;
                        }
                        let sum = &mut sums[o.image];
                        let k = layout.intr_free[p.image_camera[o.image]].len();
                        let free_pose = layout.pose_offset[o.image].is_some();
                        if free_pose {
                            sum.gradient += j.pose.tr_mul(&j.r);
                            sum.pose += j.pose.tr_mul(&j.pose);
                        }
                        if k > 0 {
                            for a in 0..k {
                                sum.intrinsics_gradient[a] +=
                                    j.intr[(0, a)] * j.r[0] + j.intr[(1, a)] * j.r[1];
                            }
                            sum.intrinsics += gram(&j.intr, &j.intr, k, k);
                            if free_pose {
                                sum.coupling += gram(&j.intr, &j.pose, k, 6);
                            }
                        }
                    }
                });
            let (first, rest) = image_partials.split_at_mut(p.poses.len());
            for later in rest.chunks(p.poses.len().max(1)) {
                for (sum, part) in first.iter_mut().zip(later) {
                    sum.add(part);
                }
            }
            let image_normals = &*first;
            camera_normals
                .iter_mut()
                .for_each(|(g, m)| (*g, *m) = (SVector::zeros(), SMatrix::zeros()));
            for (i, sum) in image_normals.iter().enumerate() {
                let c = p.image_camera[i];
                let k = layout.intr_free[c].len();
                let io = layout.intr_offset[c];
                if k > 0 {
                    camera_normals[c].0 += sum.intrinsics_gradient;
                    camera_normals[c].1 += sum.intrinsics;
                }
                let Some(po) = layout.pose_offset[i] else {
                    continue;
                };
                for a in 0..6 {
                    gc[po + a] += sum.gradient[a];
                }
                u.add_block(po, po, 6, 6, &sum.pose, 1.0);
                if k > 0 {
                    if po < io {
                        u.add_block(io, po, k, 6, &sum.coupling, 1.0);
                    } else {
                        u.add_block(po, io, 6, k, &sum.coupling.transpose(), 1.0);
                    }
                }
            }
            for (c, (g, m)) in camera_normals.iter().enumerate() {
                let k = layout.intr_free[c].len();
                if k > 0 {
                    let io = layout.intr_offset[c];
                    for a in 0..k {
                        gc[io + a] += g[a];
                    }
                    u.add_block(io, io, k, k, m, 1.0);
                }
            }
            // Priors on intrinsics: whitened residual r = (x - mean) / sigma, J = 1 / sigma,
            // reweighted by the prior's loss as the observations are.
            for pr in &p.camera_priors {
                let c = pr.camera;
                let Some(k) = layout.intr_free[c].iter().position(|&q| q == pr.parameter) else {
                    continue;
                };
                let off = layout.intr_offset[c] + k;
                let (r, w) = (pr.residual(&p.cameras), pr.weight(&p.cameras));
                gc[off] += w * r / pr.sigma;
                u.add_diagonal(off, w / (pr.sigma * pr.sigma));
            }
            v.par_iter_mut()
                .zip(gp.par_iter_mut())
                .zip(&obs_of_point)
                .enumerate()
                .for_each(|(j, ((vj, gj), obs))| {
                    *vj = Matrix3::zeros();
                    *gj = Vector3::zeros();
                    if p.point_fixed(j) {
                        return;
                    }
                    for &k in obs {
                        let jk = &jac[k];
                        if jk.valid {
                            *vj += jk.point.tr_mul(&jk.point);
                            *gj += jk.point.tr_mul(&jk.r);
                        }
                    }
                });
            let gmax = gc
                .iter()
                .map(|x| x.abs())
                .chain(gp.iter().map(|g| g.amax()))
                .fold(0.0, f64::max);
            if gmax < opt.gradient_tolerance && covariance.is_none() {
                termination = "gradient tolerance";
                break;
            }
        }
        // Damped reduced camera system S = U + lambda D - sum_j W_j (V_j + lambda D_j)^-1 W_j^T
        // (lower triangle only).
        s.copy_from(&u);
        let mut rhs: Vec<f64> = gc.iter().map(|g| -g).collect();
        let diag_u: Vec<f64> = (0..n).map(|i| u.diagonal(i).clamp(1e-6, 1e32)).collect();
        for (i, d) in diag_u.iter().enumerate() {
            s.add_diagonal(i, lambda * d);
        }
        // A held point has no block: it is neither eliminated nor moved.
        v.par_iter()
            .enumerate()
            .map(|(j, vj)| {
                if p.point_fixed(j) {
                    return None;
                }
                let mut d = *vj;
                for k in 0..3 {
                    d[(k, k)] += lambda * vj[(k, k)].clamp(1e-6, 1e32);
                }
                d.try_inverse()
            })
            .collect_into_vec(&mut vinv);
        let schur = SchurInputs {
            p,
            layout: &layout,
            jac: &jac,
            obs_of_point: &obs_of_point,
            point_blocks: &point_blocks,
            vinv: &vinv,
            gp: &gp,
        };
        // A dense matrix larger than the caches, with long tracks, is assembled by
        // block columns; otherwise by points, in chunks with a copy of it each.
        let by_columns = s.bytes() > DENSE_BY_COLUMNS_BYTES
            && schur_work >= DENSE_BY_COLUMNS_PAIRS * 3 * K * K * np;
        if let Some(m) = s.as_dense_mut().filter(|_| by_columns) {
            let columns = columns.get_or_insert_with(|| BlockColumns::new(&point_blocks, &blocks));
            dense_schur(m, &mut rhs, &blocks, columns, &schur, &mut terms);
        } else {
            let chunks = chunk_count(np, schur_work, s.bytes());
            accumulate(
                &mut s,
                &mut rhs,
                np,
                &mut scratch,
                chunks,
                |range, s, rhs| {
                    // W blocks of a point, one per parameter block it touches, by
                    // offset.
                    let mut wblocks: Vec<PointBlockTerms<K>> = Vec::new();
                    for jpt in range {
                        let mine = point_blocks.blocks(jpt);
                        wblocks.clear();
                        wblocks.resize(mine.len(), PointBlockTerms::default());
                        if !schur.point_terms(jpt, &mut wblocks) {
                            continue;
                        }
                        for (ia, ((oa, wa), ta)) in mine.iter().zip(&wblocks).enumerate() {
                            for a in 0..*wa {
                                rhs[oa + a] += ta.t[a];
                            }
                            for (ib, ((ob, wb), tb)) in mine[..=ia].iter().zip(&wblocks).enumerate()
                            {
                                let prefix = point_blocks.pair_prefix(jpt, ia, ib);
                                let (wv, wmb) = (&ta.wv, &tb.w);
                                if *wa == K && *wb == K {
                                    s.sub_outer(prefix, *oa, *ob, wv, wmb);
                                    continue;
                                }
                                if *wa == 6 && *wb == 6 {
                                    // Two poses where blocks are wider (a camera
                                    // refines more than six intrinsics): their six
                                    // rows.
                                    let (a6, b6) = (
                                        wv.fixed_rows::<6>(0).into_owned(),
                                        wmb.fixed_rows::<6>(0).into_owned(),
                                    );
                                    s.sub_outer(prefix, *oa, *ob, &a6, &b6);
                                    continue;
                                }
                                let prod: SMatrix<f64, K, K> = wv * wmb.transpose();
                                match prefix {
                                    Some(prefix) => {
                                        s.add_block_at(prefix, *ob, *wa, *wb, &prod, -1.0)
                                    }
                                    None => s.add_block(*oa, *ob, *wa, *wb, &prod, -1.0),
                                }
                            }
                        }
                    }
                },
            );
        }
        if let Some(out) = covariance.as_mut() {
            // With one pose fixed, the scale is the gauge left: every other pose's
            // translation moves by `t_i + R_i C_0` (C_0 the fixed camera's centre).
            // Holding that motion's largest coordinate fixes it, exactly.
            let fixed: Vec<usize> = (0..p.poses.len())
                .filter(|&i| layout.pose_offset[i].is_none())
                .collect();
            if fixed.len() == 1 {
                let c0 = p.poses[fixed[0]].inverse().translation;
                let hold = (0..p.poses.len())
                    .filter_map(|i| {
                        let po = layout.pose_offset[i]?;
                        let v = p.poses[i].translation + p.poses[i].rotation_matrix() * c0;
                        let k = v.iamax();
                        Some((po + 3 + k, v[k].abs()))
                    })
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((j, _)) = hold {
                    s.add_diagonal(j, 1e8 * diag_u[j]);
                }
            }
            // Columns of S^-1 at each free intrinsic. Where the system is too large
            // to factorise, conjugate gradients solve them to a tighter tolerance
            // than a step needs: the flat directions are what the covariance is for.
            let columns: Vec<(usize, usize)> = (0..p.cameras.len())
                .flat_map(|c| (0..layout.intr_free[c].len()).map(move |a| (c, a)))
                .collect();
            let unit = |&(c, a): &(usize, usize)| {
                let mut e = vec![0.0; n];
                e[layout.intr_offset[c] + a] = 1.0;
                e
            };
            let (solver, cg) = match linear_solver {
                LinearSolver::ConjugateGradients => (
                    linear_solver,
                    CgOptions {
                        max_iterations: 10 * cg.max_iterations,
                        tolerance: 1e-10,
                    },
                ),
                other => (other, cg),
            };
            let mut solve_all = |s: &ReducedMatrix| -> Result<Vec<Vec<f64>>, _> {
                columns
                    .iter()
                    .map(|col| reduced_solver.solve(s, &unit(col), solver, cg))
                    .collect()
            };
            let mut solved = solve_all(&s);
            if solved.is_err() {
                // A direction other than the gauge left free (a pose its points do
                // not fix): damped, it no longer hides the intrinsics' covariance.
                for (i, d) in diag_u.iter().enumerate() {
                    s.add_diagonal(i, SINGULAR_DAMPING * d);
                }
                solved = solve_all(&s);
            }
            if let Ok(solved) = solved {
                // Each column's influence: J H^-1 e per observation (the points'
                // part of H^-1 e by back-substitution), unwhitened.
                let influence: Vec<Vec<f64>> = match out.reduce {
                    Some(reduce) => {
                        let whitening = observation_whitening(p);
                        solved
                            .iter()
                            .map(|x| {
                                let dp =
                                    point_steps(p, &layout, &jac, &obs_of_point, &vinv, x, None);
                                reduce(&observation_influence(p, &layout, &jac, &whitening, x, &dp))
                            })
                            .collect()
                    }
                    None => Vec::new(),
                };
                for (c, slot) in out.cameras.iter_mut().enumerate() {
                    let k = layout.intr_free[c].len();
                    if k == 0 {
                        continue;
                    }
                    let first = columns.iter().position(|&(cc, _)| cc == c).unwrap();
                    let io = layout.intr_offset[c];
                    *slot = Some(IntrinsicsSensitivity {
                        covariance: DMatrix::from_fn(k, k, |i, j| solved[first + j][io + i]),
                        influence: influence
                            .get(first..first + k)
                            .map_or(Vec::new(), <[_]>::to_vec),
                    });
                }
            }
            termination = "covariance";
            break;
        }
        let dc = match reduced_solver.solve(&s, &rhs, linear_solver, cg) {
            Ok(dc) => dc,
            Err(_) => {
                recompute = false;
                if !increase_damping(&mut lambda, &mut nu) {
                    termination = "damping too large";
                    break;
                }
                continue;
            }
        };
        // Back-substitution for the points: dp_j = (V_j + lambda D_j)^-1 (-g_j - W_j^T dc).
        let dp = point_steps(p, &layout, &jac, &obs_of_point, &vinv, &dc, Some(&gp));
        let pred = if linear_solver == LinearSolver::ConjugateGradients {
            // An inexact step: evaluate the model, -(g^T d + |J d|^2 / 2).
            model_decrease(p, &layout, &jac, &dc, &dp, &gc, &gp)
        } else {
            // The exact step of the damped system: 1/2 d^T (lambda D d - g).
            let mut pred = 0.0;
            for i in 0..n {
                pred += 0.5 * dc[i] * (lambda * diag_u[i] * dc[i] - gc[i]);
            }
            for (jpt, d) in dp.iter().enumerate() {
                for k in 0..3 {
                    pred += 0.5
                        * d[k]
                        * (lambda * v[jpt][(k, k)].clamp(1e-6, 1e32) * d[k] - gp[jpt][k]);
                }
            }
            pred
        };
        // Candidate parameters; the current ones are kept (in reused buffers) to be
        // restored if the step is rejected.
        old_poses.clone_from(&p.poses);
        old_cams.clone_from(&p.cameras);
        old_points.clone_from(&p.points);
        let mut step_norm2 = 0.0;
        let mut param_norm2 = 0.0;
        for (i, pose) in p.poses.iter_mut().enumerate() {
            if let Some(off) = layout.pose_offset[i] {
                let dw = Vector3::new(dc[off], dc[off + 1], dc[off + 2]);
                let dt = Vector3::new(dc[off + 3], dc[off + 4], dc[off + 5]);
                let r = exp_so3(&dw) * pose.rotation_matrix();
                param_norm2 += pose.translation.norm_squared();
                *pose = Rigid3::from_rt(&r, &(pose.translation + dt));
                step_norm2 += dw.norm_squared() + dt.norm_squared();
            }
        }
        for (c, cam) in p.cameras.iter_mut().enumerate() {
            let off = layout.intr_offset[c];
            let free = layout.intr_free[c].clone();
            let params = cam.params_mut();
            for (k, &pi) in free.iter().enumerate() {
                param_norm2 += params[pi] * params[pi];
                params[pi] += dc[off + k];
                step_norm2 += dc[off + k] * dc[off + k];
            }
        }
        for (x, d) in p.points.iter_mut().zip(&dp) {
            param_norm2 += x.norm_squared();
            *x += d;
            step_norm2 += d.norm_squared();
        }
        let (new_cost, _) = p.cost();
        let rho = if pred > 0.0 {
            (cost - new_cost) / pred
        } else {
            -1.0
        };
        if new_cost.is_finite() && new_cost < cost && rho > 0.0 {
            let rel = (cost - new_cost) / cost;
            cost = new_cost;
            accepted += 1;
            lambda *= (1.0 / 3.0f64).max(1.0 - (2.0 * rho - 1.0).powi(3));
            nu = 2.0;
            recompute = true;
            if rel < opt.function_tolerance {
                termination = "function tolerance";
                break;
            }
            if step_norm2.sqrt()
                < opt.parameter_tolerance * (param_norm2.sqrt() + opt.parameter_tolerance)
            {
                termination = "parameter tolerance";
                break;
            }
        } else {
            std::mem::swap(&mut p.poses, &mut old_poses);
            std::mem::swap(&mut p.cameras, &mut old_cams);
            std::mem::swap(&mut p.points, &mut old_points);
            recompute = false;
            if !increase_damping(&mut lambda, &mut nu) {
                termination = "damping too large";
                break;
            }
        }
    }
    let (final_cost, final_rmse) = p.cost();
    BundleSummary {
        initial_cost,
        final_cost,
        initial_rmse_px: initial_rmse,
        final_rmse_px: final_rmse,
        iterations,
        accepted_steps: accepted,
        termination,
        linear_solver: linear_solver.name(),
    }
}

/// The points' part of a step whose camera part is `dc`: `V_j^-1 (-g_j - W_j^T dc)`
/// for each point `j` (`g` zero where `None`), zero where `V_j` is singular.
fn point_steps<const K: usize>(
    p: &BundleProblem,
    layout: &Layout,
    jac: &[ObsJacobian<K>],
    obs_of_point: &[Vec<usize>],
    vinv: &[Option<Matrix3<f64>>],
    dc: &[f64],
    gp: Option<&[Vector3<f64>]>,
) -> Vec<Vector3<f64>> {
    obs_of_point
        .par_iter()
        .enumerate()
        .map(|(jpt, obs)| {
            let Some(vi) = vinv[jpt] else {
                return Vector3::zeros();
            };
            let mut t = gp.map_or(Vector3::zeros(), |g| -g[jpt]);
            for &k in obs {
                let (jk, o) = (&jac[k], &p.observations[k]);
                if !jk.valid {
                    continue;
                }
                for (off, w, jblk) in camera_blocks(jk, o, p, layout) {
                    let Some(off) = off else { continue };
                    // W^T dc of this block: J_point^T (J_cam d).
                    t -= jk.point.tr_mul(&(jblk * block_step::<K>(dc, off, w)));
                }
            }
            vi * t
        })
        .collect()
}

/// `J_k d` of one observation: its whitened Jacobian times a step `d` (`dc` for the
/// cameras, `dp` for the points).
#[inline]
fn jacobian_times<const K: usize>(
    jk: &ObsJacobian<K>,
    o: &Observation,
    p: &BundleProblem,
    layout: &Layout,
    dc: &[f64],
    dp: &[Vector3<f64>],
) -> Vector2<f64> {
    let mut r = jk.point * dp[o.point];
    for (off, w, jblk) in camera_blocks(jk, o, p, layout) {
        let Some(off) = off else { continue };
        r += jblk * block_step::<K>(dc, off, w);
    }
    r
}

/// The `w` entries of the camera-side step `dc` at `off`, padded to `K`.
#[inline]
fn block_step<const K: usize>(dc: &[f64], off: usize, w: usize) -> SVector<f64, K> {
    let mut d = SVector::<f64, K>::zeros();
    d.as_mut_slice()[..w].copy_from_slice(&dc[off..off + w]);
    d
}

/// Each observation's whitening `L_k^T = shape^T * weight * sqrt(loss weight)` at the
/// current parameters (the loss's weight taken at its whitened residual), as the
/// Jacobians carry it.
fn observation_whitening(p: &BundleProblem) -> Vec<Matrix2<f64>> {
    p.observations
        .par_iter()
        .map(|o| {
            let r = o.shape * p.residual(o) * o.weight;
            o.shape.transpose() * (p.loss.weight(r.norm_squared()).sqrt() * o.weight)
        })
        .collect()
}

/// `L_k^T J_k d` for each observation `k`, where `d` is a step (`dc` for the
/// cameras, `dp` for the points), `J_k` the observation's whitened Jacobian and
/// `L_k^T` its whitening's transpose ([`observation_whitening`]): with
/// `d = H^-1 e`, how far a pixel error of observation `k` moves the parameter `e`
/// picks.
fn observation_influence<const K: usize>(
    p: &BundleProblem,
    layout: &Layout,
    jac: &[ObsJacobian<K>],
    whitening: &[Matrix2<f64>],
    dc: &[f64],
    dp: &[Vector3<f64>],
) -> Vec<Vector2<f64>> {
    (jac.par_iter().zip(&p.observations).zip(whitening))
        .map(|((jk, o), lt)| {
            if !jk.valid {
                return Vector2::zeros();
            }
            lt * jacobian_times(jk, o, p, layout, dc, dp)
        })
        .collect()
}

/// After a rejected step: `lambda *= nu`, `nu *= 2` (Nielsen's schedule, as Ceres);
/// false once the damping is too large to go on.
fn increase_damping(lambda: &mut f64, nu: &mut f64) -> bool {
    *lambda *= *nu;
    *nu *= 2.0;
    *lambda <= 1e16
}

/// What the Schur complement's assembly reads: the problem, its Jacobians and the
/// points' damped inverse blocks and gradients.
struct SchurInputs<'a, const K: usize> {
    p: &'a BundleProblem,
    layout: &'a Layout,
    jac: &'a [ObsJacobian<K>],
    obs_of_point: &'a [Vec<usize>],
    point_blocks: &'a PointBlocks,
    vinv: &'a [Option<Matrix3<f64>>],
    gp: &'a [Vector3<f64>],
}

/// A point's terms in one of its parameter blocks: `W = J_block^T J_point`,
/// `W V^-1`, and `W V^-1 g_point` (its share of the reduced right-hand side).
#[derive(Clone, Copy)]
struct PointBlockTerms<const K: usize> {
    w: SMatrix<f64, K, 3>,
    wv: SMatrix<f64, K, 3>,
    t: SVector<f64, K>,
}

impl<const K: usize> Default for PointBlockTerms<K> {
    fn default() -> Self {
        Self {
            w: SMatrix::zeros(),
            wv: SMatrix::zeros(),
            t: SVector::zeros(),
        }
    }
}

impl<const K: usize> SchurInputs<'_, K> {
    /// Fills `out` (zeroed, one entry per block of the point, by offset) with the
    /// point's terms; false where its block is singular (the point is left out).
    #[inline]
    fn point_terms(&self, jpt: usize, out: &mut [PointBlockTerms<K>]) -> bool {
        let Some(vi) = self.vinv[jpt] else {
            return false;
        };
        let (p, layout) = (self.p, self.layout);
        let mine = self.point_blocks.blocks(jpt);
        let at = |off: usize| {
            mine.binary_search_by_key(&off, |b| b.0)
                .expect("the point's blocks")
        };
        for &k in &self.obs_of_point[jpt] {
            let (jk, o) = (&self.jac[k], &p.observations[k]);
            if !jk.valid {
                continue;
            }
            // W = J_camera^T J_point of the pose and the intrinsics blocks.
            if let Some(po) = layout.pose_offset[o.image] {
                let mut wp = out[at(po)].w.fixed_view_mut::<6, 3>(0, 0);
                wp += jk.pose.tr_mul(&jk.point);
            }
            let c = p.image_camera[o.image];
            if !layout.intr_free[c].is_empty() {
                out[at(layout.intr_offset[c])].w += jk.intr.tr_mul(&jk.point);
            }
        }
        // The reduced right-hand side is -(g_c - W V^-1 g_p).
        let vg = vi * self.gp[jpt];
        for t in out.iter_mut() {
            t.wv = t.w * vi;
            t.t = t.w * vg;
        }
        true
    }
}

/// For each parameter block (in offset order), the points that touch it with the
/// block's place among each point's blocks, by point: the order in which a block
/// column of the dense Schur complement sums its points.
struct BlockColumns {
    start: Vec<usize>,
    entries: Vec<(u32, u32)>,
}

impl BlockColumns {
    fn new(point_blocks: &PointBlocks, blocks: &[(usize, usize)]) -> Self {
        let index = |off: usize| {
            blocks
                .binary_search_by_key(&off, |b| b.0)
                .expect("a parameter block")
        };
        let np = point_blocks.start.len() - 1;
        let mut count = vec![0usize; blocks.len() + 1];
        for &(off, _) in &point_blocks.blocks {
            count[index(off) + 1] += 1;
        }
        for b in 0..blocks.len() {
            count[b + 1] += count[b];
        }
        let start = count.clone();
        let mut entries = vec![(0u32, 0u32); point_blocks.blocks.len()];
        for j in 0..np {
            for (ia, &(off, _)) in point_blocks.blocks(j).iter().enumerate() {
                let b = index(off);
                entries[count[b]] = (j as u32, ia as u32);
                count[b] += 1;
            }
        }
        Self { start, entries }
    }
}

/// Dense reduced matrices above this size, whose points pair at least
/// [`DENSE_BY_COLUMNS_PAIRS`] blocks each on average, are assembled by
/// [`dense_schur`]. Below it the per-point assembly, each chunk of points into its
/// own copy of the matrix, stays in cache and runs as fast or faster (Herz-Jesus-P8,
/// 66 parameters: 1.5 s against 1.7 s over a whole mapping); above it the copies do
/// not, and the block columns win (60 views: 2.5 % of the mapping; 150 views, 903
/// parameters: 27 % of the global adjustments' Schur complement).
const DENSE_BY_COLUMNS_BYTES: usize = 256 << 10;

/// Pairs of blocks per point (`k (k + 1) / 2` for `k` blocks) from which the block
/// columns pay: a short track touches few tiles, and its scattered updates cost
/// no more than the columns' second pass over the point terms (BAL problem-49, 8
/// blocks a point: 0.50–0.70 s either way, run to run; the 60-view rendered set,
/// 17 blocks: 2.5 % faster by columns).
const DENSE_BY_COLUMNS_PAIRS: usize = 100;

/// Blocks of point terms held at once by [`dense_schur`] (about 5 MiB at six
/// intrinsics): the points are taken in ranges of about this many blocks.
const TERMS_PER_PASS: usize = 16384;

/// `S -= sum_j W_j V_j^-1 W_j^T` and `rhs += sum_j W_j V_j^-1 g_j` into dense
/// storage (Triggs et al. 2000, §6.1). The points' terms are formed side by side
/// over a range of points; then every block column sums, side by side, the pairs of
/// blocks below it over those points, in point order, into its own tiles. Each
/// entry's sum runs over the points in order whatever the thread count, and a
/// column's tiles stay in cache while it is summed.
fn dense_schur<const K: usize>(
    m: &mut TiledMatrix,
    rhs: &mut [f64],
    blocks: &[(usize, usize)],
    columns: &BlockColumns,
    inputs: &SchurInputs<'_, K>,
    terms: &mut Vec<PointBlockTerms<K>>,
) {
    let pb = inputs.point_blocks;
    let np = pb.start.len() - 1;
    // Each column's place in its entries, carried from one range to the next.
    let mut cursor: Vec<usize> = columns.start[..blocks.len()].to_vec();
    let mut valid = vec![false; np];
    let mut first = 0;
    while first < np {
        // Points first..last, about TERMS_PER_PASS blocks (at least one point).
        let base = pb.start[first];
        let mut last = first + 1;
        while last < np && pb.start[last + 1] - base <= TERMS_PER_PASS {
            last += 1;
        }
        terms.clear();
        terms.resize(pb.start[last] - base, PointBlockTerms::default());
        // Points in groups of 64, each group its contiguous share of the terms.
        let mut groups = Vec::with_capacity((last - first).div_ceil(64));
        let (mut rest, mut valid_rest): (&mut [PointBlockTerms<K>], &mut [bool]) =
            (terms.as_mut_slice(), &mut valid[first..last]);
        let mut j0 = first;
        while j0 < last {
            let j1 = (j0 + 64).min(last);
            let (mine, later) = std::mem::take(&mut rest).split_at_mut(pb.start[j1] - pb.start[j0]);
            let (vmine, vlater) = std::mem::take(&mut valid_rest).split_at_mut(j1 - j0);
            rest = later;
            valid_rest = vlater;
            groups.push((j0, mine, vmine));
            j0 = j1;
        }
        groups.into_par_iter().for_each(|(j0, mine, vmine)| {
            let group_base = pb.start[j0];
            for (q, v) in vmine.iter_mut().enumerate() {
                let j = j0 + q;
                let range = pb.start[j] - group_base..pb.start[j + 1] - group_base;
                *v = inputs.point_terms(j, &mut mine[range]);
            }
        });
        // Each block column over the range's points, side by side.
        let mut rhs_rest: &mut [f64] = rhs;
        let mut rhs_parts = Vec::with_capacity(blocks.len());
        for &(_, w) in blocks {
            let (mine, later) = std::mem::take(&mut rhs_rest).split_at_mut(w);
            rhs_rest = later;
            rhs_parts.push(mine);
        }
        let terms = &*terms;
        let valid = &valid;
        m.block_columns(blocks)
            .into_par_iter()
            .zip(rhs_parts)
            .zip(cursor.par_iter_mut())
            .enumerate()
            .for_each(|(bi, ((mut column, rhs_b), cur))| {
                let pass = ColumnPass {
                    block: blocks[bi],
                    entries: &columns.entries[..columns.start[bi + 1]],
                    last,
                    base,
                    valid,
                    terms,
                    point_blocks: pb,
                };
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx") {
                    // SAFETY: the CPU has AVX, checked just above.
                    unsafe { pass.run_avx(&mut column, rhs_b, cur) };
                    return;
                }
                pass.run(&mut column, rhs_b, cur);
            });
        first = last;
    }
}

/// One block column's share of [`dense_schur`] over a range of points.
struct ColumnPass<'a, const K: usize> {
    /// The column's block `(offset, width)`.
    block: (usize, usize),
    /// The column's entries of [`BlockColumns`] (from the start of all entries up
    /// to its own end).
    entries: &'a [(u32, u32)],
    /// The range's end (its points are those before it still to be summed) and the
    /// first block of its terms.
    last: usize,
    base: usize,
    valid: &'a [bool],
    terms: &'a [PointBlockTerms<K>],
    point_blocks: &'a PointBlocks,
}

impl<const K: usize> ColumnPass<'_, K> {
    /// Sums the column's points from `*cur` up to the range's end, in order.
    #[inline(always)]
    fn run(&self, column: &mut TileColumn<'_>, rhs_b: &mut [f64], cur: &mut usize) {
        let (ob, wb) = self.block;
        let pb = self.point_blocks;
        while *cur < self.entries.len() {
            let (j, ib) = self.entries[*cur];
            let (j, ib) = (j as usize, ib as usize);
            if j >= self.last {
                break;
            }
            *cur += 1;
            if !self.valid[j] {
                continue;
            }
            let mine = pb.blocks(j);
            let jt = &self.terms[pb.start[j] - self.base..pb.start[j + 1] - self.base];
            let tb = &jt[ib];
            for a in 0..wb {
                rhs_b[a] += tb.t[a];
            }
            for (&(oa, wa), ta) in mine[ib..].iter().zip(&jt[ib..]) {
                debug_assert!(oa >= ob);
                column.sub_outer(oa, wa, &ta.wv, wb, &tb.w);
            }
        }
    }

    /// [`Self::run`] compiled for AVX, so that the tile kernel is inlined.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn run_avx(&self, column: &mut TileColumn<'_>, rhs_b: &mut [f64], cur: &mut usize) {
        self.run(column, rhs_b, cur);
    }
}

/// How many chunks the Schur complement's assembly over `items` points, `work`
/// multiply-adds in all, runs in: a function of the problem's size only (never of
/// the thread count, so sums are the same at any thread count). Each chunk has at
/// least 1024 items and 64 multiply-adds per matrix entry it must zero and add
/// back; at most 16 chunks and 256 MiB of per-chunk matrices.
fn chunk_count(items: usize, work: usize, matrix_bytes: usize) -> usize {
    let entries = (matrix_bytes / 8).max(1);
    let by_items = items / 1024;
    let by_work = work / (64 * entries);
    let by_memory = (256 << 20) / matrix_bytes.max(1);
    by_items.min(by_work).min(by_memory).clamp(1, 16)
}

/// Adds what `f` accumulates over `0..items` to `(m, g)`. With `chunks > 1` the
/// items are split into that many fixed ranges, each summed from zero in parallel
/// into its own buffers, which are then added in order; with 1, `f` adds directly.
fn accumulate<F>(
    m: &mut ReducedMatrix,
    g: &mut [f64],
    items: usize,
    scratch: &mut Vec<(ReducedMatrix, Vec<f64>)>,
    chunks: usize,
    f: F,
) where
    F: Fn(std::ops::Range<usize>, &mut ReducedMatrix, &mut [f64]) + Sync,
{
    if chunks <= 1 {
        f(0..items, m, g);
        return;
    }
    while scratch.len() < chunks {
        scratch.push((m.clone(), vec![0.0; g.len()]));
    }
    let step = items.div_ceil(chunks);
    scratch[..chunks]
        .par_iter_mut()
        .enumerate()
        .for_each(|(c, (cm, cg))| {
            cm.fill_zero();
            cg.iter_mut().for_each(|x| *x = 0.0);
            f((c * step).min(items)..((c + 1) * step).min(items), cm, cg);
        });
    for (cm, cg) in &scratch[..chunks] {
        m.add_assign(cm);
        for (a, b) in g.iter_mut().zip(cg) {
            *a += b;
        }
    }
}

/// The camera-side parameter blocks each point touches, `(offset, width)` sorted by
/// offset, and for a block-sparse system where each pair of them lies in its values.
struct PointBlocks {
    start: Vec<usize>,
    blocks: Vec<(usize, usize)>,
    /// Per point, the off-diagonal pairs `(a, b)`, `b < a`, at
    /// `pair_start[j] + a (a - 1) / 2 + b`: their row position in the block column.
    pair_start: Vec<usize>,
    pair_prefix: Vec<usize>,
}

impl PointBlocks {
    fn new(p: &BundleProblem, layout: &Layout, obs_of_point: &[Vec<usize>]) -> Self {
        let mut start = Vec::with_capacity(obs_of_point.len() + 1);
        let mut blocks = Vec::new();
        let mut mine = Vec::new();
        start.push(0);
        for obs in obs_of_point {
            mine.clear();
            for &k in obs {
                let o = &p.observations[k];
                let c = p.image_camera[o.image];
                if let Some(off) = layout.pose_offset[o.image] {
                    mine.push((off, 6));
                }
                let w = layout.intr_free[c].len();
                if w > 0 {
                    mine.push((layout.intr_offset[c], w));
                }
            }
            mine.sort_unstable();
            mine.dedup();
            blocks.extend_from_slice(&mine);
            start.push(blocks.len());
        }
        Self {
            start,
            blocks,
            pair_start: Vec::new(),
            pair_prefix: Vec::new(),
        }
    }

    #[inline]
    fn blocks(&self, point: usize) -> &[(usize, usize)] {
        &self.blocks[self.start[point]..self.start[point + 1]]
    }

    /// The block pattern of the reduced camera system: any two blocks seen with one
    /// point are coupled through it.
    fn pattern(&self, layout: &Layout) -> BlockPattern {
        let mut all: Vec<(usize, usize)> = layout
            .pose_offset
            .iter()
            .flatten()
            .map(|&o| (o, 6))
            .collect();
        for (c, f) in layout.intr_free.iter().enumerate() {
            if !f.is_empty() {
                all.push((layout.intr_offset[c], f.len()));
            }
        }
        // (An observation's pose and intrinsics are both among its point's blocks.)
        let cliques: Vec<&[(usize, usize)]> =
            (0..self.start.len() - 1).map(|j| self.blocks(j)).collect();
        BlockPattern::new(layout.size, all, &cliques)
    }

    /// Records where each point's block pairs lie in `pattern`'s values.
    fn locate_pairs(&mut self, pattern: &BlockPattern) {
        self.pair_start.clear();
        self.pair_prefix.clear();
        for j in 0..self.start.len() - 1 {
            self.pair_start.push(self.pair_prefix.len());
            let mine = &self.blocks[self.start[j]..self.start[j + 1]];
            for (i, &(a, _)) in mine.iter().enumerate() {
                for &(b, _) in &mine[..i] {
                    self.pair_prefix.push(pattern.prefix(a, b));
                }
            }
        }
    }

    /// Where the pair of the point's blocks `a >= b` lies; `None` for a diagonal
    /// block or a dense system.
    #[inline]
    fn pair_prefix(&self, point: usize, a: usize, b: usize) -> Option<usize> {
        if a == b || self.pair_start.is_empty() {
            return None;
        }
        Some(self.pair_prefix[self.pair_start[point] + a * (a - 1) / 2 + b])
    }
}

/// The decrease `-(g^T d + |J d|^2 / 2)` of the undamped Gauss–Newton model for the
/// step `(dc, dp)`, for steps that do not solve the damped system exactly.
fn model_decrease<const K: usize>(
    p: &BundleProblem,
    layout: &Layout,
    jac: &[ObsJacobian<K>],
    dc: &[f64],
    dp: &[Vector3<f64>],
    gc: &[f64],
    gp: &[Vector3<f64>],
) -> f64 {
    let jd2: f64 = jac
        .iter()
        .zip(&p.observations)
        .filter(|(j, _)| j.valid)
        .map(|(j, o)| jacobian_times(j, o, p, layout, dc, dp).norm_squared())
        .sum();
    let mut prior = 0.0;
    for pr in &p.camera_priors {
        let c = pr.camera;
        if let Some(k) = layout.intr_free[c].iter().position(|&q| q == pr.parameter) {
            prior += pr.weight(&p.cameras) * (dc[layout.intr_offset[c] + k] / pr.sigma).powi(2);
        }
    }
    let g: f64 = gc.iter().zip(dc).map(|(a, b)| a * b).sum::<f64>()
        + gp.iter().zip(dp).map(|(a, b)| a.dot(b)).sum::<f64>();
    -(g + 0.5 * (jd2 + prior))
}
