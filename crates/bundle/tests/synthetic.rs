//! Bundle adjustment on synthetic scenes with known truth.

use nalgebra::Vector3;
use parallax_bundle::{
    intrinsics_covariance, solve, BundleOptions, BundleProblem, BundleSummary, LinearSolver, Loss,
    Observation,
};
use parallax_geometry::{exp_so3, Camera, CameraModel, Rigid3};
use parallax_synthetic as synth;

fn problem(seed: u64, noise_px: f64, loss: Loss) -> (BundleProblem, synth::MultiViewScene) {
    sized_problem(seed, noise_px, loss, 8, 400, 70.0, usize::MAX)
}

/// `views` cameras on an arc of `arc_deg`, `points` points, each seen by the views
/// within `band` of its own (cyclically), so the reduced camera system is banded.
fn sized_problem(
    seed: u64,
    noise_px: f64,
    loss: Loss,
    views: usize,
    points: usize,
    arc_deg: f64,
    band: usize,
) -> (BundleProblem, synth::MultiViewScene) {
    let mut rng = synth::rng(seed);
    let s = synth::multi_view(&mut rng, views, points, noise_px, arc_deg);
    let cam = Camera::new(
        CameraModel::SimpleRadial,
        640,
        480,
        &[554.0, 320.0, 240.0, 0.0],
    )
    .unwrap();
    let mut observations = Vec::new();
    for (j, obs) in s.observations.iter().enumerate() {
        for (i, px) in obs.iter().enumerate() {
            let d = (i + views - j % views) % views;
            if d.min(views - d) > band {
                continue;
            }
            observations.push(Observation {
                image: i,
                point: j,
                pixel: *px,
                weight: 1.0,
                shape: nalgebra::Matrix2::identity(),
            });
        }
    }
    // Perturb everything but the first pose (the gauge).
    let poses: Vec<Rigid3> = s
        .cam_from_world
        .iter()
        .enumerate()
        .map(|(i, p)| {
            if i == 0 {
                return *p;
            }
            let dr = exp_so3(&(synth::random_unit_vector(&mut rng) * 0.01));
            Rigid3::from_rt(
                &(dr * p.rotation_matrix()),
                &(p.translation + synth::random_unit_vector(&mut rng) * 0.05),
            )
        })
        .collect();
    let points = s
        .points
        .iter()
        .map(|x| x + synth::random_unit_vector(&mut rng) * 0.05)
        .collect();
    let mut fixed = vec![false; views];
    fixed[0] = true;
    let mut cam0 = cam.clone();
    cam0.params_mut()[0] = 570.0; // focal off by 3 %
    (
        BundleProblem {
            cameras: vec![cam0],
            camera_free: vec![vec![true, false, false, true]],
            poses,
            image_camera: vec![0; views],
            fixed_poses: fixed,
            points,
            fixed_points: Vec::new(),
            observations,
            loss,
            camera_priors: vec![],
        },
        s,
    )
}

/// Thread pools of 1 and 2 threads, for results that must not depend on the count.
fn one_and_two_threads() -> Vec<rayon::ThreadPool> {
    [1, 2]
        .iter()
        .map(|&t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
        })
        .collect()
}

#[test]
fn converges_to_the_noise_level_and_recovers_intrinsics() {
    let (mut p, s) = problem(1, 0.5, Loss::Trivial);
    let before = p.cost().0;
    let sum = solve(&mut p, &BundleOptions::default());
    assert!(sum.final_cost < 0.05 * before, "{sum:?}");
    // RMSE near the noise (0.5 px per coordinate -> ~0.7 px per observation).
    assert!(
        sum.final_rmse_px > 0.55 && sum.final_rmse_px < 0.75,
        "{}",
        sum.final_rmse_px
    );
    // The focal length the noise allows: the same adjustment started from the truth.
    let (mut oracle, _) = problem(1, 0.5, Loss::Trivial);
    oracle.poses = s.cam_from_world.clone();
    oracle.points = s.points.clone();
    oracle.cameras[0].params_mut()[0] = 554.0;
    let so = solve(
        &mut oracle,
        &BundleOptions {
            function_tolerance: 1e-12,
            ..Default::default()
        },
    );
    let (f, fo) = (p.cameras[0].params()[0], oracle.cameras[0].params()[0]);
    assert!(
        (f - fo).abs() < 0.05 * (fo - 554.0).abs().max(1.0),
        "focal {f} vs {fo} from the truth"
    );
    assert!(
        (sum.final_cost - so.final_cost).abs() < 1e-4 * so.final_cost,
        "{} vs {}",
        sum.final_cost,
        so.final_cost
    );
    assert!((f - 554.0).abs() < 0.02 * 554.0, "focal {f}");
    assert!(p.cameras[0].params()[3].abs() < 0.01);
    // Camera centres after a similarity alignment (the scale is a free gauge).
    let c_est: Vec<Vector3<f64>> = p.poses.iter().map(|q| q.center()).collect();
    let c_true: Vec<Vector3<f64>> = s.cam_from_world.iter().map(|q| q.center()).collect();
    let sim = parallax_solvers::umeyama(&c_est, &c_true, true).unwrap();
    for (a, b) in c_est.iter().zip(&c_true) {
        assert!(
            (sim.transform_point(a) - b).norm() < 0.02,
            "{}",
            (sim.transform_point(a) - b).norm()
        );
    }
}

#[test]
fn robust_loss_resists_outliers_and_results_do_not_depend_on_threads() {
    let (mut p, _) = problem(2, 0.5, Loss::Huber(1.0));
    // 2 % gross outliers.
    for (k, o) in p.observations.iter_mut().enumerate() {
        if k % 50 == 7 {
            o.pixel.x += 40.0;
        }
    }
    let mut q = p.clone();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let a = one.install(|| solve(&mut p, &BundleOptions::default()));
    let b = two.install(|| solve(&mut q, &BundleOptions::default()));
    assert_eq!(a.final_cost, b.final_cost);
    assert_eq!(p.points, q.points);
    assert!(
        (p.cameras[0].params()[0] - 554.0).abs() < 3.0,
        "focal {}",
        p.cameras[0].params()[0]
    );
}

#[test]
fn dense_sparse_and_iterative_solvers_agree_at_any_thread_count() {
    // 24 views, each point seen by the 7 around its own: a banded reduced system
    // large enough for the chunked parallel assembly.
    let (p0, truth) = sized_problem(3, 0.5, Loss::Huber(2.0), 24, 3000, 300.0, 3);
    let pools = one_and_two_threads();
    let mut results = Vec::new();
    for solver in [
        LinearSolver::DenseCholesky,
        LinearSolver::SparseCholesky,
        LinearSolver::ConjugateGradients,
    ] {
        let opt = BundleOptions {
            linear_solver: solver,
            cg_tolerance: 1e-10,
            ..Default::default()
        };
        let runs: Vec<(BundleProblem, BundleSummary)> = pools
            .iter()
            .map(|pool| {
                let mut p = p0.clone();
                let sum = pool.install(|| solve(&mut p, &opt));
                (p, sum)
            })
            .collect();
        // Bit-identical at 1 and 2 threads.
        assert_eq!(runs[0].1.final_cost, runs[1].1.final_cost, "{solver:?}");
        assert_eq!(runs[0].0.points, runs[1].0.points, "{solver:?}");
        assert_eq!(runs[0].1.linear_solver, solver.name());
        results.push(runs.into_iter().next().unwrap());
    }
    let (dense, dense_sum) = &results[0];
    assert!(
        dense_sum.final_rmse_px < 0.8,
        "RMSE {} px",
        dense_sum.final_rmse_px
    );
    for (p, sum) in &results[1..] {
        let rel = (sum.final_cost - dense_sum.final_cost).abs() / dense_sum.final_cost;
        assert!(
            rel < 1e-6,
            "{}: cost {} vs {}",
            sum.linear_solver,
            sum.final_cost,
            dense_sum.final_cost
        );
        let dc = p
            .poses
            .iter()
            .zip(&dense.poses)
            .map(|(a, b)| (a.center() - b.center()).norm())
            .fold(0.0, f64::max);
        assert!(dc < 1e-4, "{}: centres differ by {dc}", sum.linear_solver);
    }
    // And the adjustment found the truth (up to the similarity gauge).
    let c_est: Vec<Vector3<f64>> = dense.poses.iter().map(|q| q.center()).collect();
    let c_true: Vec<Vector3<f64>> = truth.cam_from_world.iter().map(|q| q.center()).collect();
    let sim = parallax_solvers::umeyama(&c_est, &c_true, true).unwrap();
    let worst = c_est
        .iter()
        .zip(&c_true)
        .map(|(a, b)| (sim.transform_point(a) - b).norm())
        .fold(0.0, f64::max);
    assert!(worst < 0.02, "centre error {worst}");
}

/// The dense assembly by block columns (a reduced matrix beyond the caches, long
/// tracks: 48 views, each point in 15) against the block-sparse one by points:
/// the same solution, the dense one bit for bit at 1 and 2 threads. With blocks
/// wider than a pose too: OPENCV's eight intrinsics and FULL_OPENCV's twelve, which
/// span two of the dense storage's tiles.
#[test]
fn dense_assembly_by_columns_agrees_with_sparse_for_every_block_width() {
    let (base, _) = sized_problem(5, 0.5, Loss::Trivial, 48, 1500, 300.0, 7);
    let pools = one_and_two_threads();
    for (model, k) in [
        (CameraModel::SimpleRadial, 4),
        (CameraModel::OpenCv, 8),
        (CameraModel::FullOpenCv, 12),
    ] {
        let mut p0 = base.clone();
        if model != CameraModel::SimpleRadial {
            let mut params = vec![0.0; k];
            params[..4].copy_from_slice(&[570.0, 565.0, 322.0, 238.0]);
            p0.cameras = vec![Camera::new(model, 640, 480, &params).unwrap()];
            p0.camera_free = vec![vec![true; k]];
        }
        let run = |solver, pool: &rayon::ThreadPool| {
            let mut p = p0.clone();
            let opt = BundleOptions {
                linear_solver: solver,
                ..Default::default()
            };
            let sum = pool.install(|| solve(&mut p, &opt));
            (p, sum)
        };
        let (dense, dense_sum) = run(LinearSolver::DenseCholesky, &pools[0]);
        let (dense2, dense2_sum) = run(LinearSolver::DenseCholesky, &pools[1]);
        let (sparse, sparse_sum) = run(LinearSolver::SparseCholesky, &pools[1]);
        assert_eq!(dense_sum.final_cost, dense2_sum.final_cost, "{model:?}");
        assert_eq!(dense.points, dense2.points, "{model:?}");
        assert!(dense_sum.final_rmse_px < 0.8, "{model:?} {dense_sum:?}");
        let rel = (sparse_sum.final_cost - dense_sum.final_cost).abs() / dense_sum.final_cost;
        assert!(rel < 1e-6, "{model:?}: {sparse_sum:?} vs {dense_sum:?}");
        let focal = |p: &BundleProblem| p.cameras[0].params()[0];
        assert!(
            (focal(&dense) - focal(&sparse)).abs() < 1e-3 && (focal(&dense) - 554.0).abs() < 2.0,
            "{model:?}: focal {} vs {}",
            focal(&dense),
            focal(&sparse)
        );
    }
}

#[test]
fn loss_parsing() {
    assert_eq!(Loss::parse("huber:1.5"), Ok(Loss::Huber(1.5)));
    assert_eq!(Loss::parse("cauchy:2"), Ok(Loss::Cauchy(2.0)));
    assert_eq!(Loss::parse("trivial"), Ok(Loss::Trivial));
    assert!(Loss::parse("huber:-1").is_err());
    assert!(Loss::parse("tukey:1").is_err());
    assert!(Loss::parse("huber:x").is_err());
}

/// Observations with anisotropic noise shapes: the adjustment minimises the
/// whitened cost (its gradient vanishes at the solution, which the isotropic
/// solution does not do for that cost).
#[test]
fn anisotropic_shapes_are_minimised() {
    let shape = |k: usize| {
        let a = 1.0 + 2.0 * (k as f64 * 0.618_034).fract();
        let t = std::f64::consts::PI * (k as f64 * 0.414_214).fract();
        let v = nalgebra::Vector2::new(t.cos(), t.sin());
        let p = v * v.transpose();
        p * a + (nalgebra::Matrix2::identity() - p) / a
    };
    let (mut whitened, _) = problem(3, 0.5, Loss::Trivial);
    for (k, o) in whitened.observations.iter_mut().enumerate() {
        o.shape = shape(k);
    }
    let (mut isotropic, _) = problem(3, 0.5, Loss::Trivial);
    let opt = BundleOptions {
        function_tolerance: 1e-14,
        ..Default::default()
    };
    solve(&mut whitened, &opt);
    solve(&mut isotropic, &opt);
    // The isotropic solution under the whitened cost.
    let mut iso_under_shapes = isotropic.clone();
    iso_under_shapes.observations = whitened.observations.clone();
    let (c_w, c_i) = (whitened.cost().0, iso_under_shapes.cost().0);
    assert!(
        c_w < c_i,
        "whitened cost {c_w} at its solution, {c_i} at the isotropic one"
    );
    // Central differences of the whitened cost along the first points' coordinates.
    let grad = |p: &BundleProblem, j: usize, axis: usize| {
        let h = 1e-5;
        let (mut a, mut b) = (p.clone(), p.clone());
        a.points[j][axis] += h;
        b.points[j][axis] -= h;
        (a.cost().0 - b.cost().0) / (2.0 * h)
    };
    let (mut g_w, mut g_i) = (0.0f64, 0.0f64);
    for j in 0..20 {
        for axis in 0..3 {
            g_w = g_w.max(grad(&whitened, j, axis).abs());
            g_i = g_i.max(grad(&iso_under_shapes, j, axis).abs());
        }
    }
    assert!(g_w < 0.02 * g_i, "gradient {g_w} at the solution vs {g_i}");
}

/// FULL_OPENCV's twelve intrinsics, all free (the widest parameter block): a lens
/// with OpenCV's five-term distortion of its chessboard photos, seen by 6 views
/// whose points fill the image, is fitted from a pinhole start to the optimum that
/// the same adjustment reaches from the truth; OPENCV, without k3, fits worse.
#[test]
fn full_opencv_intrinsics_are_refined_with_every_term() {
    let truth = Camera::new(
        CameraModel::FullOpenCv,
        640,
        480,
        &[
            536.0, 536.0, 342.3, 235.6, -0.266, -0.0386, 0.0018, -0.0003, 0.238, 0.0, 0.0, 0.0,
        ],
    )
    .unwrap();
    let mut rng = synth::rng(11);
    let poses: Vec<Rigid3> = (0..6)
        .map(|i| {
            let c = Vector3::new(-1.5 + 0.6 * i as f64, synth::gaussian(&mut rng) * 0.2, -8.0);
            let r = exp_so3(&(synth::random_unit_vector(&mut rng) * 0.05));
            Rigid3::from_rt(&r, &(-(r * c)))
        })
        .collect();
    let (mut points, mut observations) = (Vec::new(), Vec::new());
    while points.len() < 600 {
        // A ray through a random pixel of the first view, 7 to 11 units deep.
        let px = nalgebra::Vector2::new(
            rand::Rng::random_range(&mut rng, 0.0..640.0),
            rand::Rng::random_range(&mut rng, 0.0..480.0),
        );
        let n = truth.unproject(&px).unwrap();
        let depth = rand::Rng::random_range(&mut rng, 7.0..11.0);
        let x = poses[0]
            .inverse()
            .transform_point(&(Vector3::new(n.x, n.y, 1.0) * depth));
        let seen: Vec<(usize, nalgebra::Vector2<f64>)> = (poses.iter().enumerate())
            .filter_map(|(i, p)| {
                let q = truth.project(&p.transform_point(&x))?;
                let inside = (0.0..640.0).contains(&q.x) && (0.0..480.0).contains(&q.y);
                inside.then_some((i, q))
            })
            .collect();
        if seen.len() < 3 {
            continue;
        }
        for (i, q) in seen {
            let noise =
                nalgebra::Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng));
            observations.push(Observation {
                image: i,
                point: points.len(),
                pixel: q + noise * 0.3,
                weight: 1.0,
                shape: nalgebra::Matrix2::identity(),
            });
        }
        points.push(x + synth::random_unit_vector(&mut rng) * 0.03);
    }
    let mut start = truth.clone();
    start.params_mut()[4..].iter_mut().for_each(|k| *k = 0.0);
    start.params_mut()[0] = 550.0;
    start.params_mut()[1] = 550.0;
    let mut fixed = vec![false; 6];
    fixed[0] = true;
    let mut p = BundleProblem {
        cameras: vec![start.clone()],
        camera_free: vec![vec![true; 12]],
        poses: (poses.iter().enumerate())
            .map(|(i, q)| {
                if i == 0 {
                    return *q;
                }
                let dr = exp_so3(&(synth::random_unit_vector(&mut rng) * 0.005));
                Rigid3::from_rt(&(dr * q.rotation_matrix()), &q.translation)
            })
            .collect(),
        image_camera: vec![0; 6],
        fixed_poses: fixed,
        points,
        fixed_points: Vec::new(),
        observations,
        loss: Loss::Trivial,
        camera_priors: vec![],
    };
    // The optimum the noise allows: the same adjustment started from the truth.
    let mut oracle = p.clone();
    oracle.cameras = vec![truth.clone()];
    oracle.poses = poses.clone();
    let opt = BundleOptions {
        max_iterations: 200,
        function_tolerance: 1e-12,
        ..Default::default()
    };
    // OPENCV, which lacks k3, on the same data.
    let mut opencv = p.clone();
    let q = start.params();
    opencv.cameras = vec![Camera::new(CameraModel::OpenCv, 640, 480, &q[..8]).unwrap()];
    opencv.camera_free = vec![vec![true; 8]];
    let sum = solve(&mut p, &opt);
    solve(&mut oracle, &opt);
    let sum8 = solve(&mut opencv, &opt);
    // 0.3 px noise per coordinate.
    assert!(sum.final_rmse_px < 0.45, "{sum:?}");
    assert!(
        sum8.final_rmse_px > 1.1 * sum.final_rmse_px,
        "OPENCV {sum8:?}"
    );
    // The worst and the RMS distance between two cameras' pixels for the rays of the
    // truth's pixels, over the image less a 5 % margin.
    let gap = |a: &Camera, b: &Camera| {
        let (mut worst, mut sum) = (0.0f64, 0.0);
        for i in 0..=16 {
            for j in 0..=12 {
                let px = nalgebra::Vector2::new(
                    32.0 + 576.0 * i as f64 / 16.0,
                    24.0 + 432.0 * j as f64 / 12.0,
                );
                let n = truth.unproject(&px).unwrap();
                let d = (a.image_from_normalized(&n) - b.image_from_normalized(&n)).norm();
                worst = worst.max(d);
                sum += d * d;
            }
        }
        (worst, (sum / (17.0 * 13.0)).sqrt())
    };
    let (est, best) = (&p.cameras[0], &oracle.cameras[0]);
    let (before, after, allowed) = (gap(&start, &truth), gap(est, best), gap(best, &truth));
    eprintln!(
        "{sum:?}\nOPENCV: {} px\nmapping gap (worst, RMS) {before:.2?} -> {after:.4?} px from the optimum, which is {allowed:.3?} px from the truth (poses not aligned): {est:?}",
        sum8.final_rmse_px
    );
    assert!(before.0 > 20.0, "{before:?}");
    assert!(after.0 < 0.05, "{after:?}");
}

/// The Gauss–Newton covariance of the intrinsics matches their spread over noise
/// draws, whichever pose holds the gauge, whichever linear solver, and with a pose
/// that nothing fixes, and is `None` where none is free.
#[test]
fn intrinsics_covariance_matches_the_spread_and_ignores_the_gauge() {
    const DRAWS: u64 = 24;
    let noise = 0.5;
    let (mut sq, mut formal) = ([0.0; 2], [0.0; 2]);
    for k in 0..DRAWS {
        let (mut p, _) = problem(100 + k, noise, Loss::Trivial);
        solve(
            &mut p,
            &BundleOptions {
                function_tolerance: 1e-12,
                ..Default::default()
            },
        );
        let cov = intrinsics_covariance(&p, LinearSolver::Auto)[0]
            .clone()
            .unwrap();
        assert_eq!(cov.shape(), (2, 2));
        let params = p.cameras[0].params();
        if k == 0 {
            // Every linear solver gives the same covariance.
            for solver in [
                LinearSolver::DenseCholesky,
                LinearSolver::SparseCholesky,
                LinearSolver::ConjugateGradients,
            ] {
                let c = intrinsics_covariance(&p, solver)[0].clone().unwrap();
                assert!(
                    (&c - &cov).norm() < 1e-6 * cov.norm(),
                    "{solver:?}: {cov} vs {c}"
                );
            }
            // A pose that no point fixes leaves the system singular beyond the gauge:
            // damped, it leaves the intrinsics' covariance as it was.
            let mut loose = p.clone();
            loose.poses.push(loose.poses[1]);
            loose.image_camera.push(0);
            loose.fixed_poses.push(false);
            let c = intrinsics_covariance(&loose, LinearSolver::Auto)[0]
                .clone()
                .unwrap();
            assert!((&c - &cov).norm() < 1e-3 * cov.norm(), "{cov} vs {c}");
        }
        // A pose held as another gauge: the same covariance.
        let mut other = p.clone();
        other.fixed_poses = (0..other.poses.len()).map(|i| i == 5).collect();
        let cov5 = intrinsics_covariance(&other, LinearSolver::Auto)[0]
            .clone()
            .unwrap();
        assert!((&cov5 - &cov).norm() < 1e-6 * cov.norm(), "{cov} vs {cov5}");
        for (a, truth) in [(0, 554.0), (1, 0.0)] {
            sq[a] += (params[[0, 3][a]] - truth).powi(2) / DRAWS as f64;
            formal[a] += (noise * noise * cov[(a, a)]).sqrt() / DRAWS as f64;
        }
    }
    for a in 0..2 {
        let spread = sq[a].sqrt();
        eprintln!(
            "parameter {a}: spread {spread:.3e}, formal {:.3e}",
            formal[a]
        );
        assert!(
            spread > 0.65 * formal[a] && spread < 1.5 * formal[a],
            "parameter {a}: spread {spread} vs formal {}",
            formal[a]
        );
    }
    let (mut held, _) = problem(1, noise, Loss::Trivial);
    held.camera_free = vec![vec![false; 4]];
    assert_eq!(intrinsics_covariance(&held, LinearSolver::Auto), vec![None]);
}

/// Each observation's influence on the intrinsics predicts how far a pattern of
/// errors moves them once everything is adjusted again: a smooth field added to one
/// image's observations, under unequal weights, anisotropic shapes, a robust loss
/// and a prior, whichever pose holds the gauge. Exact to first order where the
/// residuals vanish; with 0.3 px noise the Gauss–Newton influence leaves out the
/// residuals' curvature, a few percent of the response here.
#[test]
fn intrinsics_influence_predicts_the_response_to_a_systematic_error() {
    for (noise, loss, scale, tolerance) in [
        (0.0, Loss::Trivial, 0.1, 0.01),
        (0.3, Loss::Cauchy(2.0), 1.0, 0.08),
    ] {
        let (mut p, _) = problem(7, noise, loss);
        for (k, o) in p.observations.iter_mut().enumerate() {
            o.weight = 0.5 + (k % 5) as f64 * 0.25;
            let a = 0.3 * ((k % 7) as f64 - 3.0) / 3.0;
            let shape = nalgebra::Matrix2::new(1.0 + a, 0.2 * a, 0.2 * a, 1.0 - 0.5 * a);
            o.shape = shape / shape.determinant().sqrt();
        }
        p.camera_priors.push(parallax_bundle::ParameterPrior {
            camera: 0,
            parameter: 1,
            mean: 320.0,
            sigma: 3.0,
            loss: Loss::Trivial,
        });
        p.camera_free = vec![vec![true; 4]];
        let tight = BundleOptions {
            function_tolerance: 1e-15,
            gradient_tolerance: 1e-14,
            parameter_tolerance: 1e-14,
            max_iterations: 100,
            ..Default::default()
        };
        solve(&mut p, &tight);
        // A field on image 3: a shift, a zoom and a keystone, up to 0.2 px (times
        // `scale`).
        let field: Vec<nalgebra::Vector2<f64>> = (p.observations.iter())
            .map(|o| {
                let (u, v) = ((o.pixel.x - 320.0) / 400.0, (o.pixel.y - 240.0) / 400.0);
                let b = nalgebra::Vector2::new(
                    0.05 + 0.25 * u + 0.2 * u * u,
                    -0.03 + 0.25 * v + 0.2 * u * v,
                );
                if o.image == 3 {
                    scale * b
                } else {
                    nalgebra::Vector2::zeros()
                }
            })
            .collect();
        let response = |g: &[nalgebra::Vector2<f64>]| {
            assert_eq!(g.len(), field.len());
            vec![g.iter().zip(&field).map(|(g, b)| g.dot(b)).sum::<f64>()]
        };
        let sensitivity = |p: &BundleProblem| {
            parallax_bundle::intrinsics_sensitivity(p, LinearSolver::Auto, &response)[0]
                .clone()
                .unwrap()
        };
        let sens = sensitivity(&p);
        assert_eq!(sens.influence.len(), 4);
        let cov = intrinsics_covariance(&p, LinearSolver::Auto)[0]
            .clone()
            .unwrap();
        assert!((&cov - &sens.covariance).norm() < 1e-12 * cov.norm());
        // Another pose holding the gauge.
        let mut other = p.clone();
        other.fixed_poses = (0..other.poses.len()).map(|i| i == 5).collect();
        let sens5 = sensitivity(&other);
        let predicted: Vec<f64> = sens.influence.iter().map(|r| r[0]).collect();
        let predicted5: Vec<f64> = sens5.influence.iter().map(|r| r[0]).collect();
        let mut moved = p.clone();
        for (o, b) in moved.observations.iter_mut().zip(&field) {
            o.pixel += b;
        }
        solve(&mut moved, &tight);
        for a in 0..4 {
            let actual = moved.cameras[0].params()[a] - p.cameras[0].params()[a];
            eprintln!(
                "noise {noise}, parameter {a}: moved {actual:.6e}, predicted {:.6e}",
                predicted[a]
            );
            assert!(
                (actual - predicted[a]).abs() < tolerance * actual.abs(),
                "noise {noise}, parameter {a}: moved {actual}, predicted {}",
                predicted[a]
            );
            assert!(
                (predicted5[a] - predicted[a]).abs() < 1e-6 * predicted[a].abs(),
                "gauge: {} vs {}",
                predicted5[a],
                predicted[a]
            );
        }
    }
}

/// Held points (`fixed_points`, as a local adjustment holds its long tracks) do not
/// move and do not need a held pose: at their true positions they fix the gauge,
/// scale included, and the poses, the other points and the focal come back to the
/// truth from a perturbed start.
#[test]
fn held_points_stay_and_fix_the_gauge() {
    let (mut p, s) = problem(11, 0.0, Loss::Trivial);
    let held: Vec<bool> = (0..p.points.len()).map(|j| j % 3 == 0).collect();
    for (j, x) in p.points.iter_mut().enumerate() {
        if held[j] {
            *x = s.points[j];
        }
    }
    p.fixed_poses = vec![false; p.poses.len()];
    p.fixed_points = held.clone();
    let start = p.points.clone();
    let sum = solve(
        &mut p,
        &BundleOptions {
            function_tolerance: 1e-14,
            max_iterations: 100,
            ..Default::default()
        },
    );
    for (j, x) in p.points.iter().enumerate() {
        if held[j] {
            assert_eq!(*x, start[j], "held point {j} moved");
        } else {
            assert!(
                (x - s.points[j]).norm() < 1e-6,
                "point {j}: {x} vs {}",
                s.points[j]
            );
        }
    }
    for (i, (q, t)) in p.poses.iter().zip(&s.cam_from_world).enumerate() {
        assert!((q.center() - t.center()).norm() < 1e-6, "pose {i}: {sum:?}");
    }
    assert!((p.cameras[0].params()[0] - 554.0).abs() < 1e-5, "{sum:?}");
    assert!(sum.final_rmse_px < 1e-6, "{sum:?}");
    // Not held, the same points move from the same start.
    let (mut free, _) = problem(11, 0.0, Loss::Trivial);
    for (j, x) in free.points.iter_mut().enumerate() {
        if held[j] {
            *x = s.points[j];
        }
    }
    let before: Vec<_> = free.points.clone();
    solve(&mut free, &BundleOptions::default());
    let moved = (0..free.points.len())
        .filter(|&j| held[j] && (free.points[j] - before[j]).norm() > 1e-4)
        .count();
    assert!(moved > held.iter().filter(|h| **h).count() / 2, "{moved}");
}
