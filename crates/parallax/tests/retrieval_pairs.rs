//! `parallax reconstruct --pairs retrieval:K` on a folder that mixes three scenes
//! (strecha-quarter fountain-P11 and Herz-Jesus-P8, the Middlebury temple ring):
//! image retrieval must pick pairs within each scene, so that matching a few
//! pairs per image still gives one complete model per scene.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

/// Copies the images of `dir` into `to`, each name prefixed with `prefix`.
fn copy_images(dir: &Path, to: &Path, prefix: &str) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        if ext == "jpg" || ext == "png" {
            let name = format!("{prefix}{}", p.file_name().unwrap().to_str().unwrap());
            std::fs::copy(&p, to.join(name)).unwrap();
            n += 1;
        }
    }
    n
}

#[test]
fn retrieval_pairs_keep_three_scenes_apart() {
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let q = shared().join("strecha-quarter");
    let counts = [
        (
            "f_",
            copy_images(&q.join("fountain-P11/images"), &images, "f_"),
        ),
        (
            "h_",
            copy_images(&q.join("Herz-Jesus-P8/images"), &images, "h_"),
        ),
        (
            "t_",
            copy_images(&shared().join("middlebury/templeSparseRing"), &images, "t_"),
        ),
    ];
    assert_eq!(counts.map(|c| c.1), [11, 8, 16]);
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .args(["reconstruct", "--pairs", "retrieval:5", "-o"])
        .arg(&out)
        .arg(&images)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    // Five neighbours per image: at most 35 * 5 pairs of the 595.
    let matched = summary["pair_selection"]["pairs_matched"].as_u64().unwrap();
    assert!(matched <= 175, "{matched} pairs matched");
    assert_eq!(summary["pair_selection"]["used"], "retrieval:5");
    // One model per scene, each complete and made of that scene only.
    let mut sizes = Vec::new();
    for k in 0..3 {
        let names: Vec<String> = common::model_images(&out.join(format!("sparse/{k}")))
            .into_iter()
            .map(|m| m.name)
            .collect();
        let prefix = &names[0][..2];
        assert!(names.iter().all(|n| n.starts_with(prefix)), "{names:?}");
        let expected = counts.iter().find(|c| c.0 == prefix).unwrap().1;
        assert_eq!(names.len(), expected, "{prefix}: {names:?}");
        sizes.push(names.len());
    }
    assert_eq!(sizes, [16, 11, 8]);
    assert!(!out.join("sparse/3").exists());
}

#[test]
fn a_bad_pair_spec_is_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .args(["reconstruct", "--pairs", "retrieval:many", "-o"])
        .arg(&out)
        .arg(shared().join("strecha-quarter/Herz-Jesus-P8/images"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("--pairs retrieval:many: 'many' in 'retrieval:many' is not a number"),
        "{stderr}"
    );
    assert!(!out.exists());
}
