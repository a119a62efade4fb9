//! Helpers shared by the integration tests (each test file uses a part of them).
#![allow(dead_code)]

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector2, Vector3};
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs the `parallax` binary with `args`: (success, stdout, stderr).
pub fn run_parallax<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

/// Runs `parallax reconstruct IMAGES -o OUT`, which must succeed; returns its
/// `summary.json` and its standard error (the warnings).
pub fn reconstruct_summary(images: &Path, out: &Path) -> (serde_json::Value, String) {
    let (ok, _, stderr) = run_parallax([
        OsStr::new("reconstruct"),
        images.as_os_str(),
        OsStr::new("-o"),
        out.as_os_str(),
    ]);
    assert!(ok, "{stderr}");
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    (serde_json::from_str(&summary).unwrap(), stderr)
}

/// One registered image of a COLMAP text model.
pub struct ModelImage {
    pub name: String,
    /// Rotation of `cam_from_world`.
    pub rotation: Matrix3<f64>,
    pub centre: Vector3<f64>,
}

/// The images of a COLMAP text model (`images.txt`), in file order.
pub fn model_images(model: &Path) -> Vec<ModelImage> {
    let text = std::fs::read_to_string(model.join("images.txt")).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    lines
        .chunks(2)
        .map(|c| {
            let f: Vec<&str> = c[0].split_whitespace().collect();
            let v: Vec<f64> = f[1..8].iter().map(|x| x.parse().unwrap()).collect();
            let q = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
            let t = Vector3::new(v[4], v[5], v[6]);
            ModelImage {
                name: f[9].to_string(),
                rotation: q.to_rotation_matrix().into_inner(),
                centre: -(q.inverse() * t),
            }
        })
        .collect()
}

/// Distances of the estimated centres from the true ones after the similarity that
/// best aligns them (Umeyama).
pub fn aligned_centre_errors(est: &[Vector3<f64>], truth: &[Vector3<f64>]) -> Vec<f64> {
    let sim = parallax_solvers::umeyama(est, truth, true).unwrap();
    est.iter()
        .zip(truth)
        .map(|(a, b)| (sim.transform_point(a) - b).norm())
        .collect()
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The nine entries of a Strecha-style set's `K.txt`, row by row.
pub fn strecha_k(set: &Path) -> Vec<f64> {
    std::fs::read_to_string(set.join("K.txt"))
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect()
}

/// Copies the photos `names` of the folder `from` into `dir/images` (a set of
/// some photos only); returns that folder.
pub fn copy_images(from: &Path, names: &[&str], dir: &Path) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir(&images).unwrap();
    for name in names {
        std::fs::copy(from.join(name), images.join(name)).unwrap();
    }
    images
}

/// RMS distances of points from their best-fit plane and, within it, from their
/// best-fit circle (algebraic fit), both relative to the circle's radius.
pub fn circle_fit(c: &[Vector3<f64>]) -> (f64, f64) {
    let n = c.len() as f64;
    let m = c.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in c {
        cov += (p - m) * (p - m).transpose();
    }
    let e = cov.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let normal = e.eigenvectors.column(idx[0]).into_owned();
    let (u, v) = (
        e.eigenvectors.column(idx[2]).into_owned(),
        e.eigenvectors.column(idx[1]).into_owned(),
    );
    let planar: Vec<Vector2<f64>> = c
        .iter()
        .map(|p| Vector2::new((p - m).dot(&u), (p - m).dot(&v)))
        .collect();
    // Kasa fit: x² + y² = 2 a x + 2 b y + k.
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for q in &planar {
        let row = Vector3::new(2.0 * q.x, 2.0 * q.y, 1.0);
        ata += row * row.transpose();
        atb += row * q.norm_squared();
    }
    let s = ata.lu().solve(&atb).unwrap();
    let centre = Vector2::new(s.x, s.y);
    let r = (s.z + centre.norm_squared()).sqrt();
    let plane_rms = (c.iter().map(|p| (p - m).dot(&normal).powi(2)).sum::<f64>() / n).sqrt();
    let circle_rms = (planar
        .iter()
        .map(|q| ((q - centre).norm() - r).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    (plane_rms / r, circle_rms / r)
}

/// A JPEG with an EXIF block spliced in after the start-of-image marker:
/// `FocalLengthIn35mmFilm` in an Exif IFD (a big-endian TIFF block).
pub fn with_exif_35mm(jpeg: &[u8], focal_35mm: u8) -> Vec<u8> {
    let mut tiff = b"MM\0\x2a\0\0\0\x08".to_vec();
    tiff.extend_from_slice(&[0, 1, 0x87, 0x69, 0, 4, 0, 0, 0, 1, 0, 0, 0, 26, 0, 0, 0, 0]);
    tiff.extend_from_slice(&[
        0, 1, 0xa4, 0x05, 0, 3, 0, 0, 0, 1, 0, focal_35mm, 0, 0, 0, 0, 0, 0,
    ]);
    let mut app1 = vec![0xff, 0xe1];
    app1.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
    app1.extend_from_slice(b"Exif\0\0");
    app1.extend_from_slice(&tiff);
    let mut out = jpeg[..2].to_vec();
    out.extend_from_slice(&app1);
    out.extend_from_slice(&jpeg[2..]);
    out
}
