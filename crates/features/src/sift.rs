//! SIFT (Lowe 2004): DoG extrema in a Gaussian scale space with an optionally
//! upsampled first octave, sub-pixel/sub-scale refinement by a quadratic fit,
//! contrast and edge rejection, orientation histograms (every peak above 80 %),
//! and 4x4x8 descriptors with trilinear binning, normalisation and clipping
//! (RootSIFT optional, Arandjelović & Zisserman 2012). Defaults follow COLMAP's
//! CPU SIFT (VLFeat) where they matter for matching quality.

use crate::image::GrayImage;
use rayon::prelude::*;

/// Length of a SIFT descriptor.
pub const DESCRIPTOR_SIZE: usize = 128;

/// Options of [`extract_sift`].
#[derive(Clone, Debug)]
pub struct SiftOptions {
    /// Keep at most this many keypoint locations (each cell of an 8x8 grid its
    /// strongest share first, then the strongest of the rest); each carries up to
    /// `max_orientations` descriptors, as in VLFeat and COLMAP. Default 8192.
    pub max_features: usize,
    /// First octave: -1 upsamples the image by 2 (more, finer features), 0 starts at the
    /// input resolution. `None` (default): -1 for images up to 2000 px on the long side, else 0.
    pub first_octave: Option<i32>,
    /// Scales per octave. Default 3.
    pub octave_resolution: usize,
    /// DoG contrast threshold on [0, 1] intensities. Default 0.02 / octave_resolution.
    pub peak_threshold: f32,
    /// Ratio of principal curvatures above which a keypoint is an edge. Default 10.
    pub edge_threshold: f32,
    /// Orientations kept per keypoint (peaks above 80 % of the maximum). Default 2.
    pub max_orientations: usize,
    /// RootSIFT (L1 normalisation then square root). Default true.
    pub root_sift: bool,
}

impl Default for SiftOptions {
    fn default() -> Self {
        Self {
            max_features: 8192,
            first_octave: None,
            octave_resolution: 3,
            peak_threshold: 0.02 / 3.0,
            edge_threshold: 10.0,
            max_orientations: 2,
            root_sift: true,
        }
    }
}

/// A keypoint in the pixels of the input image (centre of the top-left pixel at (0.5, 0.5)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    /// Gaussian scale (sigma) in input pixels.
    pub scale: f32,
    /// Orientation in radians (image axes: x right, y down).
    pub orientation: f32,
    /// |DoG| at the refined extremum (used to keep the strongest).
    pub response: f32,
    /// Shape of the extremum: the spatial Hessian of the DoG there, signed to be
    /// positive definite and scaled to determinant 1, as `(h11, h12, h22)`. The
    /// offset of a refined extremum is `-H^-1 g`, so its localisation covariance
    /// goes as `H^-2` (Zeisl, Georgel, Schweiger, Steinbach & Navab, "Estimation of
    /// location uncertainty for scale invariant feature points", BMVC 2009):
    /// blob-like keypoints are as sharp every way, edge-like ones less so along the
    /// edge. `[1, 0, 1]` (isotropic) when unknown.
    pub shape: [f32; 3],
}

/// The shape of an isotropic keypoint (see [`Keypoint::shape`]).
pub const ISOTROPIC: [f32; 3] = [1.0, 0.0, 1.0];

/// Keypoints with their descriptors, stored as one contiguous array
/// (`descriptors[i * 128 .. (i + 1) * 128]`, unit L2 norm scaled by 512 and clamped to u8).
///
/// The descriptors may cover only the last keypoints: a video keyframe holds its
/// tracked corners (no descriptors) first, then its SIFT features
/// ([`Features::described_from`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features {
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<u8>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    pub fn descriptor(&self, i: usize) -> &[u8] {
        &self.descriptors[i * DESCRIPTOR_SIZE..(i + 1) * DESCRIPTOR_SIZE]
    }

    /// The index of the first keypoint with a descriptor: the descriptors belong
    /// to the keypoints from here on (0 for SIFT features, `len()` for corners
    /// tracked through a video without any).
    pub fn described_from(&self) -> usize {
        self.len()
            .saturating_sub(self.descriptors.len() / DESCRIPTOR_SIZE)
    }

    /// Whether every keypoint has its descriptor.
    pub fn fully_described(&self) -> bool {
        self.descriptors.len() == self.len() * DESCRIPTOR_SIZE
    }

    /// The keypoints that have descriptors, with them (borrowed where that is
    /// all of them); keypoint `k` of the result is `described_from() + k` here.
    pub fn described(&self) -> std::borrow::Cow<'_, Features> {
        if self.fully_described() {
            std::borrow::Cow::Borrowed(self)
        } else {
            std::borrow::Cow::Owned(Features {
                keypoints: self.keypoints[self.described_from()..].to_vec(),
                descriptors: self.descriptors.clone(),
            })
        }
    }

    /// Descriptors without image positions (rows of [`DESCRIPTOR_SIZE`] bytes; the
    /// keypoints sit at the origin): visual words, or a sample of descriptors, for
    /// the nearest-neighbour search.
    pub fn from_descriptors(descriptors: Vec<u8>) -> Self {
        let origin = Keypoint {
            x: 0.0,
            y: 0.0,
            scale: 1.0,
            orientation: 0.0,
            response: 0.0,
            shape: ISOTROPIC,
        };
        Self {
            keypoints: vec![origin; descriptors.len() / DESCRIPTOR_SIZE],
            descriptors,
        }
    }
}

const SIGMA0: f32 = 1.6;
const ASSUMED_BLUR: f32 = 0.5;
const BORDER: usize = 5;

/// One octave of the Gaussian scale space. Its differences of Gaussians are not
/// stored: each is read as the difference of two Gaussian images where needed
/// (the same subtraction, so the same bits), which halves an extraction's peak
/// memory.
struct Octave {
    /// Octave index relative to the input (`o + first_octave`): pixel size 2^index.
    index: i32,
    gauss: Vec<GrayImage>,
}

impl Octave {
    /// Difference of Gaussians `si` (`gauss[si + 1] - gauss[si]`) at pixel index `i`.
    /// Read only while the octave holds its whole stack (during detection).
    #[inline(always)]
    fn dog(&self, si: usize, i: usize) -> f32 {
        self.gauss[si + 1].data[i] - self.gauss[si].data[i]
    }

    #[inline(always)]
    fn dog_at(&self, si: usize, x: usize, y: usize) -> f32 {
        self.dog(si, y * self.gauss[si].width + x)
    }
}

/// Gradient magnitude and angle of a Gaussian image, precomputed once because
/// the windows of neighbouring keypoints overlap.
struct GradientMap {
    width: usize,
    height: usize,
    /// (magnitude, angle) interleaved: one cache line serves both.
    data: Vec<[f32; 2]>,
}

/// `atan2(y, x)` to about 1e-5 rad (a minimax polynomial for atan on [0, 1] and
/// octant reduction); branch-light so that it vectorises.
#[inline(always)]
fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (mn, mx) = if ax < ay { (ax, ay) } else { (ay, ax) };
    let t = if mx > 0.0 { mn / mx } else { 0.0 };
    let t2 = t * t;
    let p = t
        * (0.999_977_3
            + t2 * (-0.332_623_5
                + t2 * (0.193_543_5
                    + t2 * (-0.116_432_9 + t2 * (0.052_653_3 - 0.011_721_2 * t2)))));
    let mut a = if ay > ax {
        std::f32::consts::FRAC_PI_2 - p
    } else {
        p
    };
    if x < 0.0 {
        a = std::f32::consts::PI - a;
    }
    if y < 0.0 {
        -a
    } else {
        a
    }
}

impl GradientMap {
    fn new(g: &GrayImage) -> Self {
        let (w, h) = (g.width, g.height);
        let mut data = vec![[0f32; 2]; w * h];
        data.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
            if y == 0 || y + 1 >= h {
                return;
            }
            let (up, row, down) = (g.row(y - 1), g.row(y), g.row(y + 1));
            for x in 1..w - 1 {
                let dx = row[x + 1] - row[x - 1];
                let dy = down[x] - up[x];
                out[x] = [(dx * dx + dy * dy).sqrt(), fast_atan2(dy, dx)];
            }
        });
        Self {
            width: w,
            height: h,
            data,
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> (f32, f32) {
        let [m, a] = self.data[y * self.width + x];
        (m, a)
    }
}

/// The first octave's base image: the input upsampled by 2 (`first_octave` -1) or
/// halved `first_octave` times, blurred to `SIGMA0`.
fn first_base(image: &GrayImage, first_octave: i32) -> GrayImage {
    let base = match first_octave {
        -1 => image.upsample2(),
        _ => {
            let mut b = image.clone();
            for _ in 0..first_octave.max(0) {
                b = b.half_box();
            }
            b
        }
    };
    let sigma_in = ASSUMED_BLUR * 2f32.powi(-first_octave);
    base.gaussian_blur((SIGMA0 * SIGMA0 - sigma_in * sigma_in).max(0.01).sqrt())
}

/// The `s + 3` Gaussian images of the octave whose base (blurred to `SIGMA0`) is
/// `base`, or `None` once the base is too small for an octave.
fn octave_from(base: GrayImage, index: i32, s: usize) -> Option<Octave> {
    if base.width < 2 * BORDER + 8 || base.height < 2 * BORDER + 8 {
        return None;
    }
    let k = 2f32.powf(1.0 / s as f32);
    let mut gauss = Vec::with_capacity(s + 3);
    gauss.push(base);
    for i in 1..s + 3 {
        let prev = SIGMA0 * k.powi(i as i32 - 1);
        let cur = prev * k;
        let g = gauss[i - 1].gaussian_blur((cur * cur - prev * prev).sqrt());
        gauss.push(g);
    }
    Some(Octave { index, gauss })
}

/// A refined extremum in octave coordinates.
#[derive(Clone, Copy)]
struct Extremum {
    octave: usize,
    x: f32,
    y: f32,
    /// Continuous scale index within the octave (1..=s).
    s: f32,
    response: f32,
    /// See [`Keypoint::shape`].
    shape: [f32; 3],
}

fn is_extremum(oct: &Octave, si: usize, x: usize, y: usize, v: f32) -> bool {
    for d in si - 1..=si + 1 {
        for yy in y - 1..=y + 1 {
            for xx in x - 1..=x + 1 {
                let n = oct.dog_at(d, xx, yy);
                if (v > 0.0 && n > v) || (v < 0.0 && n < v) {
                    return false;
                }
            }
        }
    }
    // Strictly the extreme value: reject plateaus equal to a neighbour at the same scale.
    for (dx, dy) in [(0, 1), (2, 1), (1, 0), (1, 2)] {
        if oct.dog_at(si, x + dx - 1, y + dy - 1) == v {
            return false;
        }
    }
    true
}

fn refine(
    oct: &Octave,
    o: usize,
    mut x: usize,
    mut y: usize,
    mut si: usize,
    s: usize,
    opt: &SiftOptions,
) -> Option<Extremum> {
    let (w, h) = (oct.gauss[0].width, oct.gauss[0].height);
    for _ in 0..5 {
        let d = |ds: isize, dx: isize, dy: isize| {
            oct.dog_at(
                (si as isize + ds) as usize,
                (x as isize + dx) as usize,
                (y as isize + dy) as usize,
            )
        };
        let v = d(0, 0, 0);
        let gx = 0.5 * (d(0, 1, 0) - d(0, -1, 0));
        let gy = 0.5 * (d(0, 0, 1) - d(0, 0, -1));
        let gs = 0.5 * (d(1, 0, 0) - d(-1, 0, 0));
        let hxx = d(0, 1, 0) + d(0, -1, 0) - 2.0 * v;
        let hyy = d(0, 0, 1) + d(0, 0, -1) - 2.0 * v;
        let hss = d(1, 0, 0) + d(-1, 0, 0) - 2.0 * v;
        let hxy = 0.25 * (d(0, 1, 1) - d(0, -1, 1) - d(0, 1, -1) + d(0, -1, -1));
        let hxs = 0.25 * (d(1, 1, 0) - d(1, -1, 0) - d(-1, 1, 0) + d(-1, -1, 0));
        let hys = 0.25 * (d(1, 0, 1) - d(1, 0, -1) - d(-1, 0, 1) + d(-1, 0, -1));
        // Solve H * off = -g (3x3, Cramer's rule).
        let det = hxx * (hyy * hss - hys * hys) - hxy * (hxy * hss - hys * hxs)
            + hxs * (hxy * hys - hyy * hxs);
        if det.abs() < 1e-12 {
            return None;
        }
        let inv = |a: f32, b: f32, c: f32| {
            // Solves with right-hand side (a, b, c).
            let ox = (a * (hyy * hss - hys * hys) - hxy * (b * hss - hys * c)
                + hxs * (b * hys - hyy * c))
                / det;
            let oy = (hxx * (b * hss - hys * c) - a * (hxy * hss - hys * hxs)
                + hxs * (hxy * c - b * hxs))
                / det;
            let os = (hxx * (hyy * c - b * hys) - hxy * (hxy * c - b * hxs)
                + a * (hxy * hys - hyy * hxs))
                / det;
            (ox, oy, os)
        };
        let (ox, oy, os) = inv(-gx, -gy, -gs);
        if ox.abs() > 0.6 || oy.abs() > 0.6 || os.abs() > 0.6 {
            let nx = x as isize + ox.round() as isize;
            let ny = y as isize + oy.round() as isize;
            let ns = si as isize + os.round() as isize;
            if nx < BORDER as isize
                || ny < BORDER as isize
                || nx >= (w - BORDER) as isize
                || ny >= (h - BORDER) as isize
            {
                return None;
            }
            if ns < 1 || ns > s as isize {
                return None;
            }
            x = nx as usize;
            y = ny as usize;
            si = ns as usize;
            continue;
        }
        let response = v + 0.5 * (gx * ox + gy * oy + gs * os);
        if response.abs() < opt.peak_threshold {
            return None;
        }
        // Edge test on the 2x2 spatial Hessian (Lowe §4.1).
        let tr = hxx + hyy;
        let det2 = hxx * hyy - hxy * hxy;
        let r = opt.edge_threshold;
        if det2 <= 0.0 || tr * tr * r >= (r + 1.0) * (r + 1.0) * det2 {
            return None;
        }
        // det2 > 0 here: H is definite, with the sign of its trace.
        let norm = tr.signum() / det2.sqrt();
        return Some(Extremum {
            octave: o,
            x: x as f32 + ox,
            y: y as f32 + oy,
            s: si as f32 + os,
            response: response.abs(),
            shape: [hxx * norm, hxy * norm, hyy * norm],
        });
    }
    None
}

/// Refined extrema of one octave (index `o`), scale by scale and row by row: the
/// order is that of a serial scan, whatever the thread count.
fn detect(oct: &Octave, o: usize, s: usize, opt: &SiftOptions) -> Vec<Extremum> {
    const ROWS: usize = 64;
    let prefilter = 0.8 * opt.peak_threshold;
    let (w, h) = (oct.gauss[0].width, oct.gauss[0].height);
    let bands = (h - 2 * BORDER).div_ceil(ROWS);
    let tasks: Vec<(usize, usize)> = (1..=s)
        .flat_map(|si| (0..bands).map(move |b| (si, b)))
        .collect();
    tasks
        .into_par_iter()
        .flat_map_iter(|(si, b)| {
            let y0 = BORDER + b * ROWS;
            let y1 = (y0 + ROWS).min(h - BORDER);
            let (lo, hi) = (&oct.gauss[si].data, &oct.gauss[si + 1].data);
            let mut out = Vec::new();
            for y in y0..y1 {
                for x in BORDER..w - BORDER {
                    let i = y * w + x;
                    let v = hi[i] - lo[i];
                    if v.abs() > prefilter && is_extremum(oct, si, x, y, v) {
                        if let Some(e) = refine(oct, o, x, y, si, s, opt) {
                            out.push(e);
                        }
                    }
                }
            }
            out
        })
        .collect()
}

/// `exp(inv (c + d - centre)^2)` for the integer offsets `d` in `-radius..=radius` around
/// the pixel `c`: one axis of a separable Gaussian window.
fn gaussian_profile(centre: f32, c: isize, radius: isize, inv: f32) -> Vec<f32> {
    (-radius..=radius)
        .map(|d| (((c + d) as f32 - centre).powi(2) * inv).exp())
        .collect()
}

/// Dominant orientations (radians) of an extremum: peaks of a 36-bin histogram
/// above 80 % of its maximum, parabolically interpolated.
fn orientations(g: &GradientMap, x: f32, y: f32, sigma: f32, max: usize) -> Vec<f32> {
    const BINS: usize = 36;
    let sw = 1.5 * sigma;
    let radius = (3.0 * sw).round() as isize;
    let (xi, yi) = (x.round() as isize, y.round() as isize);
    let mut hist = [0f32; BINS];
    // The Gaussian weight is separable: one exp per row and per column.
    let inv = -1.0 / (2.0 * sw * sw);
    let (wx, wy) = (
        gaussian_profile(x, xi, radius, inv),
        gaussian_profile(y, yi, radius, inv),
    );
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (px, py) = (xi + dx, yi + dy);
            if px < 1 || py < 1 || px >= g.width as isize - 1 || py >= g.height as isize - 1 {
                continue;
            }
            let (rx, ry) = (px as f32 - x, py as f32 - y);
            let r2 = rx * rx + ry * ry;
            if r2 > (radius * radius) as f32 + 0.5 {
                continue;
            }
            let (m, a) = g.at(px as usize, py as usize);
            let wgt = wx[(dx + radius) as usize] * wy[(dy + radius) as usize];
            let b = ((a / std::f32::consts::TAU) * BINS as f32).rem_euclid(BINS as f32);
            hist[(b as usize) % BINS] += wgt * m;
        }
    }
    for _ in 0..6 {
        let prev = hist;
        for i in 0..BINS {
            hist[i] = (prev[(i + BINS - 1) % BINS] + prev[i] + prev[(i + 1) % BINS]) / 3.0;
        }
    }
    let hmax = hist.iter().cloned().fold(0.0, f32::max);
    if hmax <= 0.0 {
        return vec![];
    }
    let mut peaks: Vec<(f32, f32)> = Vec::new();
    for i in 0..BINS {
        let (l, c, r) = (hist[(i + BINS - 1) % BINS], hist[i], hist[(i + 1) % BINS]);
        if c > l && c > r && c >= 0.8 * hmax {
            let off = 0.5 * (l - r) / (l - 2.0 * c + r);
            let ang = (i as f32 + 0.5 + off) / BINS as f32 * std::f32::consts::TAU;
            peaks.push((c, ang));
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
    peaks.truncate(max);
    peaks.into_iter().map(|p| p.1).collect()
}

/// The 4x4x8 descriptor (Lowe §6.1) with trilinear interpolation, Gaussian
/// weighting, normalisation and clipping at 0.2.
fn descriptor(g: &GradientMap, x: f32, y: f32, sigma: f32, angle: f32, root: bool, out: &mut [u8]) {
    descriptor_sampled(g, x, y, sigma, angle, root, out, false)
}

/// [`descriptor`], visiting every column of the sampled square when `all_columns`
/// (the reference the row ranges are tested against).
#[allow(clippy::too_many_arguments)]
fn descriptor_sampled(
    g: &GradientMap,
    x: f32,
    y: f32,
    sigma: f32,
    angle: f32,
    root: bool,
    out: &mut [u8],
    all_columns: bool,
) {
    const D: usize = 4;
    const N: usize = 8;
    let hist_width = 3.0 * sigma;
    let radius = (hist_width * std::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5).round() as isize;
    let (c, s) = (angle.cos(), angle.sin());
    let mut hist = [0f32; D * D * N];
    let (xi, yi) = (x.round() as isize, y.round() as isize);
    // exp(-(rx^2 + ry^2) / (2 (D/2)^2)) in bin units is rotation invariant, hence
    // separable in the unrotated offsets: one exp per row and per column.
    let inv = -1.0 / (2.0 * (0.5 * D as f32).powi(2) * hist_width * hist_width);
    let (wx, wy) = (
        gaussian_profile(x, xi, radius, inv),
        gaussian_profile(y, yi, radius, inv),
    );
    let angle_scale = N as f32 / std::f32::consts::TAU;
    // The rotated window is a square of half-side `half` (pixels) inside the
    // sampled one: per row, only the columns where it can lie are visited (a pixel
    // of margin each side; the exact test below still decides each sample).
    let half = 0.5 * (D as f32 + 1.0) * hist_width;
    let slab = |a: f32, b: f32| -> (f32, f32) {
        // {ox : |a ox + b| < half}, or a superset: with a (nearly) zero, every ox
        // where |b| is within a pixel of half (|a ox| stays far below that).
        if a.abs() < 1e-6 {
            if b.abs() < half + 1.0 {
                (f32::NEG_INFINITY, f32::INFINITY)
            } else {
                (f32::INFINITY, f32::NEG_INFINITY)
            }
        } else {
            let (p, q) = ((-half - b) / a, (half - b) / a);
            (p.min(q), p.max(q))
        }
    };
    // ox = xi + dx - x.
    let shift = x - xi as f32;
    for dy in -radius..=radius {
        let py = yi + dy;
        if py < 1 || py >= g.height as isize - 1 {
            continue;
        }
        let oy = py as f32 - y;
        let (l1, h1) = slab(c, s * oy);
        let (l2, h2) = slab(-s, c * oy);
        let (lo, hi) = (l1.max(l2), h1.min(h2));
        if lo > hi && !all_columns {
            continue;
        }
        let (first, last) = if all_columns {
            (-radius, radius)
        } else {
            (
                ((lo + shift).floor() as isize - 1).max(-radius),
                ((hi + shift).ceil() as isize + 1).min(radius),
            )
        };
        for dx in first..=last {
            let px = xi + dx;
            if px < 1 || px >= g.width as isize - 1 {
                continue;
            }
            let (ox, oy) = (px as f32 - x, py as f32 - y);
            // Rotate into the keypoint frame, in histogram-bin units.
            let rx = (c * ox + s * oy) / hist_width;
            let ry = (-s * ox + c * oy) / hist_width;
            let (cb, rb) = (rx + D as f32 / 2.0 - 0.5, ry + D as f32 / 2.0 - 0.5);
            if cb <= -1.0 || rb <= -1.0 || cb >= D as f32 || rb >= D as f32 {
                continue;
            }
            let (m, a) = g.at(px as usize, py as usize);
            let wgt = wx[(dx + radius) as usize] * wy[(dy + radius) as usize];
            let mut ob = (a - angle) * angle_scale;
            // a - angle is in (-3 pi, pi]: bring to [0, N) without a modulo.
            while ob < 0.0 {
                ob += N as f32;
            }
            while ob >= N as f32 {
                ob -= N as f32;
            }
            // rb, cb > -1 and ob >= 0 here, so truncation of the shifted value is floor.
            let (r0, c0, o0) = (
                ((rb + 1.0) as i32 - 1) as f32,
                ((cb + 1.0) as i32 - 1) as f32,
                (ob as i32) as f32,
            );
            let (fr, fc, fo) = (rb - r0, cb - c0, ob - o0);
            let v = m * wgt;
            for (ir, wr) in [(0, 1.0 - fr), (1, fr)] {
                let r = r0 as isize + ir;
                if r < 0 || r >= D as isize {
                    continue;
                }
                for (ic, wc) in [(0, 1.0 - fc), (1, fc)] {
                    let cc = c0 as isize + ic;
                    if cc < 0 || cc >= D as isize {
                        continue;
                    }
                    for (io, wo) in [(0, 1.0 - fo), (1, fo)] {
                        let o = (o0 as usize + io) % N;
                        hist[(r as usize * D + cc as usize) * N + o] += v * wr * wc * wo;
                    }
                }
            }
        }
    }
    let norm = hist.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    for v in hist.iter_mut() {
        *v = (*v / norm).min(0.2);
    }
    if root {
        let l1 = hist.iter().sum::<f32>().max(1e-12);
        for v in hist.iter_mut() {
            *v = (*v / l1).sqrt();
        }
    } else {
        let norm = hist.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        for v in hist.iter_mut() {
            *v /= norm;
        }
    }
    for (o, v) in out.iter_mut().zip(hist) {
        *o = (512.0 * v).round().min(255.0) as u8;
    }
}

/// Keeps at most `max` candidates spread over the image: each cell of an 8x8 grid
/// first keeps its strongest candidates up to its share (`max / 64`), then the
/// strongest of the rest fill what cells with fewer candidates left (bucketing, as
/// ORB-SLAM's extractor does). Points spread over the whole image condition the
/// poses better than the same number crowded into the most textured parts: against
/// reserving only half the budget for the grid, camera-centre errors on the Strecha
/// sets with known K fell on all four sets above the budget (Herz-Jesus at full /
/// half resolution 3.548 -> 3.526 / 3.365 -> 3.096 mm, fountain 2.441 -> 2.435 /
/// 2.464 -> 2.436 mm); without the grid they rose (3.567 / 2.479 mm at full).
fn select_spread(cands: &mut Vec<(Extremum, f32, f32, f32)>, max: usize, w: f32, h: f32) {
    if cands.len() <= max {
        return;
    }
    cands.sort_by(|a, b| {
        b.0.response
            .total_cmp(&a.0.response)
            .then(a.1.total_cmp(&b.1))
            .then(a.2.total_cmp(&b.2))
    });
    const G: usize = 8;
    let quota = max / (G * G);
    let mut counts = [0usize; G * G];
    let mut keep = vec![false; cands.len()];
    let mut kept = 0;
    for (i, c) in cands.iter().enumerate() {
        let gx = ((c.1 / w * G as f32) as usize).min(G - 1);
        let gy = ((c.2 / h * G as f32) as usize).min(G - 1);
        if counts[gy * G + gx] < quota {
            counts[gy * G + gx] += 1;
            keep[i] = true;
            kept += 1;
        }
    }
    for k in keep.iter_mut() {
        if kept >= max {
            break;
        }
        if !*k {
            *k = true;
            kept += 1;
        }
    }
    let mut i = 0;
    cands.retain(|_| {
        i += 1;
        keep[i - 1]
    });
}

/// Extracts SIFT features from a grey image. Deterministic for a given input,
/// whatever the number of threads.
pub fn extract_sift(image: &GrayImage, opt: &SiftOptions) -> Features {
    let s = opt.octave_resolution.max(1);
    if image.width < 16 || image.height < 16 {
        return Features::default();
    }
    let first = opt
        .first_octave
        .unwrap_or(if image.width.max(image.height) <= 2000 {
            -1
        } else {
            0
        });
    // Octave by octave: its extrema, then only the Gaussians that orientations and
    // descriptors read (scales 1..=s) are kept, so one octave's full stack is held
    // at a time.
    let mut octaves: Vec<Octave> = Vec::new();
    let mut extrema = Vec::new();
    let mut next = Some(first_base(image, first));
    let mut index = first;
    while let Some(oct) = next.take().and_then(|b| octave_from(b, index, s)) {
        extrema.extend(detect(&oct, octaves.len(), s, opt));
        next = Some(oct.gauss[s].decimate());
        let mut oct = oct;
        for si in [0].into_iter().chain(s + 1..s + 3) {
            oct.gauss[si] = GrayImage::new(0, 0);
        }
        octaves.push(oct);
        index += 1;
    }
    // Input-image coordinates: octave pixel u sits at input array coordinate
    // pix * u + offset (the offset comes from 2x2 box halving when the first octave
    // is above 0); +0.5 converts array coordinates to Parallax's pixel convention.
    let offset = if first > 0 {
        (2f32.powi(first) - 1.0) * 0.5
    } else {
        0.0
    };
    let mut located: Vec<(Extremum, f32, f32, f32)> = extrema
        .iter()
        .map(|e| {
            let pix = 2f32.powi(octaves[e.octave].index);
            (*e, e.x * pix + offset + 0.5, e.y * pix + offset + 0.5, 0.0)
        })
        .collect();
    // The cap applies to keypoint locations, before orientations (as in VLFeat/COLMAP).
    select_spread(
        &mut located,
        opt.max_features,
        image.width as f32,
        image.height as f32,
    );
    // Orientations and descriptors on the Gaussian image nearest in scale, one
    // gradient map at a time; each octave's Gaussians go once its maps are done.
    let scale_of = |e: &Extremum| (e.s.round() as usize).clamp(1, s);
    let mut by_scale: Vec<Vec<Vec<usize>>> = vec![vec![Vec::new(); s + 1]; octaves.len()];
    for (i, (e, ..)) in located.iter().enumerate() {
        by_scale[e.octave][scale_of(e)].push(i);
    }
    let mut described: Vec<Vec<(Keypoint, [u8; DESCRIPTOR_SIZE])>> =
        vec![Vec::new(); located.len()];
    for (oct, groups) in octaves.iter_mut().zip(&by_scale) {
        let pix = 2f32.powi(oct.index);
        for (si, members) in groups.iter().enumerate() {
            if members.is_empty() {
                continue;
            }
            let grad = GradientMap::new(&oct.gauss[si]);
            let results: Vec<Vec<(Keypoint, [u8; DESCRIPTOR_SIZE])>> = members
                .par_iter()
                .map(|&i| {
                    let (e, ix, iy, _) = located[i];
                    let sigma = SIGMA0 * 2f32.powf(e.s / s as f32);
                    orientations(&grad, e.x, e.y, sigma, opt.max_orientations)
                        .into_iter()
                        .map(|a| {
                            let mut d = [0u8; DESCRIPTOR_SIZE];
                            descriptor(&grad, e.x, e.y, sigma, a, opt.root_sift, &mut d);
                            let k = Keypoint {
                                x: ix,
                                y: iy,
                                scale: sigma * pix,
                                orientation: a,
                                response: e.response,
                                shape: e.shape,
                            };
                            (k, d)
                        })
                        .collect()
                })
                .collect();
            for (&i, r) in members.iter().zip(results) {
                described[i] = r;
            }
        }
        oct.gauss = Vec::new();
    }
    let n: usize = described.iter().map(Vec::len).sum();
    let mut f = Features {
        keypoints: Vec::with_capacity(n),
        descriptors: Vec::with_capacity(n * DESCRIPTOR_SIZE),
    };
    for (k, d) in described.into_iter().flatten() {
        f.keypoints.push(k);
        f.descriptors.extend_from_slice(&d);
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The descriptor visits only the columns its rotated window can cover: the
    /// same bytes as visiting the whole sampled square, at every angle (the axes
    /// and diagonals included), scale and sub-pixel position, near the border too.
    #[test]
    fn descriptor_row_ranges_lose_no_sample() {
        let (w, h) = (96usize, 80usize);
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f32, y as f32);
                img.data[y * w + x] =
                    0.5 + 0.25 * (0.31 * u + 0.17 * v).sin() * (0.23 * v - 0.11 * u).cos();
            }
        }
        let g = GradientMap::new(&img);
        let mut angles: Vec<f32> = (0..64)
            .map(|k| k as f32 * std::f32::consts::TAU / 64.0)
            .collect();
        angles.extend([
            1e-7,
            -1e-7,
            std::f32::consts::FRAC_PI_2,
            std::f32::consts::PI,
        ]);
        let (mut a, mut b) = ([0u8; 128], [0u8; 128]);
        for &angle in &angles {
            for &(x, y, sigma) in &[
                (40.3, 37.8, 1.6),
                (47.5, 40.5, 3.1),
                (6.2, 9.9, 2.2),
                (90.7, 75.1, 1.2),
            ] {
                for root in [false, true] {
                    descriptor_sampled(&g, x, y, sigma, angle, root, &mut a, false);
                    descriptor_sampled(&g, x, y, sigma, angle, root, &mut b, true);
                    assert_eq!(a, b, "angle {angle} at ({x}, {y}), sigma {sigma}");
                    // An empty descriptor would prove nothing.
                    assert!(a.iter().any(|&v| v > 0), "empty at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn fast_atan2_is_accurate() {
        let mut worst = 0f32;
        for i in 0..3600 {
            let a = (i as f32 / 3600.0) * std::f32::consts::TAU - std::f32::consts::PI;
            for r in [1e-3f32, 1.0, 37.0] {
                let (y, x) = (a.sin() * r, a.cos() * r);
                worst = worst.max((fast_atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-5, "{worst}");
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
    }

    /// A keypoint's shape: a round blob is isotropic, an elongated one is sharp
    /// across its long axis; shapes have determinant 1.
    #[test]
    fn keypoint_shape_follows_the_blob() {
        let (w, h) = (128usize, 128usize);
        let t = 30f32.to_radians();
        let blob = |x: f32, y: f32| {
            let round = (-((x - 36.0).powi(2) + (y - 64.0).powi(2)) / (2.0 * 16.0)).exp();
            // Long axis along (cos t, sin t): sigma 6 along it, 3 across.
            let (u, v) = (x - 92.0, y - 64.0);
            let (along, across) = (u * t.cos() + v * t.sin(), -u * t.sin() + v * t.cos());
            let long = (-(along * along) / 72.0 - (across * across) / 18.0).exp();
            0.2 + 0.6 * (round + long)
        };
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                img.data[y * w + x] = blob(x as f32 + 0.5, y as f32 + 0.5);
            }
        }
        let f = extract_sift(&img, &SiftOptions::default());
        let near = |cx: f32, cy: f32| {
            f.keypoints
                .iter()
                .filter(|k| (k.x - cx).hypot(k.y - cy) < 1.5)
                .max_by(|a, b| a.response.total_cmp(&b.response))
                .copied()
                .unwrap_or_else(|| panic!("no keypoint at ({cx}, {cy}): {:?}", f.keypoints))
        };
        // Anisotropy sqrt(l1 / l2) and the sharp axis of a unit-determinant shape.
        let axes = |k: &Keypoint| {
            let [a, b, c] = k.shape;
            assert!(((a * c - b * b) - 1.0).abs() < 1e-4, "{:?}", k.shape);
            let half = 0.5 * (a + c);
            let big = half + (half * half - 1.0).max(0.0).sqrt();
            (big, (big - a).atan2(b))
        };
        let (a_round, _) = axes(&near(36.0, 64.0));
        assert!(a_round < 1.05, "round blob anisotropy {a_round}");
        let (a_long, angle) = axes(&near(92.0, 64.0));
        assert!(a_long > 1.3, "elongated blob anisotropy {a_long}");
        // The sharp axis is across the long one: at t + 90 degrees (mod 180).
        let off = (angle - t - std::f32::consts::FRAC_PI_2).rem_euclid(std::f32::consts::PI);
        let off = off.min(std::f32::consts::PI - off);
        assert!(
            off < 5f32.to_radians(),
            "sharp axis {} deg",
            angle.to_degrees()
        );
    }

    #[test]
    fn rotated_and_scaled_image_gives_matching_keypoints() {
        // A textured image and the same texture rotated by 90 degrees: SIFT finds
        // keypoints at corresponding places with orientations 90 degrees apart.
        let (w, h) = (160usize, 160usize);
        let tex = |x: f32, y: f32| {
            let (u, v) = (x - 80.0, y - 80.0);
            0.5 + 0.2 * (u * 0.21).sin() * (v * 0.13).cos()
                + 0.15 * ((u * u + v * v).sqrt() * 0.3).sin()
                + 0.1 * (u * 0.05 + v * 0.31).sin()
        };
        let mut a = GrayImage::new(w, h);
        let mut b = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f32 + 0.5, y as f32 + 0.5);
                a.data[y * w + x] = tex(xf, yf);
                // b(x, y) = a(y, w - x): rotation by 90 degrees.
                b.data[y * w + x] = tex(yf, w as f32 - xf);
            }
        }
        let opt = SiftOptions {
            first_octave: Some(0),
            ..Default::default()
        };
        let fa = extract_sift(&a, &opt);
        let fb = extract_sift(&b, &opt);
        assert!(fa.len() > 20, "{}", fa.len());
        // Keypoint (x, y) of a appears at (w - y, x) in b.
        let mut found = 0;
        for k in &fa.keypoints {
            let (ex, ey) = (w as f32 - k.y, k.x);
            if fb.keypoints.iter().any(|q| {
                (q.x - ex).abs() < 1.0
                    && (q.y - ey).abs() < 1.0
                    && (q.scale / k.scale - 1.0).abs() < 0.1
            }) {
                found += 1;
            }
        }
        assert!(
            found as f32 >= 0.7 * fa.len() as f32,
            "{found} of {}",
            fa.len()
        );
        assert_eq!(fa, extract_sift(&a, &opt), "deterministic");
        // The same at any thread count.
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            assert_eq!(
                fa,
                pool.install(|| extract_sift(&a, &opt)),
                "{threads} threads"
            );
        }
        // A flat image has no features.
        assert!(extract_sift(
            &GrayImage::from_data(64, 64, vec![0.5; 64 * 64]).unwrap(),
            &opt
        )
        .is_empty());
    }
}
