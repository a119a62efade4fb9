//! Input and output: image decoding and EXIF, the embedded SQLite store of
//! features, matches and verified two-view geometries, and export formats.
//! Algorithms never read files; this crate is where files are read and written.

pub mod bal;
pub mod camera_file;
pub mod colmap;
pub mod exif;
pub mod gltf;
pub mod images;
pub mod jpeg;
pub mod nerfstudio;
pub mod ply;
pub mod store;
pub mod strecha;
pub mod vrml;

pub use exif::ExifInfo;
pub use images::{
    image_name, image_size, is_image_path, list_images, load_gray, load_rgb, save_gray_png,
    scan_image_folder, ImageError, ImageFolder, RgbImage,
};
pub use store::{pair_id, Database, StoreError, TwoViewRecord};

/// What identifies a file's image content when a run resumes: the CRC-32 of its
/// bytes and their count, as `"SIZE:CRC"`. A photo replaced under the same name
/// (frames extracted again at another rate, a re-exported image) then has its
/// features extracted again instead of reusing the old ones, and a copied folder
/// keeps its work. In a JPEG the metadata segments (APP1: EXIF and XMP, APP13: IPTC,
/// comments) are left out, so that mending a photo's EXIF keeps its features.
pub fn file_fingerprint(path: &std::path::Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path)?;
    let mut hasher = crc32fast::Hasher::new();
    let mut size = 0usize;
    let mut add = |part: &[u8]| {
        hasher.update(part);
        size += part.len();
    };
    let mut head = Vec::with_capacity(2);
    (&mut file).take(2).read_to_end(&mut head)?;
    if head == [0xFF, 0xD8] {
        // A JPEG is read whole, to find its segments.
        let mut bytes = head;
        file.read_to_end(&mut bytes)?;
        match jpeg::without_metadata(&bytes) {
            Some(parts) => parts.into_iter().for_each(&mut add),
            None => add(&bytes),
        }
    } else {
        // Anything else in pieces, so that a large TIFF is never held whole.
        add(&head);
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let k = file.read(&mut buf)?;
            if k == 0 {
                break;
            }
            add(&buf[..k]);
        }
    }
    Ok(format!("{size}:{:08x}", hasher.finalize()))
}

/// The hidden temporary file beside `path` that [`write_atomic`] writes before
/// renaming it (for outputs written as a stream, then renamed the same way).
pub fn temporary_path(path: &std::path::Path) -> std::io::Result<std::path::PathBuf> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other(format!("{} is not a file path", path.display())))?;
    Ok(dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Writes `contents` to `path` through a temporary file and a rename, so that a
/// reader never sees a half-written file.
pub fn write_atomic(path: &std::path::Path, contents: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = temporary_path(path)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A JPEG's marker structure (not decodable, which the fingerprint never does):
    /// SOI, APP0, an optional APP1, DQT, SOS with "scan data", EOI.
    fn jpeg(app1: Option<&[u8]>, scan: &[u8]) -> Vec<u8> {
        let segment = |marker: u8, body: &[u8]| {
            let mut v = vec![0xFF, marker];
            v.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
            v.extend_from_slice(body);
            v
        };
        let mut b = vec![0xFF, 0xD8];
        b.extend(segment(0xE0, b"JFIF\0\x01\x02"));
        if let Some(a) = app1 {
            b.extend(segment(0xE1, a));
        }
        b.extend(segment(0xDB, &[0; 65]));
        b.extend(segment(0xDA, &[1, 1, 0, 0, 63, 0]));
        b.extend_from_slice(scan);
        b.extend_from_slice(&[0xFF, 0xD9]);
        b
    }

    #[test]
    fn fingerprints_follow_the_image_not_its_metadata() {
        let tmp = tempfile::tempdir().unwrap();
        let print = |name: &str, bytes: &[u8]| {
            let p = tmp.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            file_fingerprint(&p).unwrap()
        };
        let plain = print("a.jpg", &jpeg(None, b"scan data"));
        // EXIF spliced in (or changed): the same image.
        assert_eq!(
            print("b.jpg", &jpeg(Some(b"Exif\0\0MM"), b"scan data")),
            plain
        );
        assert_eq!(
            print("c.jpg", &jpeg(Some(b"Exif\0\0II"), b"scan data")),
            plain
        );
        // Other scan data, or other tables: another image.
        assert_ne!(print("d.jpg", &jpeg(None, b"scan dbta")), plain);
        let mut tables = jpeg(None, b"scan data");
        tables[30] = 7;
        assert_ne!(print("e.jpg", &tables), plain);
        // Not a JPEG (or one whose markers do not parse): all its bytes count.
        let png = print("f.png", b"\x89PNG\r\n\x1a\n0123");
        assert_ne!(print("g.png", b"\x89PNG\r\n\x1a\n0124"), png);
        assert_eq!(
            png,
            format!("12:{:08x}", crc32fast::hash(b"\x89PNG\r\n\x1a\n0123"))
        );
        assert_ne!(
            print("h.jpg", b"\xFF\xD8\xFF\xE1\xFF\xFF"),
            print("i.jpg", b"\xFF\xD8\xFF\xE1\xFF\xFE")
        );
    }
}
