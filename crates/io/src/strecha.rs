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

/// Reads every `*.camera` file of a folder, sorted by name.
pub fn read_dir(dir: &Path) -> Result<Vec<GroundTruthCamera>, String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut paths: Vec<_> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "camera"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(format!(
            "{}: no .camera files (Strecha format)",
            dir.display()
        ));
    }
    paths.iter().map(|p| read_camera(p)).collect()
}
