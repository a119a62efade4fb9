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

impl Default for ExtractOptions {
    /// Images at their size, SIFT's defaults.
    fn default() -> Self {
        Self {
            max_image_size: 0,
            sift: SiftOptions::default(),
        }
    }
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

/// Peak memory of one extraction (bytes), from the image size: about 90 bytes per
/// pixel of the image SIFT runs on (measured: 1.15 GB for two 3072x2048 photos), four
/// times that where its first octave is the upsampled image (up to 2000 pixels).
pub fn extraction_peak_bytes(width: usize, height: usize, opt: &ExtractOptions) -> usize {
    let (mut w, mut h) = (width as f64, height as f64);
    let side = w.max(h);
    if opt.max_image_size > 0 && side > opt.max_image_size as f64 {
        let s = opt.max_image_size as f64 / side;
        (w, h) = (w * s, h * s);
    }
    let upsampled = match opt.sift.first_octave {
        Some(o) => o < 0,
        None => w.max(h) <= 2000.0,
    };
    let per_pixel = if upsampled { 360.0 } else { 90.0 };
    (w * h * per_pixel) as usize
}

/// The memory the system can give without swapping (Linux `MemAvailable`), if known.
pub fn available_memory() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: usize = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Bounds the memory that concurrent extractions hold: each asks for its estimated
/// peak and waits while those running would exceed the budget together (one always
/// runs). Photos of 24 MP on 16 threads would otherwise ask for ~40 GB at once.
pub struct MemoryGate {
    budget: usize,
    used: std::sync::Mutex<(usize, usize)>,
    freed: std::sync::Condvar,
}

/// Memory held from a [`MemoryGate`] until dropped.
pub struct MemoryTicket<'a> {
    gate: &'a MemoryGate,
    bytes: usize,
}

impl MemoryGate {
    pub fn new(budget: usize) -> Self {
        Self {
            budget,
            used: std::sync::Mutex::new((0, 0)),
            freed: std::sync::Condvar::new(),
        }
    }

    /// Waits until `bytes` fit in the budget beside what is held (or nothing is held).
    pub fn acquire(&self, bytes: usize) -> MemoryTicket<'_> {
        let mut used = self.used.lock().unwrap_or_else(|e| e.into_inner());
        while used.1 > 0 && used.0 + bytes > self.budget {
            used = self.freed.wait(used).unwrap_or_else(|e| e.into_inner());
        }
        used.0 += bytes;
        used.1 += 1;
        MemoryTicket { gate: self, bytes }
    }

    /// `(bytes, extractions)` held now.
    #[cfg(test)]
    pub fn held(&self) -> (usize, usize) {
        *self.used.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for MemoryTicket<'_> {
    fn drop(&mut self) {
        let mut used = self.gate.used.lock().unwrap_or_else(|e| e.into_inner());
        used.0 -= self.bytes;
        used.1 -= 1;
        self.gate.freed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn the_gate_keeps_concurrent_holders_within_the_budget() {
        // Budget for two at a time; eight threads ask.
        let gate = MemoryGate::new(250);
        let running = AtomicUsize::new(0);
        let most = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| {
                    let _t = gate.acquire(100);
                    let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                    most.fetch_max(now, Ordering::SeqCst);
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    running.fetch_sub(1, Ordering::SeqCst);
                });
            }
        });
        assert_eq!(most.load(Ordering::SeqCst), 2);
        assert_eq!(gate.held(), (0, 0));
        // One larger than the whole budget still runs, alone.
        let t = gate.acquire(1000);
        assert_eq!(gate.held(), (1000, 1));
        drop(t);
    }

    #[test]
    fn peak_estimates_follow_the_image_size_and_upsampling() {
        let opt = ExtractOptions {
            max_image_size: 0,
            sift: parallax_features::SiftOptions::default(),
        };
        let big = extraction_peak_bytes(3072, 2048, &opt);
        assert!((500_000_000..650_000_000).contains(&big), "{big}");
        // 640x480 runs on the upsampled image: four times the bytes per pixel.
        assert_eq!(extraction_peak_bytes(640, 480, &opt), 640 * 480 * 360);
        let capped = ExtractOptions {
            max_image_size: 1536,
            ..opt
        };
        assert_eq!(
            extraction_peak_bytes(3072, 2048, &capped),
            1536 * 1024 * 360
        );
    }
}
