//! `parallax reconstruct --video`: corners tracked from frame to frame instead of
//! SIFT matched between pairs, on a rendered video with its truth, on a rendered
//! orbit whose loop the keyframes close, on the Oxford dinosaur and on five KITTI
//! frames; resuming, determinism over thread counts, unreadable frames, and frames
//! that cannot be one video.

mod common;

use std::path::{Path, PathBuf};

fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data")
        .join(rel)
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// The rendered scene as a 40-frame video (2° between frames): every frame
/// registered, the cameras within a few ten-thousandths of the path, the tracks
/// long; a second run resumes from the database without tracking or verifying
/// again, and gives the same model.
#[test]
fn a_rendered_video_is_tracked_and_reconstructed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let (ok, stdout, stderr) = common::run_parallax([
        "demo",
        "--views",
        "40",
        "--video",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    let demo: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("demo.json")).unwrap()).unwrap();
    let f = |k: &str| demo[k].as_f64().unwrap();
    eprintln!(
        "video demo: centres {:.5} of {:.2}, rotations {:.4} deg, {:.3} px",
        f("mean_center_error"),
        f("camera_extent"),
        f("mean_rotation_error_deg"),
        f("mean_reprojection_error_px")
    );
    assert_eq!(demo["registered"], 40);
    // Measured: 0.0002 of a 10.3 path, 0.023°, 0.033 px (SIFT on the same frames:
    // 0.0006, 0.048°, 0.26 px).
    assert!(f("mean_center_error") < 1e-4 * f("camera_extent"));
    assert!(f("mean_rotation_error_deg") < 0.05);
    assert!(f("mean_reprojection_error_px") < 0.1);
    let s = summary(&out);
    let v = &s["video_tracking"];
    assert_eq!(v["frames"], 40, "{v}");
    assert_eq!(v["tracked_this_run"], true, "{v}");
    assert!(v["mean_track_length"].as_f64().unwrap() > 8.0, "{v}");
    assert!(s["mean_track_length"].as_f64().unwrap() > 12.0, "{s}");
    let model = std::fs::read_to_string(out.join("sparse/0/images.txt")).unwrap();

    // Resumed: the same frames and options reuse the stored corners and pairs.
    let (ok, stdout, stderr) = common::run_parallax([
        "reconstruct",
        out.join("images").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--video",
        "--camera",
        "PINHOLE:554,554,326,236.5",
        "--cameras",
        "single",
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    let s = summary(&out);
    assert_eq!(s["video_tracking"]["tracked_this_run"], false);
    assert_eq!(s["video_tracking"]["keyframes_described_this_run"], 0);
    assert_eq!(s["pairs_verified_this_run"], 0);
    assert_eq!(
        std::fs::read_to_string(out.join("sparse/0/images.txt")).unwrap(),
        model
    );
}

/// Camera centres of a model against the truth the demo wrote (`gt/`), after a
/// similarity alignment: the mean error.
fn mean_centre_error(model: &Path, gt: &Path) -> f64 {
    let truth: std::collections::HashMap<String, nalgebra::Vector3<f64>> =
        (parallax_io::strecha::read_dir(gt).unwrap().into_iter())
            .map(|c| (c.name, c.centre))
            .collect();
    let est = common::model_images(model);
    let c: Vec<_> = est.iter().map(|m| m.centre).collect();
    let g: Vec<_> = est.iter().map(|m| truth[&m.name]).collect();
    common::mean(&common::aligned_centre_errors(&c, &g))
}

/// A rendered orbit as a 72-frame video (5° steps) comes back to its start: its
/// keyframes link the last frames to the first, and the centres come out well
/// closer to the truth than with tracks alone.
#[test]
fn an_orbit_video_is_closed_by_its_keyframes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("orbit");
    let (ok, stdout, stderr) = common::run_parallax([
        "demo",
        "--views",
        "72",
        "--orbit",
        "--video",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    let v = summary(&out)["video_tracking"].clone();
    assert!(
        v["keyframe_links_beyond_tracks"].as_u64().unwrap() > 0,
        "{v}"
    );
    let keyframes = mean_centre_error(&out.join("sparse/0"), &out.join("gt"));
    let tracks = dir.path().join("tracks");
    let (ok, stdout, stderr) = common::run_parallax([
        "reconstruct",
        out.join("images").to_str().unwrap(),
        "-o",
        tracks.to_str().unwrap(),
        "--video",
        "--video-keyframe-overlap",
        "0",
        "--camera",
        "PINHOLE:554,554,326,236.5",
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("72 of 72 images registered"), "{stdout}");
    let alone = mean_centre_error(&tracks.join("sparse/0"), &out.join("gt"));
    eprintln!(
        "orbit --video: centres {:.5} with keyframes, {:.5} with tracks alone (diameter 14)",
        keyframes, alone
    );
    // Measured: 0.00095 and 0.00247.
    assert!(keyframes < 1.5e-3, "{keyframes}");
    assert!(alone > 1.5 * keyframes, "{alone} against {keyframes}");
}

/// Five KITTI frames driving forward, tracked with the camera given: all
/// registered, the centres as close to the reference as with SIFT, and the same
/// model with one thread as with two.
#[test]
fn kitti_frames_are_tracked_the_same_on_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let mut models = Vec::new();
    for threads in ["1", "2"] {
        let out = dir.path().join(threads);
        let (ok, stdout, stderr) = common::run_parallax([
            "reconstruct",
            data("kitti-00-first5/image_0").to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--video",
            "--camera",
            "PINHOLE:718.856,718.856,607.6928,185.7157",
            "--threads",
            threads,
        ]);
        assert!(ok, "{stdout}\n{stderr}");
        assert!(stdout.contains("5 of 5 images registered"), "{stdout}");
        models.push(std::fs::read_to_string(out.join("sparse/0/images.txt")).unwrap());
    }
    assert_eq!(models[0], models[1]);
    let s = summary(&dir.path().join("1"));
    let keyframes = s["video_tracking"]["keyframes"].as_u64().unwrap();
    assert!(keyframes >= 2, "{s}");
    assert_eq!(
        s["video_tracking"]["keyframes_described_this_run"],
        keyframes
    );

    // Interrupted after tracking, before the last keyframe got its SIFT features:
    // the rerun tracks nothing, describes that keyframe alone, verifies its pairs
    // again and gives the same model.
    let db = dir.path().join("1/database.db");
    {
        // Keypoints are stored as 7 f32 (28 bytes) each; the corners come first.
        let c = rusqlite::Connection::open(&db).unwrap();
        let changed = c
            .execute(
                "UPDATE keypoints SET rows = (SELECT rows FROM frame_tracks t WHERE t.image_id = keypoints.image_id),
                    data = substr(data, 1, 28 * (SELECT rows FROM frame_tracks t WHERE t.image_id = keypoints.image_id))
                 WHERE image_id = (SELECT image_id FROM images WHERE name = '000004.png')",
                [],
            )
            .unwrap();
        assert_eq!(changed, 1);
        c.execute(
            "UPDATE descriptors SET rows = 0, data = x'' WHERE image_id = (SELECT image_id FROM images WHERE name = '000004.png')",
            [],
        )
        .unwrap();
    }
    let (ok, stdout, stderr) = common::run_parallax([
        "reconstruct",
        data("kitti-00-first5/image_0").to_str().unwrap(),
        "-o",
        dir.path().join("1").to_str().unwrap(),
        "--video",
        "--camera",
        "PINHOLE:718.856,718.856,607.6928,185.7157",
        "--threads",
        "1",
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    let s = summary(&dir.path().join("1"));
    assert_eq!(s["video_tracking"]["tracked_this_run"], false, "{s}");
    assert_eq!(
        s["video_tracking"]["keyframes_described_this_run"], 1,
        "{s}"
    );
    assert!(s["pairs_verified_this_run"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(
        std::fs::read_to_string(dir.path().join("1/sparse/0/images.txt")).unwrap(),
        models[0]
    );
    // Tracked corners have no descriptors: `match` says so instead of failing later.
    let (ok, _, stderr) = common::run_parallax(["match", "--database", db.to_str().unwrap()]);
    assert!(!ok && stderr.contains("reconstruct --video"), "{stderr}");
    // Centres against the reference, after a similarity alignment.
    let gt: Vec<nalgebra::Vector3<f64>> =
        std::fs::read_to_string(data("kitti-00-first5/poses_00_first5.txt"))
            .unwrap()
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
                nalgebra::Vector3::new(v[3], v[7], v[11])
            })
            .collect();
    let mut est = common::model_images(&dir.path().join("2/sparse/0"));
    est.sort_by(|a, b| a.name.cmp(&b.name));
    let c: Vec<_> = est.iter().map(|m| m.centre).collect();
    let mean = common::mean(&common::aligned_centre_errors(&c, &gt));
    eprintln!("kitti --video: mean centre error {:.1} mm", mean * 1e3);
    // Measured 18.1 mm (SIFT 17.8 mm): the reference and the photos disagree by
    // about that much (tests/forward_motion.rs).
    assert!(mean < 0.05, "{mean} m");
}

/// The dinosaur turntable as a video, without intrinsics: all 36 frames, though 10°
/// apart, are tracked and registered. Its tracks last two frames, so nearly every
/// frame is a keyframe, and their SIFT features close the loop: the centres lie on
/// a circle within 0.1 % of its radius (tracks alone, no keyframes: 0.122 %).
#[test]
fn the_dinosaur_is_tracked_without_intrinsics() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dino");
    let (ok, stdout, stderr) = common::run_parallax([
        "reconstruct",
        data("oxford-dinosaur/images").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--video",
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("36 of 36 images registered"), "{stdout}");
    let s = summary(&out);
    assert!(
        s["mean_reprojection_error_px"].as_f64().unwrap() < 0.3,
        "{s}"
    );
    assert_eq!(s["pair_selection"]["requested"], "video");
    let v = &s["video_tracking"];
    assert!(v["keyframes"].as_u64().unwrap() >= 18, "{v}");
    assert!(
        v["keyframe_links_beyond_tracks"].as_u64().unwrap() > 0,
        "{v}"
    );
    let model = parallax_io::colmap::read_text(&out.join("sparse/0")).unwrap();
    let id_of = |name: &str| model.images.iter().find(|im| im.name == name).unwrap().id;
    let (first, last) = (id_of("viff.000.png"), id_of("viff.035.png"));
    let closing = (model.points.iter())
        .filter(|p| p.track.iter().any(|o| o.0 == first) && p.track.iter().any(|o| o.0 == last))
        .count();
    let centres: Vec<nalgebra::Vector3<f64>> = (model.images.iter())
        .map(|im| im.cam_from_world.center())
        .collect();
    let (plane, circle) = common::circle_fit(&centres);
    eprintln!(
        "dinosaur --video: {closing} points in frames 35 and 0; plane {:.4} %, circle {:.4} %",
        plane * 100.0,
        circle * 100.0
    );
    // Measured: 561 points, 0.062 % and 0.086 %.
    assert!(closing >= 50, "{closing} points seen in frames 35 and 0");
    assert!(
        plane < 0.001 && circle < 0.001,
        "plane {plane}, circle {circle}"
    );
    // The report says how the frames were tracked and linked.
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        report.contains("video tracking</th><td>36 frames")
            && report.contains("keyframe pairs linked beyond the tracks"),
        "{report}"
    );
}

/// A frame that cannot be read is a gap that tracking bridges: the other frames are
/// registered, and a rerun resumes without tracking again (the frame is still
/// unreadable, as it was when the frames were tracked).
#[test]
fn an_unreadable_frame_is_bridged_and_the_rerun_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let names = [
        "000000.png",
        "000001.png",
        "000002.png",
        "000003.png",
        "000004.png",
    ];
    let frames = common::copy_images(&data("kitti-00-first5/image_0"), &names, dir.path());
    std::fs::write(frames.join("000002b.png"), b"not a PNG").unwrap();
    let out = dir.path().join("out");
    let run = || {
        common::run_parallax([
            "reconstruct",
            frames.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--video",
            "--camera",
            "PINHOLE:718.856,718.856,607.6928,185.7157",
        ])
    };
    let (ok, stdout, stderr) = run();
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("5 of 5 images registered"), "{stdout}");
    assert!(stderr.contains("000002b.png"), "{stderr}");
    let model = std::fs::read_to_string(out.join("sparse/0/images.txt")).unwrap();
    let (ok, stdout, stderr) = run();
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stderr.contains("000002b.png"), "{stderr}");
    let s = summary(&out);
    assert_eq!(s["video_tracking"]["tracked_this_run"], false, "{s}");
    assert_eq!(s["pairs_verified_this_run"], 0, "{s}");
    assert_eq!(
        std::fs::read_to_string(out.join("sparse/0/images.txt")).unwrap(),
        model
    );
}

/// Frames of two sizes are not one video: the error names the frame and both
/// sizes, and no summary is written.
#[test]
fn frames_of_another_size_are_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    for (name, w, h) in [
        ("f0.png", 64u32, 48u32),
        ("f1.png", 64, 48),
        ("f2.png", 48, 64),
    ] {
        let img =
            image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 7 + y * 13) % 251) as u8]));
        img.save(frames.join(name)).unwrap();
    }
    let out = dir.path().join("out");
    let (ok, stdout, stderr) = common::run_parallax([
        "reconstruct",
        frames.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--video",
    ]);
    assert!(!ok, "{stdout}");
    assert!(
        stderr.contains("f2.png") && stderr.contains("48x64") && stderr.contains("64x48"),
        "{stderr}"
    );
    assert!(!out.join("summary.json").exists());
    // `--pairs` does not apply to a video.
    let (ok, _, stderr) = common::run_parallax([
        "reconstruct",
        frames.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--video",
        "--pairs",
        "exhaustive",
    ]);
    assert!(!ok && stderr.contains("--pairs"), "{stderr}");
}
