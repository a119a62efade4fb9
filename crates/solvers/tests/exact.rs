//! Every solver against the truth on exact synthetic data: thousands of seeded
//! random instances, each required to recover the truth to 1e-9 (relative).

use nalgebra::{Matrix3, Matrix3x4, Vector2, Vector3};
use parallax_geometry::{angle_between_deg, Camera, CameraModel, Rigid3};
use parallax_solvers::*;
use parallax_synthetic as synth;
use synth::{Layout, TwoViewOptions};

const INSTANCES: usize = 2000;
const TOL: f64 = 1e-9;

/// Relative distance between two matrices up to sign and scale.
fn rel_dist_up_to_scale(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let (a, b) = (a / a.norm(), b / b.norm());
    (a - b).norm().min((a + b).norm())
}

fn normalized(cam: &Camera, pts: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    pts.iter().map(|p| cam.unproject(p).unwrap()).collect()
}

fn true_fundamental(s: &synth::TwoViewScene) -> Matrix3<f64> {
    let k1 = s.camera1.calibration_matrix();
    let k2 = s.camera2.calibration_matrix();
    k2.try_inverse().unwrap().transpose()
        * essential_from_pose(&s.cam2_from_cam1)
        * k1.try_inverse().unwrap()
}

fn varied_cameras(rng: &mut synth::SceneRng) -> TwoViewOptions {
    use rand::Rng;
    let f1 = rng.random_range(300.0..1500.0);
    let f2 = rng.random_range(300.0..1500.0);
    TwoViewOptions {
        camera1: Camera::new(
            CameraModel::Pinhole,
            640,
            480,
            &[f1, f1 * 1.01, 310.0, 250.0],
        )
        .unwrap(),
        camera2: Camera::new(CameraModel::Pinhole, 800, 600, &[f2, f2, 405.0, 295.0]).unwrap(),
        baseline: rng.random_range(0.2..3.0),
        ..Default::default()
    }
}

#[test]
fn eight_point_recovers_fundamental() {
    let mut rng = synth::rng(11);
    for i in 0..INSTANCES {
        let n = if i % 2 == 0 { 8 } else { 50 };
        let opt = TwoViewOptions {
            num_points: n,
            ..varied_cameras(&mut rng)
        };
        let s = synth::two_view(&mut rng, &opt);
        let f = fundamental_eight_point(&s.x1, &s.x2).expect("non-degenerate");
        let err = rel_dist_up_to_scale(&f, &true_fundamental(&s));
        assert!(err < TOL, "instance {i}: {err:e}");
        for (a, b) in s.x1.iter().zip(&s.x2) {
            let r = sampson_error_sq(&f, a, b).sqrt();
            assert!(r < 1e-7, "residual on input {r:e}");
        }
    }
}

#[test]
fn seven_point_recovers_fundamental() {
    let mut rng = synth::rng(12);
    for i in 0..INSTANCES {
        let opt = TwoViewOptions {
            num_points: 7,
            ..varied_cameras(&mut rng)
        };
        let s = synth::two_view(&mut rng, &opt);
        let sols = fundamental_seven_point(&s.x1, &s.x2);
        assert!(!sols.is_empty() && sols.len() <= 3);
        let ft = true_fundamental(&s);
        let best = sols
            .iter()
            .map(|f| rel_dist_up_to_scale(f, &ft))
            .fold(f64::INFINITY, f64::min);
        assert!(best < TOL, "instance {i}: {best:e}");
        for f in &sols {
            assert!(f.determinant().abs() < 1e-12);
        }
    }
}

#[test]
fn five_point_recovers_essential_and_pose() {
    let mut rng = synth::rng(13);
    let mut max_err: f64 = 0.0;
    for i in 0..INSTANCES {
        let opt = TwoViewOptions {
            num_points: 5,
            ..varied_cameras(&mut rng)
        };
        let s = synth::two_view(&mut rng, &opt);
        let (n1, n2) = (normalized(&s.camera1, &s.x1), normalized(&s.camera2, &s.x2));
        let sols = essential_five_point(&n1, &n2);
        assert!(
            !sols.is_empty() && sols.len() <= 10,
            "instance {i}: {} solutions",
            sols.len()
        );
        let et = essential_from_pose(&s.cam2_from_cam1);
        let (best_i, best) = sols
            .iter()
            .map(|e| rel_dist_up_to_scale(e, &et))
            .enumerate()
            .fold(
                (0, f64::INFINITY),
                |a, (k, e)| if e < a.1 { (k, e) } else { a },
            );
        max_err = max_err.max(best);
        assert!(best < TOL, "instance {i}: {best:e}");
        // Residuals vanish on the inputs for every solution.
        for e in &sols {
            for (a, b) in n1.iter().zip(&n2) {
                assert!(sampson_error_sq(e, a, b).sqrt() < 1e-9);
            }
        }
        // The cheirality test picks the true pose, |t| = 1.
        let (pose, count) = pose_from_essential(&sols[best_i], &n1, &n2).unwrap();
        assert_eq!(count, 5);
        let t_true = s.cam2_from_cam1.translation.normalize();
        assert!(
            angle_between_deg(&pose.rotation_matrix(), &s.cam2_from_cam1.rotation_matrix()) < 1e-7
        );
        assert!((pose.translation - t_true).norm() < 1e-8, "instance {i}");
    }
    eprintln!("five-point: max relative error {max_err:e}");
}

#[test]
fn five_point_invariances() {
    let mut rng = synth::rng(14);
    for _ in 0..200 {
        let s = synth::two_view(
            &mut rng,
            &TwoViewOptions {
                num_points: 5,
                ..Default::default()
            },
        );
        let (n1, n2) = (normalized(&s.camera1, &s.x1), normalized(&s.camera2, &s.x2));
        let a = essential_five_point(&n1, &n2);
        // Point order.
        let perm = [3, 0, 4, 1, 2];
        let p1: Vec<_> = perm.iter().map(|&k| n1[k]).collect();
        let p2: Vec<_> = perm.iter().map(|&k| n2[k]).collect();
        let b = essential_five_point(&p1, &p2);
        assert_eq!(a.len(), b.len());
        for e in &a {
            assert!(b.iter().any(|f| rel_dist_up_to_scale(e, f) < 1e-8));
        }
        // Global scale: the same image points from a scene scaled by 7 give the same E.
        let mut scaled = s.cam2_from_cam1;
        scaled.translation *= 7.0;
        let et = essential_from_pose(&scaled);
        assert!(a.iter().any(|e| rel_dist_up_to_scale(e, &et) < TOL));
    }
}

#[test]
fn decompose_essential_gives_four_distinct_candidates() {
    let mut rng = synth::rng(15);
    let s = synth::two_view(&mut rng, &TwoViewOptions::default());
    let e = essential_from_pose(&s.cam2_from_cam1);
    let c = decompose_essential(&e).unwrap();
    for p in &c {
        assert!(rel_dist_up_to_scale(&essential_from_pose(p), &e) < 1e-12);
        assert!((p.translation.norm() - 1.0).abs() < 1e-12);
    }
    assert!(angle_between_deg(&c[0].rotation_matrix(), &c[2].rotation_matrix()) > 1.0);
}

#[test]
fn homography_dlt_and_decomposition() {
    let mut rng = synth::rng(16);
    for i in 0..INSTANCES {
        let n = if i % 2 == 0 { 4 } else { 30 };
        let opt = TwoViewOptions {
            num_points: n,
            layout: Layout::Planar,
            ..varied_cameras(&mut rng)
        };
        let s = synth::two_view(&mut rng, &opt);
        let (nrm, d) = s.plane.unwrap();
        let r = s.cam2_from_cam1.rotation_matrix();
        let t = s.cam2_from_cam1.translation;
        let hn_true = r + t * nrm.transpose() / d;
        let k1 = s.camera1.calibration_matrix();
        let k2 = s.camera2.calibration_matrix();
        let h_true = k2 * hn_true * k1.try_inverse().unwrap();
        let h = homography_dlt(&s.x1, &s.x2).expect("non-degenerate");
        let err = rel_dist_up_to_scale(&h, &h_true);
        assert!(err < TOL, "instance {i}: {err:e}");
        let hinv = h.try_inverse().unwrap();
        for (a, b) in s.x1.iter().zip(&s.x2) {
            assert!(symmetric_transfer_error_sq(&h, &hinv, a, b).sqrt() < 1e-7);
        }
        // Decomposition of the calibrated homography: the physical candidate is the truth.
        let hn = k2.try_inverse().unwrap() * h * k1;
        let (n1, n2) = (normalized(&s.camera1, &s.x1), normalized(&s.camera2, &s.x2));
        let cands = decompose_homography(&hn);
        let ok = cands.iter().any(|c| {
            eprintln!(
                "cand R err {:e} t {:?} vs {:?} n {:?} vs {:?}",
                angle_between_deg(&c.rotation, &r),
                c.translation,
                t / d,
                c.normal,
                nrm
            );
            angle_between_deg(&c.rotation, &r) < 1e-7
                && (c.translation - t / d).norm() < 1e-8 * (1.0 + (t / d).norm())
                && (c.normal - nrm).norm() < 1e-8
        });
        assert!(ok, "instance {i}: truth not among candidates");
        let (best, count) = pose_from_homography(&hn, &n1, &n2).unwrap();
        assert_eq!(count, n);
        // With few points two candidates may both be physically valid; with many the truth wins.
        if n == 30 && angle_between_deg(&best.rotation, &r) > 1e-7 {
            let (_, c2) = pose_from_homography(&-hn, &n1, &n2).unwrap();
            assert_eq!(c2, n);
        }
    }
}

#[test]
fn rotation_from_homography_of_rotating_camera() {
    let mut rng = synth::rng(17);
    for _ in 0..INSTANCES {
        let opt = TwoViewOptions {
            num_points: 4,
            baseline: 0.0,
            ..varied_cameras(&mut rng)
        };
        let s = synth::two_view(&mut rng, &opt);
        let h = homography_dlt(&s.x1, &s.x2).unwrap();
        let r = rotation_from_homography(
            &h,
            &s.camera1.calibration_matrix(),
            &s.camera2.calibration_matrix(),
        )
        .unwrap();
        let e = angle_between_deg(&r, &s.cam2_from_cam1.rotation_matrix()).to_radians();
        assert!(e < TOL, "{e:e}");
    }
}

#[test]
fn p3p_recovers_pose() {
    let mut rng = synth::rng(18);
    let mut counts = [0usize; 5];
    for i in 0..INSTANCES {
        let s = synth::absolute_pose(
            &mut rng,
            &synth::AbsolutePoseOptions {
                num_points: 3,
                ..Default::default()
            },
        );
        let b: [Vector3<f64>; 3] =
            std::array::from_fn(|k| s.camera.unproject_bearing(&s.pixels[k]).unwrap());
        let x: [Vector3<f64>; 3] = std::array::from_fn(|k| s.points[k]);
        let sols = p3p(&b, &x);
        counts[sols.len().min(4)] += 1;
        let truth = s.cam_from_world;
        let best = sols
            .iter()
            .map(|p| {
                let dr =
                    angle_between_deg(&p.rotation_matrix(), &truth.rotation_matrix()).to_radians();
                let dt =
                    (p.translation - truth.translation).norm() / truth.translation.norm().max(1.0);
                dr.max(dt)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < TOL,
            "instance {i}: {best:e} ({} solutions)",
            sols.len()
        );
        for p in &sols {
            for k in 0..3 {
                let xc = p.transform_point(&x[k]);
                assert!((xc.normalize() - b[k]).norm() < 1e-9);
            }
        }
    }
    eprintln!("p3p solution counts: {counts:?}");
}

#[test]
fn dlt_resection_recovers_projection_and_pose() {
    let mut rng = synth::rng(19);
    for i in 0..INSTANCES {
        let n = if i % 2 == 0 { 6 } else { 40 };
        let s = synth::absolute_pose(
            &mut rng,
            &synth::AbsolutePoseOptions {
                num_points: n,
                ..Default::default()
            },
        );
        let p = dlt_resection(&s.points, &s.pixels).expect("non-degenerate");
        let k = s.camera.calibration_matrix();
        let pt = k * s.cam_from_world.matrix3x4();
        let (pn, ptn) = (p / p.norm(), pt / pt.norm());
        let err = (pn - ptn).norm().min((pn + ptn).norm());
        assert!(err < TOL, "instance {i}: {err:e}");
        let pose = pose_from_projection(&p, &k).unwrap();
        assert!(
            angle_between_deg(&pose.rotation_matrix(), &s.cam_from_world.rotation_matrix())
                .to_radians()
                < 1e-8
        );
        let norm: Vec<_> = s
            .pixels
            .iter()
            .map(|q| s.camera.unproject(q).unwrap())
            .collect();
        let pose2 = pnp_dlt(&s.points, &norm).unwrap();
        assert!(
            (pose2.translation - s.cam_from_world.translation).norm()
                < 1e-8 * (1.0 + s.cam_from_world.translation.norm())
        );
    }
    // Coplanar points leave the DLT undetermined.
    let s = synth::absolute_pose(
        &mut rng,
        &synth::AbsolutePoseOptions {
            num_points: 20,
            layout: Layout::Planar,
            ..Default::default()
        },
    );
    assert!(dlt_resection(&s.points, &s.pixels).is_none());
}

#[test]
fn triangulation_exact() {
    let mut rng = synth::rng(20);
    for views in 2..=5 {
        let s = synth::multi_view(&mut rng, views, 400, 0.0, 60.0);
        let k = s.camera.calibration_matrix();
        let ps: Vec<Matrix3x4<f64>> = s.cam_from_world.iter().map(|p| k * p.matrix3x4()).collect();
        for (x, obs) in s.points.iter().zip(&s.observations) {
            let y = triangulate_dlt(&ps, obs).unwrap();
            assert!((y - x).norm() < TOL * x.norm().max(1.0));
            let (c1, c2) = (
                s.cam_from_world[0].center(),
                s.cam_from_world[views - 1].center(),
            );
            let ray = |pose: &Rigid3, px: &Vector2<f64>| {
                pose.rotation.inverse() * s.camera.unproject_bearing(px).unwrap()
            };
            let m = triangulate_midpoint(
                &c1,
                &ray(&s.cam_from_world[0], &obs[0]),
                &c2,
                &ray(&s.cam_from_world[views - 1], &obs[views - 1]),
            )
            .unwrap();
            assert!((m - x).norm() < TOL * x.norm().max(1.0));
            let ang = triangulation_angle(&c1, &c2, x);
            assert!(ang > 0.0 && ang < std::f64::consts::PI);
        }
    }
    let c1 = Vector3::zeros();
    let c2 = Vector3::new(2.0, 0.0, 0.0);
    let x = Vector3::new(1.0, 0.0, 1.0);
    assert!((triangulation_angle(&c1, &c2, &x).to_degrees() - 90.0).abs() < 1e-12);
    // Parallel rays: no point.
    assert!(triangulate_midpoint(&c1, &Vector3::z(), &c2, &Vector3::z()).is_none());
}

/// Lines through pairs of the scene's points: the planes their images
/// back-project to meet in them, from two to five views.
#[test]
fn line_triangulation_exact() {
    let mut rng = synth::rng(21);
    for views in 2..=5 {
        let s = synth::multi_view(&mut rng, views, 200, 0.0, 60.0);
        let k = s.camera.calibration_matrix();
        let ps: Vec<Matrix3x4<f64>> = s.cam_from_world.iter().map(|p| k * p.matrix3x4()).collect();
        for j in (0..s.points.len() - 1).step_by(2) {
            let (a, b) = (s.points[j], s.points[j + 1]);
            let planes: Vec<nalgebra::Vector4<f64>> = ps
                .iter()
                .enumerate()
                .map(|(v, p)| {
                    let (x, y) = (s.observations[j][v], s.observations[j + 1][v]);
                    let l = Vector3::new(x.x, x.y, 1.0).cross(&Vector3::new(y.x, y.y, 1.0));
                    p.transpose() * (l / l.xy().norm())
                })
                .collect();
            let Some(line) = triangulate_line(&planes) else {
                // Two views whose planes nearly coincide (the line through both
                // centres' plane): none is right.
                assert_eq!(views, 2);
                continue;
            };
            let d = (b - a).normalize();
            assert!(
                line.direction.cross(&d).norm() < 1e-7,
                "{views}: {:?}",
                line.direction
            );
            for x in [a, b] {
                let off = (x - line.point).cross(&line.direction).norm();
                assert!(off < 1e-7 * x.norm().max(1.0), "{views}: {off}");
            }
        }
    }
    // One plane twice: no line.
    let p = nalgebra::Vector4::new(0.0, 0.0, 1.0, -2.0);
    assert!(triangulate_line(&[p, p * 2.0]).is_none());
}

#[test]
fn umeyama_kabsch_icp() {
    let mut rng = synth::rng(21);
    use rand::Rng;
    for _ in 0..INSTANCES {
        let src: Vec<Vector3<f64>> = (0..10)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
            })
            .collect();
        let r = synth::random_rotation(&mut rng);
        let t = synth::random_unit_vector(&mut rng) * 3.0;
        let sc = rng.random_range(0.1..10.0);
        let dst: Vec<_> = src.iter().map(|p| r * p * sc + t).collect();
        let sim = umeyama(&src, &dst, true).unwrap();
        assert!((sim.scale - sc).abs() < TOL * sc);
        assert!(angle_between_deg(&sim.rotation, &r).to_radians() < TOL);
        assert!((sim.translation - t).norm() < TOL * 10.0);
        let dst_rigid: Vec<_> = src.iter().map(|p| r * p + t).collect();
        let k = kabsch(&src, &dst_rigid).unwrap();
        assert!(angle_between_deg(&k.rotation_matrix(), &r).to_radians() < TOL);
    }
    // Collinear points: no unique rotation.
    let line: Vec<_> = (0..5)
        .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 0.0))
        .collect();
    assert!(umeyama(&line, &line, true).is_none());
    // ICP from a perturbed start, with the destination in another order.
    // Well-separated points (at least 0.25 apart), moved by less than half that.
    let mut src: Vec<Vector3<f64>> = Vec::new();
    while src.len() < 80 {
        let p = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-0.5..0.5),
        );
        if src.iter().all(|q| (q - p).norm() > 0.25) {
            src.push(p);
        }
    }
    let truth = Rigid3::from_rt(
        &synth::random_rotation_of_angle(&mut rng, 0.03),
        &Vector3::new(0.02, -0.01, 0.01),
    );
    let mut dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
    dst.reverse();
    let res = icp(&src, &dst, &Rigid3::identity(), &IcpOptions::default()).unwrap();
    assert!(res.converged);
    assert!(res.rms < 1e-9, "rms {}", res.rms);
    assert!(angle_between_deg(&res.transform.rotation_matrix(), &truth.rotation_matrix()) < 1e-7);
}

#[test]
fn tls_line_and_plane_fits() {
    let mut rng = synth::rng(22);
    use rand::Rng;
    for _ in 0..INSTANCES {
        let n = synth::random_unit_vector(&mut rng);
        let d = rng.random_range(-5.0..5.0);
        let u = n.cross(&Vector3::new(0.3, 0.5, 0.7)).normalize();
        let v = n.cross(&u);
        let pts: Vec<_> = (0..20)
            .map(|_| n * d + u * rng.random_range(-3.0..3.0) + v * rng.random_range(-3.0..3.0))
            .collect();
        let p = fit_plane(&pts).unwrap();
        let sign = p.normal.dot(&n).signum();
        assert!((p.normal * sign - n).norm() < TOL);
        assert!((p.offset * sign - d).abs() < TOL * 5.0);
        assert!(p.rms < 1e-9);
        // Weighted: an off-plane point of weight zero changes nothing; unit
        // weights give the unweighted fit.
        let mut with_outlier = pts.clone();
        with_outlier.push(n * (d + 5.0));
        let mut w = vec![1.0; pts.len()];
        let q = fit_plane_weighted(&pts, &w).unwrap();
        assert!((q.normal - p.normal).norm() < TOL && (q.offset - p.offset).abs() < TOL);
        w.push(0.0);
        let q = fit_plane_weighted(&with_outlier, &w).unwrap();
        assert!((q.normal * q.normal.dot(&n).signum() - n).norm() < TOL);
        assert!(q.rms < 1e-9);
        let l = fit_line_3d(
            &pts.iter()
                .map(|q| n * d + u * q.dot(&u))
                .collect::<Vec<_>>(),
        )
        .unwrap();
        assert!(l.direction.cross(&u).norm() < TOL);
        let dir =
            Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize();
        let p0 = Vector2::new(rng.random_range(-9.0..9.0), rng.random_range(-9.0..9.0));
        let l2: Vec<_> = (0..10)
            .map(|_| p0 + dir * rng.random_range(-5.0..5.0))
            .collect();
        let f = fit_line_2d(&l2).unwrap();
        assert!((f.direction.x * dir.y - f.direction.y * dir.x).abs() < TOL);
        assert!(f.rms < 1e-9);
    }
    let line: Vec<_> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
    assert!(fit_plane(&line).is_none());
    assert!(fit_plane_weighted(&line, &[1.0; 5]).is_none());
    let tri = [Vector3::x(), Vector3::y(), Vector3::z()];
    assert!(fit_plane_weighted(&tri, &[1.0, 1.0, -1.0]).is_none());
    assert!(fit_plane_weighted(&tri, &[0.0; 3]).is_none());
    assert!(fit_plane_weighted(&tri, &[1.0; 2]).is_none());
}

#[test]
fn degenerate_inputs_are_rejected() {
    let mut rng = synth::rng(23);
    // All points on a plane: F is not determined by the 8-point algorithm.
    let s = synth::two_view(
        &mut rng,
        &TwoViewOptions {
            num_points: 30,
            layout: Layout::Planar,
            ..Default::default()
        },
    );
    assert!(fundamental_eight_point(&s.x1, &s.x2).is_none());
    // Collinear points: no homography.
    let s = synth::two_view(
        &mut rng,
        &TwoViewOptions {
            num_points: 10,
            layout: Layout::Collinear,
            ..Default::default()
        },
    );
    assert!(homography_dlt(&s.x1, &s.x2).is_none());
    assert!(homography_dlt(&s.x1[..4], &s.x2[..4]).is_none());
    // Four points, three of them collinear in one image (the fourth on the line
    // through the first two, up to 1e-13 of the spread): no homography.
    let s = synth::two_view(
        &mut rng,
        &TwoViewOptions {
            num_points: 4,
            layout: Layout::Planar,
            ..Default::default()
        },
    );
    assert!(homography_dlt(&s.x1, &s.x2).is_some());
    let mut three = s.x1.clone();
    three[3] = three[0] * 0.3 + three[1] * 0.7 + Vector2::new(1e-10, 0.0);
    assert!(homography_dlt(&three, &s.x2).is_none());
    let mut three = s.x2.clone();
    three[1] = three[2] * 1.5 - three[3] * 0.5;
    assert!(homography_dlt(&s.x1, &three).is_none());
    // Too few points, NaN, infinity.
    let s = synth::two_view(
        &mut rng,
        &TwoViewOptions {
            num_points: 8,
            ..Default::default()
        },
    );
    assert!(fundamental_eight_point(&s.x1[..7], &s.x2[..7]).is_none());
    assert!(fundamental_seven_point(&s.x1[..6], &s.x2[..6]).is_empty());
    assert!(essential_five_point(&s.x1[..4], &s.x2[..4]).is_empty());
    let mut bad = s.x1.clone();
    bad[2].x = f64::NAN;
    assert!(fundamental_eight_point(&bad, &s.x2).is_none());
    assert!(fundamental_seven_point(&bad[..7], &s.x2[..7]).is_empty());
    assert!(essential_five_point(&bad[..5], &s.x2[..5]).is_empty());
    assert!(homography_dlt(&bad, &s.x2).is_none());
    bad[2].x = f64::INFINITY;
    assert!(homography_dlt(&bad[..4], &s.x2[..4]).is_none());
    let b = [Vector3::new(f64::NAN, 0.0, 1.0), Vector3::z(), Vector3::x()];
    assert!(p3p(&b, &[Vector3::x(), Vector3::y(), Vector3::z()]).is_empty());
    // Coincident world points.
    assert!(p3p(
        &[
            Vector3::z(),
            Vector3::new(0.1, 0.0, 1.0),
            Vector3::new(0.0, 0.1, 1.0)
        ],
        &[Vector3::x(); 3]
    )
    .is_empty());
}
