//! `parallax reconstruct` without intrinsics on the Middlebury temple sparse ring
//! (16 photos around an object, all at one height): a configuration where a second
//! focal length is not determined by the data, so the camera model must keep one.

mod common;

use nalgebra::{Matrix3, Vector3};
use serde_json::Value;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn temple() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/middlebury/templeSparseRing")
}

/// `(K, world-to-camera R, t)` of one image.
type Camera = (Matrix3<f64>, Matrix3<f64>, Vector3<f64>);

/// The cameras of `templeSR_par.txt` by image name.
fn ground_truth() -> HashMap<String, Camera> {
    let text = std::fs::read_to_string(temple().join("templeSR_par.txt")).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let v: Vec<f64> = f[1..].iter().map(|x| x.parse().unwrap()).collect();
            let k = Matrix3::from_row_slice(&v[0..9]);
            let r = Matrix3::from_row_slice(&v[9..18]);
            (f[0].to_string(), (k, r, Vector3::new(v[18], v[19], v[20])))
        })
        .collect()
}

/// `(name, world-to-camera R, centre)` of a COLMAP text model.
fn poses(model: &Path) -> Vec<(String, Matrix3<f64>, Vector3<f64>)> {
    common::model_images(model)
        .into_iter()
        .map(|m| (m.name, m.rotation, m.centre))
        .collect()
}

fn angle_deg(r: &Matrix3<f64>) -> f64 {
    ((r.trace() - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn temple_ring_without_intrinsics_keeps_one_focal_and_is_accurate() {
    let out = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .arg("reconstruct")
        .arg(temple())
        .arg("-o")
        .arg(out.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    // The folder's two text files are skipped with a warning naming each.
    assert!(
        stderr.contains("README.txt") && stderr.contains("templeSR_par.txt"),
        "{stderr}"
    );
    assert!(stdout.contains("16 of 16 images registered"), "{stdout}");
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    let sel = &s["camera_model"]["selection"][0];
    let chosen = sel["chosen"].as_str().unwrap();
    // A second focal is not determined on a ring at one height (fitted freely, fx
    // lands 17 % off): the two-focal models are excluded, with that reason (others
    // may be for gaining too little).
    for f in sel["fits"].as_array().unwrap() {
        let two = matches!(f["camera_model"].as_str().unwrap(), "PINHOLE" | "OPENCV");
        let why = f["excluded"].as_str().unwrap_or("");
        assert_eq!(why.contains("aspect ratio"), two, "{f}");
    }
    assert!(!matches!(chosen, "PINHOLE" | "OPENCV"), "{chosen}");
    let cams = std::fs::read_to_string(out.path().join("sparse/0/cameras.txt")).unwrap();
    let line = cams.lines().find(|l| !l.starts_with('#')).unwrap();
    let focal: f64 = line.split_whitespace().nth(4).unwrap().parse().unwrap();
    let gt = ground_truth();
    let k = gt["templeSR0001.png"].0;
    let f_true = 0.5 * (k[(0, 0)] + k[(1, 1)]);
    assert!(
        (focal / f_true - 1.0).abs() < 0.01,
        "focal {focal} vs {f_true}"
    );
    // Sixteen views fix it, and the summary says how firmly (formally).
    let cam = &s["models"][0]["cameras"][0];
    assert_eq!(cam["focal_determined"], true, "{cam}");
    assert!(
        cam["focal_relative_uncertainty"].as_f64().unwrap() < 0.005,
        "{cam}"
    );
    // Relative rotations between all pairs, and centres after a similarity alignment.
    let est = poses(&out.path().join("sparse/0"));
    let mut worst: f64 = 0.0;
    let mut sum = 0.0;
    let mut n = 0;
    for (i, (ni, ri, _)) in est.iter().enumerate() {
        for (nj, rj, _) in &est[..i] {
            let (gi, gj) = (&gt[ni].1, &gt[nj].1);
            let e = angle_deg(&((ri * rj.transpose()).transpose() * (gi * gj.transpose())));
            worst = worst.max(e);
            sum += e;
            n += 1;
        }
    }
    eprintln!("temple ring: focal {focal:.1} (truth {f_true:.1}), relative rotation error mean {:.3} deg, worst {worst:.3}", sum / n as f64);
    assert!(
        sum / (n as f64) < 0.5,
        "mean relative rotation error {}",
        sum / n as f64
    );
    let c_est: Vec<Vector3<f64>> = est.iter().map(|p| p.2).collect();
    let c_true: Vec<Vector3<f64>> = est
        .iter()
        .map(|p| {
            let (_, r, t) = &gt[&p.0];
            -(r.transpose() * t)
        })
        .collect();
    let extent = c_true
        .iter()
        .flat_map(|a| c_true.iter().map(move |b| (a - b).norm()))
        .fold(0.0, f64::max);
    let mean = common::mean(&common::aligned_centre_errors(&c_est, &c_true));
    eprintln!(
        "temple ring: mean centre error {:.3} % of the ring",
        100.0 * mean / extent
    );
    assert!(
        mean < 0.005 * extent,
        "mean centre error {mean} of extent {extent}"
    );
}

/// Two neighbouring photos of the ring, at one height and both looking at the
/// temple: their optical axes meet, which leaves the focal undetermined (Sturm
/// 1997). The run must say so rather than hand out a confident wrong focal, with an
/// uncertainty that owns up to the error: the focal drifts to 557.8 px against the
/// true 1523, formally ±5.4 % (twelve deviations) but ±21.5 % under smooth
/// per-image errors of 0.05 px. The camera is not held at its default prior (1.2 x
/// 640 px, itself 50 % off): that prior is held only where the views leave the focal
/// unbounded.
#[test]
fn two_ring_photos_say_their_focal_is_undetermined() {
    let tmp = tempfile::tempdir().unwrap();
    let images = common::copy_images(
        &temple(),
        &["templeSR0001.png", "templeSR0002.png"],
        tmp.path(),
    );
    let out = tmp.path().join("out");
    let (s, stderr) = common::reconstruct_summary(&images, &out);
    assert_eq!(s["num_registered"], 2, "{s}");
    let cam = &s["models"][0]["cameras"][0];
    let k = ground_truth()["templeSR0001.png"].0;
    let f_true = 0.5 * (k[(0, 0)] + k[(1, 1)]);
    let focal = cam["params"][0].as_f64().unwrap();
    eprintln!("two temple photos: focal {focal:.1} (truth {f_true:.1}), {cam}");
    assert_eq!(cam["focal_determined"], false, "{cam}");
    let formal = cam["focal_relative_uncertainty"].as_f64().unwrap();
    let systematic = cam["focal_systematic_uncertainty"].as_f64().unwrap();
    let error = (focal / f_true - 1.0).abs();
    assert!(
        error > 8.0 * formal,
        "the formal uncertainty no longer understates the error: {cam}"
    );
    assert!(
        error < 4.0 * formal.hypot(systematic),
        "the error is beyond four deviations: {cam}"
    );
    assert!(cam.get("held_at_prior").is_none(), "{cam}");
    assert!(
        stderr.contains("is not determined by these views (uncertainty"),
        "{stderr}"
    );
}
