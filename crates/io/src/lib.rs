//! Input and output: image decoding and EXIF, the embedded SQLite store of
//! features, matches and verified two-view geometries, and export formats.
//! Algorithms never read files; this crate is where files are read and written.

pub mod bal;
pub mod colmap;
pub mod exif;
pub mod gltf;
pub mod images;
pub mod nerfstudio;
pub mod ply;
pub mod store;
pub mod strecha;

pub use exif::ExifInfo;
pub use images::{
    image_name, image_size, is_image_path, list_images, load_gray, load_rgb, save_gray_png,
    scan_image_folder, ImageError, ImageFolder, RgbImage,
};
pub use store::{pair_id, Database, StoreError, TwoViewRecord};

/// What identifies a file's content when a run resumes: its size and the CRC-32
/// of its bytes, as `"SIZE:CRC"`. A photo replaced under the same name (frames
/// extracted again at another rate, a re-exported image) then has its features
/// extracted again instead of reusing the old ones; a copied folder keeps its work.
pub fn file_fingerprint(path: &std::path::Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path)?;
    let mut hasher = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut size: u64 = 0;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        size += n as u64;
    }
    Ok(format!("{size}:{:08x}", hasher.finalize()))
}

/// Writes `contents` to `path` through a temporary file and a rename, so that a
/// reader never sees a half-written file.
pub fn write_atomic(path: &std::path::Path, contents: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other(format!("{} is not a file path", path.display())))?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
