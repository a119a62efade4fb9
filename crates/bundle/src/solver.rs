//! Levenberg–Marquardt with the Schur complement on the points.

use crate::problem::{BundleProblem, Observation};
use faer::linalg::solvers::{Llt, Solve};
use faer::{Mat, Side};
use nalgebra::{Matrix2x3, Matrix3, SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::{exp_so3, skew, Rigid3};
use rayon::prelude::*;

/// Options of [`solve`]. Defaults follow Ceres' trust-region LM: at most 50
/// iterations, initial damping 1e-4, stop when the cost changes by less than 1e-6
/// (relative), the gradient falls below 1e-10 or the step below 1e-8 (relative).
#[derive(Clone, Debug)]
pub struct BundleOptions {
    pub max_iterations: usize,
    pub initial_lambda: f64,
    pub function_tolerance: f64,
    pub gradient_tolerance: f64,
    pub parameter_tolerance: f64,
}

impl Default for BundleOptions {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            initial_lambda: 1e-4,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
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
}

const MAXK: usize = 8;

/// Residual and Jacobians of one observation, already scaled by the robust loss
/// (iteratively reweighted least squares).
#[derive(Clone, Copy)]
struct ObsJacobian {
    r: Vector2<f64>,
    pose: SMatrix<f64, 2, 6>,
    intr: SMatrix<f64, 2, MAXK>,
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

fn evaluate(p: &BundleProblem, o: &Observation, layout: &Layout) -> ObsJacobian {
    let c = p.image_camera[o.image];
    let cam = &p.cameras[c];
    let pose = &p.poses[o.image];
    let rx = pose.rotation * p.points[o.point];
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
    let r = (proj.pixel - o.pixel) * o.weight;
    let (_, w) = p.loss.evaluate(r.norm_squared());
    j.r = r * w.sqrt();
    let sw = w.sqrt() * o.weight;
    // d xc / d(delta_w, delta_t) for R <- exp(delta_w) R, t <- t + delta_t.
    let mut dxc = SMatrix::<f64, 3, 6>::zeros();
    dxc.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&rx)));
    dxc.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    j.pose = proj.d_point * dxc * sw;
    j.point = proj.d_point * pose.rotation.to_rotation_matrix().into_inner() * sw;
    for (k, &pi) in layout.intr_free[c].iter().enumerate() {
        j.intr.set_column(k, &(proj.d_params.column(pi) * sw));
    }
    j.valid = true;
    j
}

/// The camera-side blocks an observation touches: (offset, width, Jacobian padded to
/// MAXK columns); the pose block is absent for fixed poses, the intrinsics block when
/// nothing of the camera is refined.
#[inline]
fn camera_blocks(
    j: &ObsJacobian,
    o: &Observation,
    p: &BundleProblem,
    layout: &Layout,
) -> [(Option<usize>, usize, SMatrix<f64, 2, MAXK>); 2] {
    let c = p.image_camera[o.image];
    let k = layout.intr_free[c].len();
    let mut pose = SMatrix::<f64, 2, MAXK>::zeros();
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

/// `m[oa.., ob..] += scale * blk[..wa, ..wb]`, written column by column (faer is column-major).
#[inline]
fn add_block(
    m: &mut Mat<f64>,
    oa: usize,
    ob: usize,
    wa: usize,
    wb: usize,
    blk: &SMatrix<f64, MAXK, MAXK>,
    scale: f64,
) {
    for b in 0..wb {
        let col = m
            .col_mut(ob + b)
            .try_as_col_major_mut()
            .expect("column-major")
            .as_slice_mut();
        for (a, d) in col[oa..oa + wa].iter_mut().enumerate() {
            *d += scale * blk[(a, b)];
        }
    }
}

/// Solves a bundle adjustment problem in place.
pub fn solve(p: &mut BundleProblem, opt: &BundleOptions) -> BundleSummary {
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
    let mut jac: Vec<ObsJacobian> = Vec::with_capacity(p.observations.len());
    let mut recompute = true;
    // Undamped normal equations, kept across rejected steps.
    let mut u = Mat::<f64>::zeros(n, n);
    let mut gc = vec![0.0; n];
    let mut v: Vec<Matrix3<f64>> = vec![Matrix3::zeros(); np];
    let mut gp: Vec<Vector3<f64>> = vec![Vector3::zeros(); np];
    while iterations < opt.max_iterations {
        iterations += 1;
        if recompute {
            jac.clear();
            p.observations
                .par_iter()
                .map(|o| evaluate(p, o, &layout))
                .collect_into_vec(&mut jac);
            u.fill(0.0);
            gc.iter_mut().for_each(|x| *x = 0.0);
            for (j, o) in jac.iter().zip(&p.observations) {
                if !j.valid {
                    continue;
                }
                let blocks = camera_blocks(j, o, p, &layout);
                for (oa, wa, ja) in blocks.iter() {
                    let Some(oa) = *oa else { continue };
                    let g = ja.tr_mul(&j.r);
                    for a in 0..*wa {
                        gc[oa + a] += g[a];
                    }
                    for (ob, wb, jb) in blocks.iter() {
                        // Only the lower triangle: the Cholesky factorisation reads no more.
                        let Some(ob) = ob.filter(|&ob| ob <= oa) else {
                            continue;
                        };
                        let prod = ja.tr_mul(jb);
                        add_block(&mut u, oa, ob, *wa, *wb, &prod, 1.0);
                    }
                }
            }
            // Priors on intrinsics: whitened residual r = (x - mean) / sigma, J = 1 / sigma.
            for pr in &p.camera_priors {
                let c = pr.camera;
                let Some(k) = layout.intr_free[c].iter().position(|&q| q == pr.parameter) else {
                    continue;
                };
                let off = layout.intr_offset[c] + k;
                let r = pr.residual(&p.cameras);
                gc[off] += r / pr.sigma;
                u[(off, off)] += 1.0 / (pr.sigma * pr.sigma);
            }
            v.par_iter_mut()
                .zip(gp.par_iter_mut())
                .zip(&obs_of_point)
                .for_each(|((vj, gj), obs)| {
                    *vj = Matrix3::zeros();
                    *gj = Vector3::zeros();
                    for &k in obs {
                        let jk = &jac[k];
                        if jk.valid {
                            *vj += jk.point.transpose() * jk.point;
                            *gj += jk.point.transpose() * jk.r;
                        }
                    }
                });
            let gmax = gc
                .iter()
                .map(|x| x.abs())
                .chain(gp.iter().map(|g| g.amax()))
                .fold(0.0, f64::max);
            if gmax < opt.gradient_tolerance {
                termination = "gradient tolerance";
                break;
            }
        }
        // Damped reduced camera system S = U + lambda D - sum_j W_j (V_j + lambda D_j)^-1 W_j^T
        // (lower triangle only).
        let mut s = u.clone();
        let mut rhs = Mat::<f64>::from_fn(n, 1, |i, _| -gc[i]);
        let diag_u: Vec<f64> = (0..n).map(|i| u[(i, i)].clamp(1e-6, 1e32)).collect();
        for i in 0..n {
            s[(i, i)] += lambda * diag_u[i];
        }
        let vinv: Vec<Option<Matrix3<f64>>> = v
            .par_iter()
            .map(|vj| {
                let mut d = *vj;
                for k in 0..3 {
                    d[(k, k)] += lambda * vj[(k, k)].clamp(1e-6, 1e32);
                }
                d.try_inverse()
            })
            .collect();
        // W blocks of a point, merged by offset: (offset, width, W (width x 3)).
        let mut wblocks: Vec<(usize, usize, SMatrix<f64, MAXK, 3>)> = Vec::new();
        for (jpt, obs) in obs_of_point.iter().enumerate() {
            let Some(vi) = vinv[jpt] else { continue };
            wblocks.clear();
            for &k in obs {
                let (jk, o) = (&jac[k], &p.observations[k]);
                if !jk.valid {
                    continue;
                }
                for (off, w, jblk) in camera_blocks(jk, o, p, &layout) {
                    let Some(off) = off else { continue };
                    let wm: SMatrix<f64, MAXK, 3> = jblk.tr_mul(&jk.point);
                    match wblocks.iter_mut().find(|x| x.0 == off) {
                        Some(x) => x.2 += wm,
                        None => wblocks.push((off, w, wm)),
                    }
                }
            }
            let vg = vi * gp[jpt];
            for (oa, wa, wma) in &wblocks {
                let wv = wma * vi; // MAXK x 3
                                   // The reduced right-hand side is -(g_c - W V^-1 g_p).
                let t = wma * vg;
                for a in 0..*wa {
                    rhs[(oa + a, 0)] += t[a];
                }
                for (ob, wb, wmb) in wblocks.iter().filter(|b| b.0 <= *oa) {
                    let prod: SMatrix<f64, MAXK, MAXK> = wv * wmb.transpose();
                    add_block(&mut s, *oa, *ob, *wa, *wb, &prod, -1.0);
                }
            }
        }
        let dc = if n > 0 {
            match Llt::new(s.as_ref(), Side::Lower) {
                Ok(llt) => {
                    let mut x = rhs.clone();
                    llt.solve_in_place(x.as_mut());
                    (0..n).map(|i| x[(i, 0)]).collect::<Vec<f64>>()
                }
                Err(_) => {
                    lambda *= nu;
                    nu *= 2.0;
                    recompute = false;
                    continue;
                }
            }
        } else {
            vec![]
        };
        // Back-substitution for the points: dp_j = (V_j + lambda D_j)^-1 (-g_j - W_j^T dc).
        let dp: Vec<Vector3<f64>> = obs_of_point
            .par_iter()
            .enumerate()
            .map(|(jpt, obs)| {
                let Some(vi) = vinv[jpt] else {
                    return Vector3::zeros();
                };
                let mut t = -gp[jpt];
                for &k in obs {
                    let (jk, o) = (&jac[k], &p.observations[k]);
                    if !jk.valid {
                        continue;
                    }
                    for (off, w, jblk) in camera_blocks(jk, o, p, &layout) {
                        let Some(off) = off else { continue };
                        let mut d = SVector::<f64, MAXK>::zeros();
                        for a in 0..w {
                            d[a] = dc[off + a];
                        }
                        // W^T dc of this block: J_point^T (J_cam d).
                        t -= jk.point.transpose() * (jblk * d);
                    }
                }
                vi * t
            })
            .collect();
        // Predicted decrease of the damped quadratic model: 1/2 d^T (lambda D d - g).
        let mut pred = 0.0;
        for i in 0..n {
            pred += 0.5 * dc[i] * (lambda * diag_u[i] * dc[i] - gc[i]);
        }
        for (jpt, d) in dp.iter().enumerate() {
            for k in 0..3 {
                pred +=
                    0.5 * d[k] * (lambda * v[jpt][(k, k)].clamp(1e-6, 1e32) * d[k] - gp[jpt][k]);
            }
        }
        // Candidate parameters.
        let old_poses = p.poses.clone();
        let old_cams = p.cameras.clone();
        let old_points = p.points.clone();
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
            p.poses = old_poses;
            p.cameras = old_cams;
            p.points = old_points;
            lambda *= nu;
            nu *= 2.0;
            recompute = false;
            if lambda > 1e16 {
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
    }
}
