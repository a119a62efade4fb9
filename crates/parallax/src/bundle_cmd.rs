//! `parallax bundle-adjust --bal PROBLEM.txt`: solves a Bundle Adjustment in the
//! Large problem, the standard way to compare bundle adjusters.

use anyhow::{Context, Result};
use clap::Args;
use nalgebra::{Matrix3, Vector2, Vector3};
use parallax_bundle::{solve, BundleOptions, BundleProblem, LinearSolver, Loss, Observation};
use parallax_geometry::{exp_so3, Camera, CameraModel, Rigid3};
use serde_json::json;
use std::path::PathBuf;

#[derive(Args)]
pub struct BundleArgs {
    #[arg(long)]
    pub bal: PathBuf,
    /// Robust loss: trivial (default), huber:SCALE or cauchy:SCALE (pixels).
    #[arg(long, default_value = "trivial", value_parser = Loss::parse)]
    pub loss: Loss,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, default_value_t = 50)]
    pub max_iterations: usize,
    /// Reduced camera system solver: auto (dense Cholesky for small or densely
    /// connected problems, sparse Cholesky up to 60000 camera parameters,
    /// conjugate gradients beyond), dense, sparse or pcg.
    #[arg(long, default_value = "auto", value_parser = LinearSolver::parse)]
    pub linear_solver: LinearSolver,
    #[arg(long)]
    pub json: PathBuf,
}

/// BAL cameras look down -z with y up and project `p = -P.xy / P.z`; a rotation by
/// pi about x turns that into Parallax's convention (looking down +z, y down), which
/// negates the image y coordinate of the observations. The distortion
/// `f (1 + k1 r^2 + k2 r^4)` is COLMAP's RADIAL model with the principal point at 0
/// (held fixed). Costs and RMSE are unchanged by the conversion.
pub fn problem_from_bal(b: &parallax_io::bal::BalProblem, loss: Loss) -> Result<BundleProblem> {
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let mut cameras = Vec::with_capacity(b.cameras.len());
    let mut poses = Vec::with_capacity(b.cameras.len());
    for (i, c) in b.cameras.iter().enumerate() {
        let r = flip * exp_so3(&Vector3::new(c[0], c[1], c[2]));
        let t = flip * Vector3::new(c[3], c[4], c[5]);
        poses.push(Rigid3::from_rt(&r, &t));
        let cam = Camera::new(CameraModel::Radial, 0, 0, &[c[6], 0.0, 0.0, c[7], c[8]])
            .with_context(|| format!("BAL camera {i}: invalid intrinsics"))?;
        cameras.push(cam);
    }
    let n = cameras.len();
    Ok(BundleProblem {
        camera_free: vec![vec![true, false, false, true, true]; n],
        image_camera: (0..n).collect(),
        fixed_poses: vec![false; n],
        cameras,
        poses,
        points: b
            .points
            .iter()
            .map(|p| Vector3::new(p[0], p[1], p[2]))
            .collect(),
        fixed_points: Vec::new(),
        observations: b
            .observations
            .iter()
            .map(|&(c, p, x, y)| Observation {
                image: c,
                point: p,
                pixel: Vector2::new(x, -y),
                weight: 1.0,
                shape: nalgebra::Matrix2::identity(),
            })
            .collect(),
        loss,
        camera_priors: vec![],
    })
}

pub fn run(a: BundleArgs) -> Result<()> {
    let bal = parallax_io::bal::read_bal(&a.bal)?;
    let mut problem = problem_from_bal(&bal, a.loss)?;
    let opt = BundleOptions {
        max_iterations: a.max_iterations,
        linear_solver: a.linear_solver,
        ..Default::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let t0 = std::time::Instant::now();
    let s = pool.install(|| solve(&mut problem, &opt));
    let time_s = t0.elapsed().as_secs_f64();
    let out = json!({
        "problem": a.bal.display().to_string(),
        "num_cameras": bal.cameras.len(),
        "num_points": bal.points.len(),
        "num_observations": bal.observations.len(),
        "initial_cost": s.initial_cost,
        "final_cost": s.final_cost,
        "initial_rmse_px": s.initial_rmse_px,
        "final_rmse_px": s.final_rmse_px,
        "iterations": s.iterations,
        "accepted_steps": s.accepted_steps,
        "termination": s.termination,
        "linear_solver": s.linear_solver,
        "time_s": time_s,
    });
    crate::textio::write_atomic(&a.json, serde_json::to_string_pretty(&out)?.as_bytes())?;
    println!(
        "bundle adjustment: cost {:.6e} -> {:.6e}, RMSE {:.4} -> {:.4} px, {} iterations ({}), {}, {:.2} s",
        s.initial_cost, s.final_cost, s.initial_rmse_px, s.final_rmse_px, s.iterations, s.termination, s.linear_solver, time_s
    );
    Ok(())
}
