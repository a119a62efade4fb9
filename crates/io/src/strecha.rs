//! Strecha et al. (CVPR 2008) ground-truth cameras: `NAME.camera` files holding
//! K (3 rows), radial distortion (1 row), R camera-to-world (3 rows), the centre C
//! (1 row) and `width height`; a world point projects as `x ~ K Rᵀ (X − C)`.

use nalgebra::{Matrix3, Vector3};
use std::path::Path;

#[derive(Clone, Debug)]
pub struct GroundTruthCamera {
    /// Image file name the camera belongs to (`0000.jpg` for `0000.jpg.camera`).
    pub name: String,
    pub k: Matrix3<f64>,
    pub world_from_cam_rotation: Matrix3<f64>,
    pub centre: Vector3<f64>,
    pub width: u32,
    pub height: u32,
}

/// Reads one `.camera` file; the error names the file and what is wrong.
pub fn read_camera(path: &Path) -> Result<GroundTruthCamera, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse::<f64>()).collect())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{}: not a table of numbers", path.display()))?;
    let ok = rows.len() >= 9 && rows[..8].iter().all(|r| r.len() == 3) && rows[8].len() >= 2;
    if !ok {
        return Err(format!(
            "{}: expected 3 rows of K, 1 of distortion, 3 of R, 1 of C and 'width height'",
            path.display()
        ));
    }
    let m = |r0: usize| Matrix3::from_fn(|i, j| rows[r0 + i][j]);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().trim_end_matches(".camera").to_string())
        .unwrap_or_default();
    Ok(GroundTruthCamera {
        name,
        k: m(0),
        world_from_cam_rotation: m(4),
        centre: Vector3::new(rows[7][0], rows[7][1], rows[7][2]),
        width: rows[8][0] as u32,
        height: rows[8][1] as u32,
    })
}

/// The text of a `.camera` file (no distortion), which [`read_camera`] reads back
/// to the last digit (Rust's shortest round-trip formatting).
pub fn camera_text(cam: &GroundTruthCamera) -> String {
    let mut t = String::new();
    let row = |t: &mut String, v: [f64; 3]| t.push_str(&format!("{} {} {}\n", v[0], v[1], v[2]));
    for i in 0..3 {
        row(&mut t, [cam.k[(i, 0)], cam.k[(i, 1)], cam.k[(i, 2)]]);
    }
    row(&mut t, [0.0; 3]);
    let r = &cam.world_from_cam_rotation;
    for i in 0..3 {
        row(&mut t, [r[(i, 0)], r[(i, 1)], r[(i, 2)]]);
    }
    row(&mut t, [cam.centre.x, cam.centre.y, cam.centre.z]);
    t.push_str(&format!("{} {}\n", cam.width, cam.height));
    t
}

/// Writes `dir/NAME.camera` for each camera (atomically, file by file), and
/// `K.txt` beside `dir` when all cameras share one K, as the Strecha sets do.
pub fn write_dir(dir: &Path, cameras: &[GroundTruthCamera]) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    for cam in cameras {
        let path = dir.join(format!("{}.camera", cam.name));
        crate::write_atomic(&path, camera_text(cam).as_bytes())
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if let Some(first) = cameras.first() {
        if cameras.iter().all(|c| c.k == first.k) {
            let k = &first.k;
            let text: String = (0..3)
                .map(|i| format!("{} {} {}\n", k[(i, 0)], k[(i, 1)], k[(i, 2)]))
                .collect();
            let path = dir.parent().unwrap_or(Path::new(".")).join("K.txt");
            crate::write_atomic(&path, text.as_bytes())
                .map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    Ok(())
}

/// Reads every `*.camera` file of a folder and its subfolders (walked as image
/// folders are, [`crate::scan_image_folder`]), sorted by name; a camera in a
/// subfolder is named by its path relative to `dir` ([`crate::image_name`]:
/// `a/0000.jpg` for `dir/a/0000.jpg.camera`).
pub fn read_dir(dir: &Path) -> Result<Vec<GroundTruthCamera>, String> {
    let folder = crate::scan_image_folder(dir).map_err(|e| e.to_string())?;
    let paths: Vec<_> = (folder.others.iter())
        .filter(|p| p.extension().is_some_and(|e| e == "camera"))
        .collect();
    if paths.is_empty() {
        return Err(format!(
            "{}: no .camera files (Strecha format)",
            dir.display()
        ));
    }
    paths
        .iter()
        .map(|p| {
            let mut cam = read_camera(p)?;
            cam.name = crate::image_name(dir, p)
                .trim_end_matches(".camera")
                .to_string();
            Ok(cam)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAMERA: &str = "2759.48 0 1520.69\n0 2764.16 1006.81\n0 0 1\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 2 3\n3072 2048\n";

    #[test]
    fn written_cameras_read_back_exactly() {
        let tmp = tempfile::tempdir().unwrap();
        let r = nalgebra::Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner();
        let cam = |name: &str, c: f64| GroundTruthCamera {
            name: name.to_string(),
            k: Matrix3::new(554.0, 0.0, 325.5, 0.0, 553.25, 236.0, 0.0, 0.0, 1.0),
            world_from_cam_rotation: r,
            centre: Vector3::new(c, -1.0 / 3.0, 1e-9),
            width: 640,
            height: 480,
        };
        let cams = [cam("view_000.png", 0.1), cam("view_001.png", 2.0 / 7.0)];
        write_dir(&tmp.path().join("gt"), &cams).unwrap();
        let back = read_dir(&tmp.path().join("gt")).unwrap();
        assert_eq!(back.len(), 2);
        for (a, b) in cams.iter().zip(&back) {
            assert_eq!(a.name, b.name);
            assert_eq!(a.k, b.k);
            assert_eq!(a.world_from_cam_rotation, b.world_from_cam_rotation);
            assert_eq!(a.centre, b.centre);
            assert_eq!((a.width, a.height), (b.width, b.height));
        }
        let k = std::fs::read_to_string(tmp.path().join("K.txt")).unwrap();
        assert_eq!(k, "554 0 325.5\n0 553.25 236\n0 0 1\n");
    }

    #[test]
    fn cameras_in_subfolders_are_named_by_relative_path() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(tmp.path().join("a/b")).unwrap();
        std::fs::create_dir_all(tmp.path().join(".hidden")).unwrap();
        for f in [
            "0000.jpg.camera",
            "a/0001.jpg.camera",
            "a/b/0002.jpg.camera",
            ".hidden/9.jpg.camera",
        ] {
            std::fs::write(tmp.path().join(f), CAMERA).unwrap();
        }
        std::fs::write(tmp.path().join("a/notes.txt"), "x").unwrap();
        let names: Vec<String> = read_dir(tmp.path())
            .unwrap()
            .into_iter()
            .map(|c| c.name)
            .collect();
        assert_eq!(names, ["0000.jpg", "a/0001.jpg", "a/b/0002.jpg"]);
        let c = read_camera(&tmp.path().join("a/0001.jpg.camera")).unwrap();
        assert_eq!(c.centre, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!((c.width, c.height), (3072, 2048));
        // A bad file is named.
        std::fs::write(tmp.path().join("a/bad.jpg.camera"), "1 2\n").unwrap();
        let err = read_dir(tmp.path()).unwrap_err();
        assert!(err.contains("bad.jpg.camera"), "{err}");
    }
}
