//! Feature extraction from an image file: decode, optional downscale, SIFT, and
//! keypoints back in the original image's pixels.

use anyhow::{bail, Result};
use parallax_features::{extract_sift, Features, GrayImage, SiftOptions};
use rayon::prelude::*;
use std::path::Path;
use std::sync::Mutex;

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

/// Peak memory of one extraction (bytes), from the image size: about 45 bytes per
/// pixel of the image SIFT runs on (measured, one thread: 245 MB above the process's
/// own for a 3072x2048 photo, 1.57 GB for 8000x5333), four times that where its first
/// octave is the upsampled image (up to 2000 pixels).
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
    let per_pixel = if upsampled { 180.0 } else { 45.0 };
    (w * h * per_pixel) as usize
}

/// The memory the system can give without swapping (Linux `MemAvailable`), if known.
pub fn available_memory() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: usize = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The memory that extractions side by side may hold: 60 % of what the system
/// can give without swapping (unbounded where that is not known).
pub fn extraction_budget() -> usize {
    available_memory().map_or(usize::MAX, |m| m / 10 * 6)
}

/// Runs `work` on every item on the current rayon pool, at most one item per thread,
/// while the estimated peak memories (`need`) of the items running together stay
/// within `budget` (one always runs); the results come in item order. Photos of
/// 24 MP on 16 threads would otherwise ask for ~17 GB at once.
///
/// No worker ever waits for memory: items are admitted in order, and each finished
/// item admits the next ones itself. (A worker blocked on a condition variable while
/// it held memory could hang the pool: waiting for its own nested parallel work,
/// rayon lets it take up another item, which then waits for the memory that the
/// worker itself holds.)
pub fn map_within_memory<T, R, N, W>(items: &[T], budget: usize, need: N, work: W) -> Vec<R>
where
    T: Sync,
    R: Send,
    N: Fn(&T) -> usize + Sync,
    W: Fn(&T) -> R + Sync,
{
    let run = Admissions {
        items,
        needs: items.par_iter().map(&need).collect(),
        budget,
        most: rayon::current_num_threads().max(1),
        work: &work,
        state: Mutex::new(Admitted::default()),
        results: items.iter().map(|_| Mutex::new(None)).collect(),
    };
    rayon::scope(|s| run.admit(s));
    run.results
        .into_iter()
        .map(|r| {
            r.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every admitted item ran")
        })
        .collect()
}

/// What [`map_within_memory`] has admitted so far.
#[derive(Default)]
struct Admitted {
    /// The first item not yet admitted.
    next: usize,
    /// Estimated bytes of the items admitted and not finished.
    bytes: usize,
    /// Items admitted and not finished.
    running: usize,
}

/// The shared state of one [`map_within_memory`].
struct Admissions<'a, T, R, W> {
    items: &'a [T],
    needs: Vec<usize>,
    budget: usize,
    most: usize,
    work: &'a W,
    state: Mutex<Admitted>,
    results: Vec<Mutex<Option<R>>>,
}

impl<'a, T, R, W> Admissions<'a, T, R, W>
where
    T: Sync,
    R: Send,
    W: Fn(&T) -> R + Sync,
{
    /// Spawns the next items while they fit beside those running.
    fn admit<'s>(&'s self, s: &rayon::Scope<'s>) {
        let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        while st.next < self.items.len()
            && st.running < self.most
            && (st.running == 0 || st.bytes + self.needs[st.next] <= self.budget)
        {
            let i = st.next;
            st.next += 1;
            st.bytes += self.needs[i];
            st.running += 1;
            s.spawn(move |s| {
                let r = (self.work)(&self.items[i]);
                *self.results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                {
                    let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
                    st.bytes -= self.needs[i];
                    st.running -= 1;
                }
                self.admit(s);
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Fine-grained nested parallel work (one job per outer index, many to steal).
    fn nested_sum(k: u64, parallel: bool) -> u64 {
        let inner = |j: u32| (0..2000u64).map(|i| (i * j as u64 * k) % 7).sum::<u64>();
        if parallel {
            (0..256u32).into_par_iter().with_max_len(1).map(inner).sum()
        } else {
            (0..256u32).map(inner).sum()
        }
    }

    /// Items that fit two at a time, each with nested parallel work, on six
    /// threads: every result in order, never more than two running, and no hang.
    /// Workers that blocked for memory (a condition variable inside the pool, the
    /// scheduling before) hung in each of 9 runs of this workload, within 20 rounds.
    #[test]
    fn admission_keeps_the_budget_and_never_hangs_on_nested_work() {
        let (done, finished) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(6)
                .build()
                .unwrap();
            let most = pool.install(|| {
                let mut most = 0;
                for round in 0..200 {
                    let running = AtomicUsize::new(0);
                    let peak = AtomicUsize::new(0);
                    let items: Vec<usize> = (0..16).collect();
                    let sums = map_within_memory(
                        &items,
                        130,
                        |_| 60,
                        |&i| {
                            let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                            peak.fetch_max(now, Ordering::SeqCst);
                            let s = nested_sum(i as u64 + round, true);
                            running.fetch_sub(1, Ordering::SeqCst);
                            s
                        },
                    );
                    for (i, s) in sums.iter().enumerate() {
                        assert_eq!(*s, nested_sum(i as u64 + round, false));
                    }
                    most = most.max(peak.load(Ordering::SeqCst));
                }
                most
            });
            done.send(most).unwrap();
        });
        let most = finished
            .recv_timeout(std::time::Duration::from_secs(120))
            .expect("the admitted extractions hung");
        assert!((1..=2).contains(&most), "{most} ran at once");
    }

    /// An item larger than the whole budget still runs, alone; an unbounded budget
    /// runs as many as there are threads.
    #[test]
    fn an_item_beyond_the_budget_runs_alone() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        for (budget, needs, allowed) in [(100, 1000, 1), (usize::MAX, 1000, 4)] {
            let running = AtomicUsize::new(0);
            let peak = AtomicUsize::new(0);
            let items: Vec<usize> = (0..12).collect();
            let out = pool.install(|| {
                map_within_memory(
                    &items,
                    budget,
                    |_| needs,
                    |&i| {
                        let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                        peak.fetch_max(now, Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis(10));
                        running.fetch_sub(1, Ordering::SeqCst);
                        i * 2
                    },
                )
            });
            assert_eq!(out, (0..12).map(|i| i * 2).collect::<Vec<_>>());
            assert!(peak.load(Ordering::SeqCst) <= allowed);
            if allowed == 1 {
                assert_eq!(peak.load(Ordering::SeqCst), 1);
            }
        }
    }

    #[test]
    fn peak_estimates_follow_the_image_size_and_upsampling() {
        let opt = ExtractOptions {
            max_image_size: 0,
            sift: parallax_features::SiftOptions::default(),
        };
        let big = extraction_peak_bytes(3072, 2048, &opt);
        assert!((250_000_000..320_000_000).contains(&big), "{big}");
        // 640x480 runs on the upsampled image: four times the bytes per pixel.
        assert_eq!(extraction_peak_bytes(640, 480, &opt), 640 * 480 * 180);
        let capped = ExtractOptions {
            max_image_size: 1536,
            ..opt
        };
        assert_eq!(
            extraction_peak_bytes(3072, 2048, &capped),
            1536 * 1024 * 180
        );
    }
}
