//! Robust estimation on synthetic scenes: 1 px Gaussian noise, 50 % uniformly
//! random outliers, 1000+ correspondences, a 4 px threshold. The estimators must
//! recover the inlier set (recall and precision >= 0.95) and reach the accuracy
//! of a least-squares fit on the true inliers (the accuracy the noise allows).

use nalgebra::{Matrix3, Vector2};
use parallax_geometry::{angle_between_deg, Camera, CameraModel};
use parallax_robust::*;
use parallax_solvers as solvers;
use parallax_synthetic as synth;
use rand::Rng;
use synth::{Layout, TwoViewOptions};

fn recall_precision(found: &[bool], truth: &[bool]) -> (f64, f64) {
    let tp = found.iter().zip(truth).filter(|(a, b)| **a && **b).count() as f64;
    let nf = found.iter().filter(|&&a| a).count() as f64;
    let nt = truth.iter().filter(|&&a| a).count() as f64;
    (tp / nt, tp / nf.max(1.0))
}

fn true_inlier_indices(truth: &[bool]) -> Vec<usize> {
    truth
        .iter()
        .enumerate()
        .filter_map(|(i, &b)| b.then_some(i))
        .collect()
}

/// The best a thresholded least-squares fit can do: start from the truth, take
/// the points within the threshold of it (true inliers plus the outliers that fall
/// inside the band), refine, and repeat — the same procedure as RANSAC's final
/// refinement, minus the search.
fn oracle<E: Estimator>(est: &E, truth: &E::Model) -> E::Model {
    let mut m = truth.clone();
    for _ in 0..3 {
        let inl: Vec<usize> = (0..est.num_data())
            .filter(|&i| est.residual_sq(&m, i) < 16.0)
            .collect();
        m = est
            .refine(
                &m,
                &inl,
                &RefineOptions {
                    loss_scale: 2.0,
                    max_iterations: 30,
                },
            )
            .unwrap();
    }
    m
}

/// Sum of squared residuals over the true inliers: the (Gaussian) likelihood
/// that a model reaches on the data it should explain.
fn cost_on_true_inliers<E: Estimator>(est: &E, m: &E::Model, truth: &[bool]) -> f64 {
    true_inlier_indices(truth)
        .iter()
        .map(|&i| est.residual_sq(m, i))
        .sum()
}

fn options(seed: u64) -> RansacOptions {
    RansacOptions {
        threshold: 4.0,
        seed,
        ..Default::default()
    }
}

fn noisy_scene(seed: u64, layout: Layout) -> synth::TwoViewScene {
    let mut rng = synth::rng(seed);
    let cam = Camera::new(
        CameraModel::Pinhole,
        1280,
        960,
        &[1100.0, 1100.0, 640.0, 480.0],
    )
    .unwrap();
    synth::two_view(
        &mut rng,
        &TwoViewOptions {
            num_points: 1200,
            noise_px: 1.0,
            outlier_ratio: 0.5,
            layout,
            baseline: 2.0,
            camera1: cam.clone(),
            camera2: cam,
        },
    )
}

fn translation_angle_deg(a: &nalgebra::Vector3<f64>, b: &nalgebra::Vector3<f64>) -> f64 {
    a.normalize()
        .dot(&b.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn essential_recovers_inliers_and_pose() {
    for seed in 0..5 {
        let s = noisy_scene(100 + seed, Layout::General);
        let x1: Vec<_> =
            s.x1.iter()
                .map(|p| s.camera1.unproject(p).unwrap())
                .collect();
        let x2: Vec<_> =
            s.x2.iter()
                .map(|p| s.camera2.unproject(p).unwrap())
                .collect();
        let est = EssentialEstimator::new(x1, x2, s.camera1.mean_focal(), s.camera2.mean_focal());
        let rep = ransac(&est, &options(seed)).unwrap();
        let (rec, prec) = recall_precision(&rep.inliers, &s.is_inlier);
        assert!(
            rec >= 0.95 && prec >= 0.95,
            "seed {seed}: recall {rec} precision {prec}"
        );
        let r_err = angle_between_deg(
            &rep.model.pose.rotation_matrix(),
            &s.cam2_from_cam1.rotation_matrix(),
        );
        let t_err =
            translation_angle_deg(&rep.model.pose.translation, &s.cam2_from_cam1.translation);
        // Oracle: the same refinement on the true inliers from the true pose.
        let truth = EssentialModel::new(parallax_geometry::Rigid3::from_rt(
            &s.cam2_from_cam1.rotation_matrix(),
            &s.cam2_from_cam1.translation.normalize(),
        ));
        let oracle = oracle(&est, &truth);
        let r_or = angle_between_deg(
            &oracle.pose.rotation_matrix(),
            &s.cam2_from_cam1.rotation_matrix(),
        );
        let t_or = translation_angle_deg(&oracle.pose.translation, &s.cam2_from_cam1.translation);
        let (c, c_or) = (
            cost_on_true_inliers(&est, &rep.model, &s.is_inlier),
            cost_on_true_inliers(&est, &oracle, &s.is_inlier),
        );
        assert!(
            c <= 1.05 * c_or,
            "seed {seed}: cost on true inliers {c} vs oracle {c_or}"
        );
        eprintln!("E seed {seed}: rotation {r_err:.4} deg (oracle {r_or:.4}), translation {t_err:.4} deg (oracle {t_or:.4})");
        assert!(r_err < 0.1 && t_err < 1.0, "seed {seed}: {r_err} {t_err}");
        assert!(
            rep.iterations >= 100 && rep.iterations < 2000,
            "{}",
            rep.iterations
        );
    }
}

fn rel_f_error(f: &Matrix3<f64>, g: &Matrix3<f64>, s: &synth::TwoViewScene) -> f64 {
    // Symmetric epipolar distance of the noise-free inlier projections under f vs. g's truth.
    let _ = g;
    let idx = true_inlier_indices(&s.is_inlier);
    let mut sum = 0.0;
    for &i in &idx {
        let p1 = s.camera1.project(&s.points[i]).unwrap();
        let p2 = s
            .camera2
            .project(&s.cam2_from_cam1.transform_point(&s.points[i]))
            .unwrap();
        sum += solvers::sampson_error_sq(f, &p1, &p2).sqrt();
    }
    sum / idx.len() as f64
}

#[test]
fn fundamental_recovers_inliers_and_geometry() {
    for seed in 0..5 {
        let s = noisy_scene(200 + seed, Layout::General);
        let est = FundamentalEstimator::new(s.x1.clone(), s.x2.clone());
        let rep = ransac(&est, &options(seed)).unwrap();
        let (rec, prec) = recall_precision(&rep.inliers, &s.is_inlier);
        assert!(
            rec >= 0.95 && prec >= 0.95,
            "seed {seed}: recall {rec} precision {prec}"
        );
        let k = s.camera1.calibration_matrix().try_inverse().unwrap();
        let f_true = k.transpose() * solvers::essential_from_pose(&s.cam2_from_cam1) * k;
        let err = rel_f_error(&rep.model, &f_true, &s);
        let oracle = oracle(&est, &f_true);
        let err_or = rel_f_error(&oracle, &f_true, &s);
        let (c, c_or) = (
            cost_on_true_inliers(&est, &rep.model, &s.is_inlier),
            cost_on_true_inliers(&est, &oracle, &s.is_inlier),
        );
        assert!(
            c <= 1.05 * c_or,
            "seed {seed}: cost on true inliers {c} vs oracle {c_or}"
        );
        // Mean epipolar distance of the noise-free points.
        eprintln!("F seed {seed}: {err:.3} px (oracle {err_or:.3} px)");
        assert!(err < 0.5, "seed {seed}: {err} px");
    }
}

#[test]
fn homography_recovers_inliers_and_geometry() {
    for seed in 0..5 {
        let s = noisy_scene(300 + seed, Layout::Planar);
        let est = HomographyEstimator::new(s.x1.clone(), s.x2.clone());
        let rep = ransac(&est, &options(seed)).unwrap();
        let (rec, prec) = recall_precision(&rep.inliers, &s.is_inlier);
        assert!(
            rec >= 0.95 && prec >= 0.95,
            "seed {seed}: recall {rec} precision {prec}"
        );
        let transfer = |h: &Matrix3<f64>| {
            let idx = true_inlier_indices(&s.is_inlier);
            idx.iter()
                .map(|&i| {
                    let p1 = s.camera1.project(&s.points[i]).unwrap();
                    let p2 = s
                        .camera2
                        .project(&s.cam2_from_cam1.transform_point(&s.points[i]))
                        .unwrap();
                    let q = h * p1.push(1.0);
                    (Vector2::new(q.x / q.z, q.y / q.z) - p2).norm()
                })
                .sum::<f64>()
                / idx.len() as f64
        };
        let (nrm, d) = s.plane.unwrap();
        let k = s.camera1.calibration_matrix();
        let hn =
            s.cam2_from_cam1.rotation_matrix() + s.cam2_from_cam1.translation * nrm.transpose() / d;
        let oracle = oracle(
            &est,
            &HomographyModel::new(k * hn * k.try_inverse().unwrap()).unwrap(),
        );
        let (e, e_or) = (transfer(&rep.model.h), transfer(&oracle.h));
        let (c, c_or) = (
            cost_on_true_inliers(&est, &rep.model, &s.is_inlier),
            cost_on_true_inliers(&est, &oracle, &s.is_inlier),
        );
        assert!(
            c <= 1.05 * c_or,
            "seed {seed}: cost on true inliers {c} vs oracle {c_or}"
        );
        assert!(e <= 1.2 * e_or + 0.02, "seed {seed}: {e} vs {e_or}");
        assert!(e < 0.2, "seed {seed}: {e}");
    }
}

#[test]
fn absolute_pose_recovers_inliers_and_pose() {
    for seed in 0..5 {
        let mut rng = synth::rng(400 + seed);
        let cam = Camera::new(
            CameraModel::SimpleRadial,
            1280,
            960,
            &[1100.0, 640.0, 480.0, -0.05],
        )
        .unwrap();
        let s = synth::absolute_pose(
            &mut rng,
            &synth::AbsolutePoseOptions {
                num_points: 1200,
                noise_px: 1.0,
                outlier_ratio: 0.5,
                layout: Layout::General,
                camera: cam,
            },
        );
        let est = AbsolutePoseEstimator::new(s.points.clone(), s.pixels.clone(), s.camera.clone())
            .unwrap();
        let rep = ransac(&est, &options(seed)).unwrap();
        let (rec, prec) = recall_precision(&rep.inliers, &s.is_inlier);
        assert!(
            rec >= 0.95 && prec >= 0.95,
            "seed {seed}: recall {rec} precision {prec}"
        );
        let oracle = oracle(&est, &s.cam_from_world);
        let err = |p: &parallax_geometry::Rigid3| (p.center() - s.cam_from_world.center()).norm();
        let (c, c_or) = (
            cost_on_true_inliers(&est, &rep.model, &s.is_inlier),
            cost_on_true_inliers(&est, &oracle, &s.is_inlier),
        );
        assert!(
            c <= 1.05 * c_or,
            "seed {seed}: cost on true inliers {c} vs oracle {c_or}"
        );
        assert!(
            err(&rep.model) <= 1.2 * err(&oracle) + 1e-3,
            "seed {seed}: {} vs {}",
            err(&rep.model),
            err(&oracle)
        );
        assert!(
            angle_between_deg(
                &rep.model.rotation_matrix(),
                &s.cam_from_world.rotation_matrix()
            ) < 0.05
        );
    }
}

#[test]
fn a_search_that_cannot_reach_the_useful_inlier_count_stops_early() {
    // 40 correspondences of unrelated points: nothing to find.
    let mut rng = synth::rng(77);
    let x1: Vec<Vector2<f64>> = (0..40)
        .map(|_| Vector2::new(rng.random_range(0.0..1280.0), rng.random_range(0.0..960.0)))
        .collect();
    let x2: Vec<Vector2<f64>> = (0..40)
        .map(|_| Vector2::new(rng.random_range(0.0..1280.0), rng.random_range(0.0..960.0)))
        .collect();
    let est = FundamentalEstimator::new(x1, x2);
    let plain = ransac(&est, &options(1)).unwrap();
    assert_eq!(plain.iterations, 10_000);
    let bounded = ransac(
        &est,
        &RansacOptions {
            min_useful_inliers: 15,
            ..options(1)
        },
    )
    .unwrap();
    // A model with 15 of 40 inliers would have been drawn within
    // log(1e-4) / log(1 - (15/40)^7) iterations.
    let bound = parallax_robust::required_iterations(15.0 / 40.0, 7, 0.9999, 100, 10_000);
    assert_eq!(bounded.iterations, bound);
    assert!(
        bound < 10_000 && bounded.num_inliers < 15,
        "{bound} {}",
        bounded.num_inliers
    );
    // With a real geometry present the bound changes nothing.
    let s = noisy_scene(211, Layout::General);
    let est = FundamentalEstimator::new(s.x1.clone(), s.x2.clone());
    let a = ransac(&est, &options(3)).unwrap();
    let b = ransac(
        &est,
        &RansacOptions {
            min_useful_inliers: 15,
            ..options(3)
        },
    )
    .unwrap();
    assert_eq!(a.inliers, b.inliers);
    assert_eq!(a.iterations, b.iterations);
}

#[test]
fn deterministic_for_a_seed() {
    let s = noisy_scene(500, Layout::General);
    let est = FundamentalEstimator::new(s.x1.clone(), s.x2.clone());
    let a = ransac(&est, &options(7)).unwrap();
    let b = ransac(&est, &options(7)).unwrap();
    assert_eq!(a.model, b.model);
    assert_eq!(a.inliers, b.inliers);
    assert_eq!(a.iterations, b.iterations);
}

#[test]
fn bad_input_gives_errors_not_panics() {
    let s = noisy_scene(600, Layout::General);
    let est = FundamentalEstimator::new(s.x1[..6].to_vec(), s.x2[..6].to_vec());
    assert_eq!(
        ransac(&est, &options(0)).unwrap_err(),
        RansacError::TooFewData { needed: 7, got: 6 }
    );
    let est = FundamentalEstimator::new(s.x1.clone(), s.x2.clone());
    assert!(matches!(
        ransac(
            &est,
            &RansacOptions {
                threshold: -1.0,
                ..Default::default()
            }
        ),
        Err(RansacError::InvalidOptions(_))
    ));
    // All points collinear: every homography sample is degenerate.
    let c = synth::two_view(
        &mut synth::rng(1),
        &TwoViewOptions {
            num_points: 50,
            layout: Layout::Collinear,
            ..Default::default()
        },
    );
    let est = HomographyEstimator::new(c.x1.clone(), c.x2.clone());
    assert!(matches!(
        ransac(&est, &options(0)),
        Err(RansacError::NoModel(_))
    ));
    // NaN coordinates: the solvers reject the samples, no panic.
    let mut x1 = s.x1[..20].to_vec();
    for p in x1.iter_mut() {
        p.x = f64::NAN;
    }
    let est = FundamentalEstimator::new(x1, s.x2[..20].to_vec());
    assert!(ransac(
        &est,
        &RansacOptions {
            max_iterations: 200,
            ..options(0)
        }
    )
    .is_err());
}
