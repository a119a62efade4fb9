//! Feature extraction from an image file: decode, optional downscale, SIFT, and
//! keypoints back in the original image's pixels.

use anyhow::{bail, Result};
use parallax_features::{extract_sift, Features, GrayImage, SiftOptions};
use std::path::Path;

/// Extraction settings shared by `features`, `match` and `two-view`.
#[derive(Clone, Debug)]
pub struct ExtractOptions {
    pub max_image_size: usize,
    pub sift: SiftOptions,
}

impl ExtractOptions {
    /// A fingerprint stored with the features, so that a rerun with other
    /// settings re-extracts instead of reusing stale features.
    pub fn fingerprint(&self) -> String {
        let s = &self.sift;
        format!(
            "sift-v1 max_image_size={} max_features={} first_octave={:?} octave_resolution={} peak={} edge={} orientations={} root={}",
            self.max_image_size, s.max_features, s.first_octave, s.octave_resolution, s.peak_threshold, s.edge_threshold, s.max_orientations, s.root_sift
        )
    }
}

pub struct Extracted {
    pub width: usize,
    pub height: usize,
    pub features: Features,
    pub decode_ms: f64,
    pub extract_ms: f64,
}

/// Decodes and extracts; a flat image is an error naming the file.
pub fn extract_file(path: &Path, opt: &ExtractOptions) -> Result<Extracted> {
    let t0 = std::time::Instant::now();
    let img = parallax_io::load_gray(path)?;
    let decode_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = std::time::Instant::now();
    let features = extract_from(&img, opt);
    if img.std_dev() < 1e-3 {
        bail!(
            "{}: the image has no texture (flat intensities), so it has no features",
            path.display()
        );
    }
    Ok(Extracted {
        width: img.width,
        height: img.height,
        features,
        decode_ms,
        extract_ms: t1.elapsed().as_secs_f64() * 1e3,
    })
}

/// SIFT on an image, downscaled first when it exceeds `max_image_size`;
/// keypoints are reported in the original pixels.
pub fn extract_from(img: &GrayImage, opt: &ExtractOptions) -> Features {
    let (small, sx, sy) = img.downscale_to(opt.max_image_size);
    let mut f = extract_sift(&small, &opt.sift);
    if sx != 1.0 || sy != 1.0 {
        for k in f.keypoints.iter_mut() {
            k.x = (k.x as f64 * sx) as f32;
            k.y = (k.y as f64 * sy) as f32;
            k.scale = (k.scale as f64 * sx.max(sy)) as f32;
        }
    }
    f
}

/// Keypoint positions as `f64` pixel vectors.
pub fn positions(f: &Features) -> Vec<nalgebra::Vector2<f64>> {
    f.keypoints
        .iter()
        .map(|k| nalgebra::Vector2::new(k.x as f64, k.y as f64))
        .collect()
}
