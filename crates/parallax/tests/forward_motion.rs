//! `parallax reconstruct` on five KITTI frames (a car driving forward, 0.86 m per
//! frame): forward motion gives small triangulation angles, so the mapper must relax
//! what it asks of its initial pair instead of giving up.

mod common;

use nalgebra::{Matrix3, Vector3};
use std::path::{Path, PathBuf};
use std::process::Command;

fn kitti() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitti-00-first5")
}

/// Camera-to-world `(R, centre)` per frame from `poses_00_first5.txt`.
fn ground_truth() -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    std::fs::read_to_string(kitti().join("poses_00_first5.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            (
                Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
                Vector3::new(v[3], v[7], v[11]),
            )
        })
        .collect()
}

/// `(frame index, camera-to-world R, centre)` of a COLMAP text model, by frame.
fn poses(model: &Path) -> Vec<(usize, Matrix3<f64>, Vector3<f64>)> {
    let mut out: Vec<(usize, Matrix3<f64>, Vector3<f64>)> = common::model_images(model)
        .into_iter()
        .map(|m| {
            let frame = m.name.split('.').next().unwrap().parse().unwrap();
            (frame, m.rotation.transpose(), m.centre)
        })
        .collect();
    out.sort_by_key(|p| p.0);
    out
}

/// `parallax reconstruct` of the five frames into `out`, with `extra` arguments.
fn reconstruct(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_parallax"))
        .arg("reconstruct")
        .arg(kitti().join("image_0"))
        .arg("-o")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn five_kitti_frames_of_forward_motion_are_reconstructed() {
    let out = tempfile::tempdir().unwrap();
    // calib_00_P0.txt, centre of the top-left pixel moved to (0.5, 0.5).
    let o = reconstruct(
        out.path(),
        &["--camera", "PINHOLE:718.856,718.856,607.6928,185.7157"],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("5 of 5 images registered"), "{stdout}");
    let est = poses(&out.path().join("sparse/0"));
    let gt = ground_truth();
    // Centres after a similarity alignment (the path is nearly straight, so only the
    // centres are compared there), relative to the 0.86 m step.
    let c_est: Vec<Vector3<f64>> = est.iter().map(|p| p.2).collect();
    let c_true: Vec<Vector3<f64>> = est.iter().map(|p| gt[p.0].1).collect();
    let mean = common::mean(&common::aligned_centre_errors(&c_est, &c_true));
    // Relative rotations between frames need no alignment.
    let mut worst: f64 = 0.0;
    for a in &est {
        for b in &est {
            let r_est = a.1.transpose() * b.1;
            let r_true = gt[a.0].0.transpose() * gt[b.0].0;
            let e = (r_est.transpose() * r_true).trace();
            worst = worst.max(((e - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees());
        }
    }
    eprintln!(
        "kitti: mean centre error {:.1} mm, worst relative rotation error {worst:.3} deg",
        mean * 1e3
    );
    // The reference itself puts the motion 3° off the optical axis where the photos
    // (ours and OpenCV's findEssentialMat alike) say straight ahead, and the relative
    // rotations differ from it by up to 0.42° (OpenCV, frames 0-4): the bounds allow
    // for that disagreement, not for a wrong model (a failed initialisation leaves no
    // model at all).
    assert!(mean < 0.05, "mean centre error {mean} m");
    assert!(worst < 1.0, "relative rotation error {worst} deg");
}

/// Without intrinsics the same frames do not determine the focal length (forward
/// motion is critical for self-calibration): the run says so, rather than building
/// a model on the 2x-too-long prior focal or blaming the pairs alone.
#[test]
fn forward_motion_without_intrinsics_reports_the_undetermined_focal() {
    let out = tempfile::tempdir().unwrap();
    let o = reconstruct(out.path(), &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    // The projective route registers the frames, and finds its upgrade undetermined.
    assert_eq!(s["projective"]["upgrade"]["determined"], false, "{s}");
    assert_eq!(s["self_calibration"][0]["determined"], false, "{s}");
    assert_eq!(s["num_registered"], 0, "{s}");
    let why = s["no_model_reason"].as_str().unwrap();
    assert!(why.contains("do not determine the focal length"), "{why}");
    assert!(why.contains("--camera"), "{why}");
    assert!(
        stdout.contains("give the intrinsics with --camera"),
        "{stdout}"
    );
}

/// The same frames as JPEGs with an EXIF 35 mm-equivalent focal (24 mm, which puts
/// the focal at 719.3 px, the truth being 718.9): the views still leave the focal
/// free, so the run says so and holds the camera at that prior (the principal
/// point at the image centre) instead of drifting; the model is then as good as
/// with the calibration given. Measured: centres 17.9 mm off (17.8 with K); from
/// JPEGs of quality 97, 17.6 mm and a worst relative rotation of 0.46°, where COLMAP's
/// adjuster, the focal left free, moves it to 828 px, and a free principal point
/// goes 46 px off.
#[test]
fn forward_motion_with_an_exif_focal_is_held_at_it() {
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    for e in std::fs::read_dir(kitti().join("image_0")).unwrap() {
        let path = e.unwrap().path();
        let img = image::open(&path).unwrap().to_rgb8();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(&img)
            .unwrap();
        let name = path.file_stem().unwrap().to_string_lossy().to_string() + ".jpg";
        std::fs::write(images.join(name), common::with_exif_35mm(&jpeg, 24)).unwrap();
    }
    let out = tmp.path().join("out");
    let (s, stderr) = common::reconstruct_summary(&images, &out);
    assert_eq!(s["num_registered"], 5, "{s}");
    assert_eq!(
        s["focal_priors"][0]["source"], "exif_35mm_equivalent",
        "{s}"
    );
    let cam = &s["models"][0]["cameras"][0];
    assert_eq!(cam["focal_determined"], false, "{cam}");
    assert_eq!(cam["held_at_prior"], true, "{cam}");
    assert_eq!(cam["principal_point_determined"], false, "{cam}");
    let focal = cam["params"][0].as_f64().unwrap();
    assert_eq!(focal, s["focal_priors"][0]["focal_px"].as_f64().unwrap());
    assert!((focal / 718.856 - 1.0).abs() < 0.002, "{focal}");
    assert!(stderr.contains("it is held at its prior"), "{stderr}");
    let est = poses(&out.join("sparse/0"));
    let gt = ground_truth();
    let c_est: Vec<Vector3<f64>> = est.iter().map(|p| p.2).collect();
    let c_true: Vec<Vector3<f64>> = est.iter().map(|p| gt[p.0].1).collect();
    let mean = common::mean(&common::aligned_centre_errors(&c_est, &c_true));
    eprintln!(
        "kitti with an EXIF focal: mean centre error {:.1} mm",
        mean * 1e3
    );
    // The bound of the calibrated run above.
    assert!(mean < 0.05, "mean centre error {mean} m");
}
