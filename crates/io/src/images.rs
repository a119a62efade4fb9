//! Image decoding: JPEG straight to luma with zune-jpeg; PNG (8/16-bit, grey or
//! colour), TIFF (8/16-bit), BMP, PGM/PPM and WebP through the `image` crate.

use parallax_features::GrayImage;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot decode {path}: {why}")]
    Decode { path: PathBuf, why: String },
    #[error("{path}: the JPEG data ends before the image does (a truncated or partly copied file); copy it again, or leave it out")]
    Truncated { path: PathBuf },
    #[error("{path}: image is empty ({width}x{height})")]
    Empty {
        path: PathBuf,
        width: usize,
        height: usize,
    },
}

/// An 8-bit RGB image, row-major.
#[derive(Clone, Debug)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[u8; 3]>,
}

impl RgbImage {
    /// The colour at Parallax pixel coordinates (nearest pixel, clamped).
    pub fn color_at(&self, x: f64, y: f64) -> [u8; 3] {
        let xi = (x.floor().max(0.0) as usize).min(self.width.saturating_sub(1));
        let yi = (y.floor().max(0.0) as usize).min(self.height.saturating_sub(1));
        self.data[yi * self.width + xi]
    }
}

/// True for file names Parallax reads as images.
pub fn is_image_path(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("jpg" | "jpeg" | "png" | "tif" | "tiff" | "bmp" | "pgm" | "ppm" | "webp")
    )
}

/// The files of an image folder: its images and the other files it holds,
/// subfolders included, each sorted by [`image_name`] (deterministic order).
#[derive(Clone, Debug, Default)]
pub struct ImageFolder {
    pub images: Vec<PathBuf>,
    /// Files that are not images by their extension (hidden ones left out).
    pub others: Vec<PathBuf>,
}

/// Walks an image folder and its subfolders, as COLMAP does. Hidden files and
/// folders are left out, and so are folders that hold a reconstruction (a
/// `database.db` file or a `sparse` folder: the output of `parallax reconstruct`,
/// `parallax undistort` or COLMAP placed inside the image folder), whose images
/// are copies.
pub fn scan_image_folder(dir: &Path) -> std::io::Result<ImageFolder> {
    fn walk(
        d: &Path,
        top: bool,
        seen: &mut std::collections::HashSet<PathBuf>,
        out: &mut ImageFolder,
    ) -> std::io::Result<()> {
        if !top && (d.join("database.db").is_file() || d.join("sparse").is_dir()) {
            return Ok(());
        }
        let named =
            |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", d.display()));
        // Linked folders are followed once: a link back up would loop.
        if !seen.insert(std::fs::canonicalize(d).map_err(named)?) {
            return Ok(());
        }
        for e in std::fs::read_dir(d).map_err(named)? {
            let p = e.map_err(named)?.path();
            if p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
            {
                continue;
            }
            if p.is_dir() {
                walk(&p, false, seen, out)?;
            } else if p.is_file() {
                if is_image_path(&p) {
                    out.images.push(p);
                } else {
                    out.others.push(p);
                }
            }
        }
        Ok(())
    }
    let mut f = ImageFolder::default();
    walk(dir, true, &mut Default::default(), &mut f)?;
    f.images.sort_by_cached_key(|p| image_name(dir, p));
    f.others.sort_by_cached_key(|p| image_name(dir, p));
    Ok(f)
}

/// The image files of a folder and its subfolders ([`scan_image_folder`]).
pub fn list_images(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    Ok(scan_image_folder(dir)?.images)
}

/// An image's name: its path relative to the image folder, with `/` between
/// folders (COLMAP's convention), e.g. `0001.jpg` or `flight2/0001.jpg`.
pub fn image_name(dir: &Path, path: &Path) -> String {
    let rel = path.strip_prefix(dir).unwrap_or(path);
    rel.components()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}

fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.len() > 3 && bytes[0] == 0xFF && bytes[1] == 0xD8
}

/// Width and height from the file's header, without decoding it.
pub fn image_size(path: &Path) -> Option<(usize, usize)> {
    image::image_dimensions(path)
        .ok()
        .map(|(w, h)| (w as usize, h as usize))
}

/// Decodes an image to grey intensities in [0, 1].
pub fn load_gray(path: &Path) -> Result<GrayImage, ImageError> {
    let bytes = std::fs::read(path).map_err(|source| ImageError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let decode_err = |why: String| ImageError::Decode {
        path: path.to_path_buf(),
        why,
    };
    if is_jpeg(&bytes) && crate::jpeg::ends_early(&bytes) {
        return Err(ImageError::Truncated {
            path: path.to_path_buf(),
        });
    }
    // JPEGs decode straight to grey (zune-jpeg keeps the Y channel); those it cannot
    // give as grey (CMYK, YCCK from print workflows) go through colour below.
    let img = match is_jpeg(&bytes).then(|| decode_jpeg_luma(&bytes)) {
        Some(Ok(img)) => img,
        grey => {
            let dynimg = image::load_from_memory(&bytes).map_err(|e| {
                // One line, and the colour decoder's reason alone where it only
                // repeats the first.
                let colour = e.to_string().trim().to_string();
                decode_err(match &grey {
                    Some(Err(first)) if !colour.contains(first.trim()) => {
                        format!("{}; as colour: {colour}", first.trim())
                    }
                    _ => colour,
                })
            })?;
            let luma = dynimg.to_luma32f();
            let (w, h) = (luma.width() as usize, luma.height() as usize);
            GrayImage::from_data(w, h, luma.into_raw()).expect("size matches")
        }
    };
    if img.width == 0 || img.height == 0 {
        return Err(ImageError::Empty {
            path: path.to_path_buf(),
            width: img.width,
            height: img.height,
        });
    }
    Ok(img)
}

/// A JPEG's luma channel in [0, 1], or why zune-jpeg cannot give it.
fn decode_jpeg_luma(bytes: &[u8]) -> Result<GrayImage, String> {
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
    let mut dec =
        zune_jpeg::JpegDecoder::new_with_options(zune_core::bytestream::ZCursor::new(bytes), opts);
    let px = dec.decode().map_err(|e| format!("{e:?}"))?;
    let info = dec.info().ok_or("no image information")?;
    let (w, h) = (info.width as usize, info.height as usize);
    if px.len() != w * h {
        return Err(format!("decoder returned {} values for {w}x{h}", px.len()));
    }
    let data = px.iter().map(|&v| v as f32 * (1.0 / 255.0)).collect();
    Ok(GrayImage::from_data(w, h, data).expect("size checked"))
}

/// Decodes an image to 8-bit RGB (for colouring points).
pub fn load_rgb(path: &Path) -> Result<RgbImage, ImageError> {
    let bytes = std::fs::read(path).map_err(|source| ImageError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let img = image::load_from_memory(&bytes)
        .map_err(|e| ImageError::Decode {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = img.pixels().map(|p| p.0).collect();
    Ok(RgbImage {
        width: w,
        height: h,
        data,
    })
}

/// Writes grey intensities in [0, 1] as an 8-bit PNG (atomically).
pub fn save_gray_png(
    path: &Path,
    width: usize,
    height: usize,
    data: &[f32],
) -> std::io::Result<()> {
    let px: Vec<u8> = data
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let img = image::GrayImage::from_raw(width as u32, height as u32, px).ok_or_else(|| {
        std::io::Error::other(format!(
            "{}: {} values for {width}x{height}",
            path.display(),
            data.len()
        ))
    })?;
    let mut buf = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageLuma8(img)
        .write_to(&mut buf, image::ImageFormat::Png)
        .map_err(std::io::Error::other)?;
    crate::write_atomic(path, buf.get_ref())
}

impl RgbImage {
    /// A box-filtered copy whose longer side is at most `max_side` pixels.
    pub fn thumbnail(&self, max_side: usize) -> RgbImage {
        let long = self.width.max(self.height).max(1);
        let f = long.div_ceil(max_side.max(1)).max(1);
        let (w, h) = (self.width.div_ceil(f), self.height.div_ceil(f));
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let mut s = [0u32; 3];
                let mut n = 0u32;
                for yy in y * f..((y + 1) * f).min(self.height) {
                    for xx in x * f..((x + 1) * f).min(self.width) {
                        let p = self.data[yy * self.width + xx];
                        for k in 0..3 {
                            s[k] += p[k] as u32;
                        }
                        n += 1;
                    }
                }
                data.push(std::array::from_fn(|k| (s[k] / n.max(1)) as u8));
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Encodes in the format that `path`'s extension names (JPEG at `jpeg_quality`,
    /// PNG, TIFF, BMP, PPM, lossless WebP); an error names the file when the
    /// extension is unknown.
    pub fn encode_for(&self, path: &Path, jpeg_quality: u8) -> Result<Vec<u8>, ImageError> {
        let format = image::ImageFormat::from_path(path).map_err(|e| ImageError::Decode {
            path: path.to_path_buf(),
            why: format!("no image format for this file name ({e})"),
        })?;
        if format == image::ImageFormat::Jpeg {
            return Ok(self.to_jpeg(jpeg_quality));
        }
        let raw: Vec<u8> = self.data.iter().flatten().copied().collect();
        let img = image::RgbImage::from_raw(self.width as u32, self.height as u32, raw)
            .ok_or_else(|| ImageError::Empty {
                path: path.to_path_buf(),
                width: self.width,
                height: self.height,
            })?;
        let mut buf = std::io::Cursor::new(Vec::new());
        image::DynamicImage::ImageRgb8(img)
            .write_to(&mut buf, format)
            .map_err(|e| ImageError::Decode {
                path: path.to_path_buf(),
                why: format!("cannot encode: {e}"),
            })?;
        Ok(buf.into_inner())
    }

    /// JPEG encoding at `quality` (1–100).
    pub fn to_jpeg(&self, quality: u8) -> Vec<u8> {
        let mut out = Vec::new();
        let raw: Vec<u8> = self.data.iter().flatten().copied().collect();
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
        // Encoding a well-formed in-memory buffer cannot fail.
        let _ = enc.encode(
            &raw,
            self.width as u32,
            self.height as u32,
            image::ExtendedColorType::Rgb8,
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 37x23 colour gradient, red along x, green along y, blue constant.
    fn gradient() -> image::RgbImage {
        image::RgbImage::from_fn(37, 23, |x, y| {
            image::Rgb([(x * 6) as u8, (y * 10) as u8, 90])
        })
    }

    /// A truncated JPEG fails both decoders; the error names the file, on one line,
    /// without the same reason twice.
    #[test]
    fn a_broken_jpeg_is_named_on_one_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.jpg");
        std::fs::write(&path, b"\xFF\xD8\xFF garbage").unwrap();
        let msg = load_gray(&path).unwrap_err().to_string();
        assert!(msg.contains("broken.jpg"), "{msg}");
        assert_eq!(msg.lines().count(), 1, "{msg:?}");
        assert!(!msg.contains("as colour"), "{msg}");
    }

    /// A JPEG cut short anywhere is refused with a reason naming the file, where
    /// the decoder would fill its missing rows with grey; whole ones pass: baseline,
    /// progressive with restart markers, CMYK, grey, with an embedded thumbnail,
    /// with data after the end marker (a motion photo's video), and the photos of
    /// the shared sets.
    #[test]
    fn a_truncated_jpeg_is_refused_and_whole_ones_are_not() {
        let dir = tempfile::tempdir().unwrap();
        let main = dir.path().join("main.jpg");
        image::DynamicImage::ImageRgb8(gradient())
            .save(&main)
            .unwrap();
        let testdata = concat!(env!("CARGO_MANIFEST_DIR"), "/testdata");
        let mut whole: Vec<Vec<u8>> = [
            "gradient-progressive.jpg",
            "gradient-cmyk.jpg",
            "gradient-grey.jpg",
        ]
        .iter()
        .map(|f| std::fs::read(Path::new(testdata).join(f)).unwrap())
        .collect();
        let baseline = std::fs::read(&main).unwrap();
        // An EXIF segment holding a thumbnail (a whole JPEG) after SOI.
        let thumb = whole[0].clone();
        let mut app1 = b"Exif\0\0".to_vec();
        app1.extend_from_slice(&thumb);
        let mut with_thumb = vec![0xFF, 0xD8, 0xFF, 0xE1];
        with_thumb.extend_from_slice(&((app1.len() + 2) as u16).to_be_bytes());
        with_thumb.extend_from_slice(&app1);
        with_thumb.extend_from_slice(&baseline[2..]);
        let mut trailing = baseline.clone();
        trailing.extend_from_slice(&[0xFF, 0xDA, 0x00, 0x08, 1, 2, 3, 0xFF, 0xC4, 9]);
        whole.extend([baseline.clone(), with_thumb.clone(), trailing]);
        for (k, bytes) in whole.iter().enumerate() {
            assert!(
                !crate::jpeg::ends_early(bytes),
                "whole JPEG {k} taken as truncated"
            );
        }
        for bytes in [&baseline, &whole[0], &with_thumb] {
            for cut in 4..bytes.len() {
                assert!(
                    crate::jpeg::ends_early(&bytes[..cut]),
                    "cut at {cut} of {}",
                    bytes.len()
                );
            }
        }
        let cut = dir.path().join("cut.jpg");
        std::fs::write(&cut, &baseline[..baseline.len() * 2 / 3]).unwrap();
        let msg = load_gray(&cut).unwrap_err().to_string();
        assert!(
            msg.contains("cut.jpg") && msg.contains("truncated"),
            "{msg}"
        );
        let progressive = dir.path().join("p.jpg");
        std::fs::write(&progressive, &whole[0]).unwrap();
        assert_eq!(load_gray(&progressive).unwrap().width, 37);
        let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
        let mut photos = 0;
        for set in [
            "strecha/fountain-P11",
            "strecha/Herz-Jesus-P8",
            "strecha-quarter/fountain-P11",
        ] {
            for p in list_images(&shared.join(set).join("images")).unwrap() {
                assert!(
                    !crate::jpeg::ends_early(&std::fs::read(&p).unwrap()),
                    "{p:?}"
                );
                photos += 1;
            }
        }
        assert_eq!(photos, 30);
    }

    /// Every extension `is_image_path` accepts decodes, to grey and to colour, at
    /// 8 bits and (PNG, TIFF) 16 bits, and the folder listing finds them whatever
    /// the case of the extension.
    #[test]
    fn every_listed_format_decodes() {
        let dir = tempfile::tempdir().unwrap();
        let rgb = image::DynamicImage::ImageRgb8(gradient());
        let wide = image::DynamicImage::ImageRgb16(rgb.to_rgb16());
        let files: Vec<(&str, &image::DynamicImage)> = vec![
            ("a.png", &rgb),
            ("b16.png", &wide),
            ("c.tif", &rgb),
            ("d16.TIFF", &wide),
            ("e.bmp", &rgb),
            ("f.ppm", &rgb),
            ("h.webp", &rgb),
            ("i.JPG", &rgb),
        ];
        for (name, img) in &files {
            let path = dir.path().join(name);
            let format = image::ImageFormat::from_path(&path).unwrap();
            img.save_with_format(&path, format).unwrap();
        }
        let grey = image::DynamicImage::ImageLuma8(rgb.to_luma8());
        grey.save(dir.path().join("g.pgm")).unwrap();
        // The same gradient as a CMYK JPEG (made by Pillow; print workflows write
        // them), which zune-jpeg cannot give as grey directly.
        let cmyk = concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/gradient-cmyk.jpg");
        std::fs::copy(cmyk, dir.path().join("j-cmyk.jpeg")).unwrap();
        let listed = list_images(dir.path()).unwrap();
        assert_eq!(listed.len(), files.len() + 2, "{listed:?}");
        // Rec. 709 luma of (6x, 10y, 90) at (20, 11): what `to_luma32f` gives.
        let luma = (0.2126 * 120.0 + 0.7152 * 110.0 + 0.0722 * 90.0) / 255.0;
        for path in &listed {
            let g = load_gray(path).unwrap();
            assert_eq!((g.width, g.height), (37, 23), "{path:?}");
            let v = g.data[11 * 37 + 20] as f64;
            let ext = path.extension().unwrap().to_string_lossy().to_lowercase();
            let lossy = ext == "jpg" || ext == "jpeg";
            let tol = if lossy { 0.03 } else { 0.005 };
            assert!((v - luma).abs() < tol, "{path:?}: {v} vs {luma}");
            let c = load_rgb(path).unwrap();
            assert_eq!((c.width, c.height), (37, 23), "{path:?}");
            if !lossy && !path.to_string_lossy().ends_with("g.pgm") {
                assert_eq!(c.color_at(20.5, 11.5), [120, 110, 90], "{path:?}");
            }
        }
    }

    /// Subfolders are walked and name their images by relative path; hidden entries
    /// and folders holding a reconstruction are left out.
    #[test]
    fn subfolders_are_walked() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for sub in ["b", "a/deeper", ".hidden", "out/sparse", "old"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        for f in [
            "2.jpg",
            "b/1.png",
            "a/deeper/3.tif",
            ".hidden/4.jpg",
            ".5.jpg",
            "out/6.jpg",
            "old/database.db",
            "old/7.jpg",
            "notes.txt",
        ] {
            std::fs::write(d.join(f), b"x").unwrap();
        }
        // A link back up to the folder itself is not walked again.
        #[cfg(unix)]
        std::os::unix::fs::symlink(d, d.join("a/loop")).unwrap();
        let f = scan_image_folder(d).unwrap();
        let names: Vec<String> = f.images.iter().map(|p| image_name(d, p)).collect();
        assert_eq!(names, ["2.jpg", "a/deeper/3.tif", "b/1.png"]);
        let others: Vec<String> = f.others.iter().map(|p| image_name(d, p)).collect();
        assert_eq!(others, ["notes.txt"]);
    }

    /// Undistorted images are written in the format their name says and read back.
    #[test]
    fn encodes_every_output_format() {
        let dir = tempfile::tempdir().unwrap();
        let g = gradient();
        let img = RgbImage {
            width: 37,
            height: 23,
            data: g.pixels().map(|p| p.0).collect(),
        };
        for name in ["a.png", "b.tif", "c.bmp", "d.ppm", "e.webp", "f.jpg"] {
            let path = dir.path().join(name);
            std::fs::write(&path, img.encode_for(&path, 95).unwrap()).unwrap();
            let back = load_rgb(&path).unwrap();
            let c = back.color_at(20.5, 11.5);
            let tol = if name.ends_with("jpg") { 8 } else { 0 };
            for k in 0..3 {
                assert!(
                    (c[k] as i32 - [120, 110, 90][k]).abs() <= tol,
                    "{name}: {c:?}"
                );
            }
        }
        let err = img.encode_for(Path::new("x.unknown"), 95).unwrap_err();
        assert!(err.to_string().contains("x.unknown"), "{err}");
    }
}
