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
