//! Accuracy against ground-truth cameras: a robust similarity alignment of the
//! camera centres (least median of squares over 3-point subsets, then Umeyama on the
//! inliers, as `eval_sfm.py` does), then per-image centre and rotation errors.

use crate::median;
use nalgebra::{Matrix3, Vector3};
use parallax_io::colmap::{ColmapImage, ColmapModel};
use parallax_io::strecha::GroundTruthCamera;
use parallax_solvers::alignment::{umeyama, Similarity3};

/// Errors of one registered image that has ground truth.
#[derive(Clone, Debug)]
pub struct ImageAccuracy {
    pub name: String,
    pub centre_error: f64,
    pub rotation_error_deg: f64,
    pub inlier: bool,
    pub estimated_centre: Vector3<f64>,
    pub true_centre: Vector3<f64>,
}

#[derive(Clone, Debug)]
pub struct Accuracy {
    pub images: Vec<ImageAccuracy>,
    /// Ground-truth images that the model did not register.
    pub missing: Vec<String>,
    pub alignment: Similarity3,
    pub mean_centre_error: f64,
    pub median_centre_error: f64,
    pub max_centre_error: f64,
    pub mean_rotation_error_deg: f64,
}

/// Deterministic 3-subsets: all of them when few, a fixed pseudo-random sample otherwise.
fn triples(n: usize) -> Vec<[usize; 3]> {
    let mut v = Vec::new();
    if n * (n - 1) * (n - 2) / 6 <= 4000 {
        for a in 0..n {
            for b in a + 1..n {
                for c in b + 1..n {
                    v.push([a, b, c]);
                }
            }
        }
        return v;
    }
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = |m: usize| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 33) as usize) % m
    };
    while v.len() < 4000 {
        let t = [next(n), next(n), next(n)];
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            v.push(t);
        }
    }
    v
}

/// The model's image a ground-truth camera named `name` belongs to: the image of
/// that name (a relative path where the photos lie in subfolders), else, for a
/// ground truth kept flat, the one image whose file name it is (none if several).
fn ground_truth_image<'m>(model: &'m ColmapModel, name: &str) -> Option<&'m ColmapImage> {
    if let Some(im) = model.images.iter().find(|im| im.name == name) {
        return Some(im);
    }
    if name.contains('/') {
        return None;
    }
    let mut by_file = model
        .images
        .iter()
        .filter(|im| im.name.rsplit('/').next() == Some(name));
    match (by_file.next(), by_file.next()) {
        (Some(im), None) => Some(im),
        _ => None,
    }
}

/// Compares a model with ground truth; `None` when fewer than 3 registered images have it.
pub fn evaluate(model: &ColmapModel, gt: &[GroundTruthCamera]) -> Option<Accuracy> {
    let mut pairs = Vec::new();
    let mut missing = Vec::new();
    for g in gt {
        match ground_truth_image(model, &g.name) {
            Some(im) => pairs.push((im, g)),
            None => missing.push(g.name.clone()),
        }
    }
    if pairs.len() < 3 {
        return None;
    }
    let est: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|(im, _)| im.cam_from_world.center())
        .collect();
    let tru: Vec<Vector3<f64>> = pairs.iter().map(|(_, g)| g.centre).collect();
    let errors = |s: &Similarity3| -> Vec<f64> {
        est.iter()
            .zip(&tru)
            .map(|(e, t)| (s.transform_point(e) - t).norm())
            .collect()
    };
    let mut best: Option<(f64, Similarity3)> = None;
    for t in triples(est.len()) {
        let src: Vec<_> = t.iter().map(|&k| est[k]).collect();
        let dst: Vec<_> = t.iter().map(|&k| tru[k]).collect();
        // Skip (near-)collinear triples: their similarity is ill-determined.
        let mean = (src[0] + src[1] + src[2]) / 3.0;
        let m = nalgebra::Matrix3::from_columns(&[src[0] - mean, src[1] - mean, src[2] - mean]);
        let sv = m.singular_values();
        let (s0, s1) = {
            let mut v = [sv[0], sv[1], sv[2]];
            v.sort_by(|a, b| b.total_cmp(a));
            (v[0], v[1])
        };
        if s0 <= 0.0 || s1 < 1e-6 * s0 {
            continue;
        }
        let Some(s) = umeyama(&src, &dst, true) else {
            continue;
        };
        if !(s.scale.is_finite() && s.scale > 0.0) {
            continue;
        }
        let m = median(&mut errors(&s));
        if best.as_ref().is_none_or(|b| m < b.0) {
            best = Some((m, s));
        }
    }
    let all = || umeyama(&est, &tru, true);
    let (med, mut s) = match best {
        Some(b) => b,
        None => (f64::NAN, all()?),
    };
    // Inliers within 2.5 robust standard deviations (Rousseeuw's LMedS scale), refit
    // until they settle.
    let n = est.len();
    let sigma = 1.4826 * (1.0 + 5.0 / (n as f64 - 3.0).max(1.0)) * med;
    let mut inl = vec![true; n];
    if med.is_finite() && n > 3 {
        let thr = (2.5 * sigma).max(1e-12);
        inl = vec![false; n];
        for _ in 0..5 {
            let new: Vec<bool> = errors(&s).iter().map(|&e| e <= thr).collect();
            if new.iter().filter(|&&b| b).count() < 3 || new == inl {
                break;
            }
            inl = new;
            let (si, ti): (Vec<_>, Vec<_>) = est
                .iter()
                .zip(&tru)
                .zip(&inl)
                .filter(|(_, &i)| i)
                .map(|((e, t), _)| (*e, *t))
                .unzip();
            s = umeyama(&si, &ti, true).unwrap_or(s);
        }
        if inl.iter().filter(|&&b| b).count() < 3 {
            inl = vec![true; n];
            s = all()?;
        }
    }
    let e = errors(&s);
    let images: Vec<ImageAccuracy> = pairs
        .iter()
        .enumerate()
        .map(|(k, (im, g))| {
            // World-to-camera rotations: estimated after alignment is R A^T; true is R_gt^T.
            let r_est = im.cam_from_world.rotation_matrix() * s.rotation.transpose();
            let r_true: Matrix3<f64> = g.world_from_cam_rotation.transpose();
            let d = r_est * r_true.transpose();
            let c = ((d.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
            ImageAccuracy {
                name: im.name.clone(),
                centre_error: e[k],
                rotation_error_deg: c.acos().to_degrees(),
                inlier: inl[k],
                estimated_centre: s.transform_point(&est[k]),
                true_centre: tru[k],
            }
        })
        .collect();
    let n = images.len() as f64;
    Some(Accuracy {
        mean_centre_error: e.iter().sum::<f64>() / n,
        median_centre_error: median(&mut e.clone()),
        max_centre_error: e.iter().copied().fold(0.0, f64::max),
        mean_rotation_error_deg: images.iter().map(|i| i.rotation_error_deg).sum::<f64>() / n,
        images,
        missing,
        alignment: s,
    })
}

/// The two principal axes of a point set (for a plan view of camera centres).
pub fn plan_axes(points: &[Vector3<f64>]) -> (Vector3<f64>, [Vector3<f64>; 2]) {
    let n = points.len().max(1) as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        cov += d * d.transpose();
    }
    // Non-finite centres (there are none in a valid model): the world axes.
    let Some((vecs, _)) = parallax_solvers::linalg::sorted_symmetric_eigen(&cov) else {
        return (mean, [Vector3::x(), Vector3::y()]);
    };
    (
        mean,
        [vecs.column(2).into_owned(), vecs.column(1).into_owned()],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_geometry::{exp_so3, Rigid3};

    #[test]
    fn recovers_similarity_and_flags_an_outlier() {
        // Ground truth: 8 cameras on an arc; the model is a scaled, rotated copy
        // with one camera moved far away.
        let mut gt = Vec::new();
        let mut images = Vec::new();
        let a = exp_so3(&Vector3::new(0.3, -0.5, 0.2));
        for k in 0..8 {
            let ang = k as f64 * 0.3;
            let c = Vector3::new(4.0 * ang.cos(), 0.2 * k as f64, 4.0 * ang.sin());
            let r_c2w = exp_so3(&Vector3::new(0.0, -ang, 0.05 * k as f64));
            gt.push(GroundTruthCamera {
                name: format!("{k}.jpg"),
                k: Matrix3::identity(),
                world_from_cam_rotation: r_c2w,
                centre: c,
                width: 100,
                height: 100,
            });
            // Model world = (gt world - b) A / s.
            let b = Vector3::new(1.0, 2.0, 3.0);
            let s = 0.5;
            let mut c_model = a.transpose() * (c - b) / s;
            if k == 5 {
                c_model += Vector3::new(3.0, 0.0, 0.0);
            }
            let r_w2c_model = r_c2w.transpose() * a;
            let pose = Rigid3::from_rt(&r_w2c_model, &(-r_w2c_model * c_model));
            images.push(ColmapImage {
                id: k + 1,
                camera_id: 1,
                // Photos 6 and 7 in a subfolder, their ground truth kept flat.
                name: if k >= 6 {
                    format!("sub/{k}.jpg")
                } else {
                    format!("{k}.jpg")
                },
                cam_from_world: pose,
                points2d: vec![],
            });
        }
        gt.push(GroundTruthCamera {
            name: "missing.jpg".into(),
            ..gt[0].clone()
        });
        let model = ColmapModel {
            cameras: vec![],
            images,
            points: vec![],
        };
        let acc = evaluate(&model, &gt).unwrap();
        assert_eq!(acc.missing, vec!["missing.jpg".to_string()]);
        assert_eq!(acc.images.len(), 8);
        assert!((acc.alignment.scale - 0.5).abs() < 1e-9);
        for im in &acc.images {
            if im.name == "5.jpg" {
                assert!(!im.inlier && (im.centre_error - 1.5).abs() < 1e-9);
            } else {
                assert!(im.inlier && im.centre_error < 1e-9, "{im:?}");
                assert!(im.rotation_error_deg < 1e-6);
            }
        }
        // A ground-truth name in a subfolder matches only that path, and a flat name
        // two images share matches neither.
        let mut model = model;
        model.images[6].name = "x/7.jpg".into();
        assert!(ground_truth_image(&model, "7.jpg").is_none());
        assert_eq!(ground_truth_image(&model, "x/7.jpg").unwrap().id, 7);
        assert!(ground_truth_image(&model, "y/7.jpg").is_none());
        assert_eq!(ground_truth_image(&model, "3.jpg").unwrap().id, 4);
    }
}
