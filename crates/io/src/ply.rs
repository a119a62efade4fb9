//! PLY point clouds (binary little-endian, with colours).

use std::path::Path;

/// Writes coloured points as a binary little-endian PLY file (atomically).
pub fn write_ply(path: &Path, points: &[[f64; 3]], colors: &[[u8; 3]]) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(200 + points.len() * 15);
    buf.extend_from_slice(
        format!(
            "ply\nformat binary_little_endian 1.0\ncomment written by Parallax\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
            points.len()
        )
        .as_bytes(),
    );
    for (i, p) in points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&(*v as f32).to_le_bytes());
        }
        buf.extend_from_slice(colors.get(i).unwrap_or(&[255, 255, 255]));
    }
    crate::write_atomic(path, &buf)
}
