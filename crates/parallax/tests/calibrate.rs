//! `parallax calibrate` on OpenCV's own chessboard samples (13 photos, 640x480, 9x6
//! inner corners of 25 mm squares), against OpenCV's calibration of them shipped
//! beside them (`left_intrinsics.yml`: fx = fy = 535.9, RMS 0.393 px).

mod common;

use std::ffi::OsStr;
use std::path::{Path, PathBuf};

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

fn calibrate(dir: &Path, args: &[&str]) -> (bool, String, String) {
    let head = [OsStr::new("calibrate"), dir.as_os_str()];
    common::run_parallax(head.into_iter().chain(args.iter().map(OsStr::new)))
}

/// Every board found; the fit is tighter than OpenCV's (whose `cornerSubPix` puts
/// a few corners of these photos 1–6 px off: `bench/calibrate_vs_opencv.py`), and
/// its intrinsics lie within OpenCV's to about half a percent. The file is read back
/// by `--camera` as the camera it describes.
#[test]
fn opencv_chessboard_samples_are_calibrated() {
    let set = shared().join("opencv-chessboard");
    let tmp = tempfile::tempdir().unwrap();
    let yml = tmp.path().join("calib.yml");
    let json = tmp.path().join("calib.json");
    let (ok, stdout, err) = calibrate(
        &set,
        &[
            "--board",
            "9x6",
            "--square",
            "0.025",
            "-o",
            yml.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ],
    );
    assert!(ok, "{err}");
    assert!(
        stdout.contains("13 of 13 images with the 9x6 board"),
        "{stdout}"
    );
    let f = parallax_io::camera_file::read_camera_file(&yml).unwrap();
    let c = f.camera;
    eprintln!("{stdout}\n{c:?}");
    assert_eq!(c.model, parallax_geometry::CameraModel::FullOpenCv);
    assert_eq!((c.width, c.height), (640, 480));
    let p = c.params();
    // OpenCV's calibration (its principal point + 0.5 in our convention).
    let (f_cv, cx_cv, cy_cv) = (535.9157, 342.7832, 236.0708);
    for fi in [p[0], p[1]] {
        assert!(
            (fi / f_cv - 1.0).abs() < 0.01,
            "focal {fi} vs OpenCV's {f_cv}"
        );
    }
    assert!(
        (p[2] - cx_cv).abs() < 2.0 && (p[3] - cy_cv).abs() < 3.0,
        "{p:?}"
    );
    assert!((p[4] - -0.2664).abs() < 0.03, "k1 {}", p[4]);
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rms = j["rms_px"].as_f64().unwrap();
    assert!(rms < 0.25, "RMS {rms} px (OpenCV's: 0.393)");
    assert_eq!(j["views"].as_array().unwrap().len(), 13);
    // The share of the image the corners reach (10x10 cells), with no warning.
    let coverage = j["image_coverage"].as_f64().unwrap();
    assert!((coverage - 0.59).abs() < 0.005, "{coverage}");
    assert!(!err.contains("warning"), "{err}");
    assert_eq!(j["views"][0]["corners"].as_array().unwrap().len(), 54);
    // The pose's distances: 25 mm squares seen from about 30 cm.
    let t = &j["views"][0]["cam_from_target"]["tvec"];
    let z = t[2].as_f64().unwrap();
    assert!(z > 0.2 && z < 0.6, "{t}");
}

#[test]
fn a_wrong_board_size_or_no_board_is_a_clear_error() {
    let set = shared().join("opencv-chessboard");
    let tmp = tempfile::tempdir().unwrap();
    let yml = tmp.path().join("calib.yml");
    let (ok, _, err) = calibrate(&set, &["--board", "10x7", "-o", yml.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("no 10x7 chessboard found in any of 13 images"),
        "{err}"
    );
    assert!(
        err.contains("left01.jpg: no 10x7 grid of corners found"),
        "{err}"
    );
    assert!(!yml.exists());
    let (ok, _, err) = calibrate(&set, &["--board", "9", "-o", yml.to_str().unwrap()]);
    assert!(!ok && err.contains("expected COLSxROWS"), "{err}");
    // Three photos cover too little of the image: calibrated, with a warning.
    let three = tmp.path().join("three");
    std::fs::create_dir(&three).unwrap();
    for n in ["left01.jpg", "left02.jpg", "left03.jpg"] {
        std::fs::copy(set.join(n), three.join(n)).unwrap();
    }
    let (ok, _, err) = calibrate(&three, &["--board", "9x6", "-o", yml.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(
        err.contains("warning: the board's corners reach only 47 % of the image"),
        "{err}"
    );
    std::fs::remove_file(&yml).unwrap();
    // Two photos are too few.
    let two = tmp.path().join("two");
    std::fs::create_dir(&two).unwrap();
    for n in ["left01.jpg", "left02.jpg"] {
        std::fs::copy(set.join(n), two.join(n)).unwrap();
    }
    let (ok, _, err) = calibrate(&two, &["--board", "9x6", "-o", yml.to_str().unwrap()]);
    assert!(
        !ok && err.contains("2 views of the target; calibration needs at least 3"),
        "{err}"
    );
}
