//! Point tracking between two video frames: pyramidal Lucas–Kanade (Lucas &
//! Kanade, IJCAI 1981; the coarse-to-fine scheme of Bouguet, "Pyramidal
//! implementation of the Lucas Kanade feature tracker", Intel 2000, as in Shi &
//! Tomasi's KLT tracker, CVPR 1994), with the intensity offset between the frames
//! estimated with the motion, and a forward–backward check (Kalal, Mikolajczyk &
//! Matas, ICPR 2010): a point is kept only where tracking it back from the new
//! frame returns it to where it started. [`AnchorPatch`] aligns a track again to
//! its first window (affine, inverse compositional), so that a track followed
//! over many frames does not drift.
//!
//! Coordinates are in Parallax's pixel convention (centre of the top-left pixel at
//! (0.5, 0.5)) of the full-resolution frame; level `l` of the [`Pyramid`] has its
//! coordinates divided by `2^l`.

use crate::align::Pyramid;
use crate::GrayImage;
use rayon::prelude::*;

/// Options of [`track_points`]. Defaults: a 15x15 window (radius 7), up to 30
/// Gauss–Newton steps per level stopping below 0.01 px, 0.5 px forward–backward
/// error, and a least eigenvalue of the window's gradient matrix of 1.5e-6 per
/// pixel (intensities in [0, 1], central differences; OpenCV's default 1e-4 in its
/// units): a window without texture in two directions is not tracked.
#[derive(Clone, Debug)]
pub struct KltOptions {
    /// Half-width of the square window, in pixels of each level (at most
    /// [`MAX_WINDOW_RADIUS`]).
    pub window_radius: usize,
    pub max_iterations: usize,
    /// Step length (pixels of the level) below which the iterations stop.
    pub epsilon: f32,
    /// Largest distance (full-resolution pixels) between a point and where tracking
    /// it back from the new frame puts it.
    pub max_forward_backward_error: f32,
    /// Smallest least eigenvalue of the gradient matrix, divided by the window's
    /// number of pixels, at full resolution.
    pub min_eigenvalue: f32,
}

/// The largest [`KltOptions::window_radius`].
pub const MAX_WINDOW_RADIUS: usize = 15;

/// The widest window row with its rim, padded to a multiple of 8.
const PADDED_SIDE: usize = (2 * MAX_WINDOW_RADIUS + 3).next_multiple_of(8);

/// A window's row length in the buffers: `2 r + 1` padded to a multiple of 8, so
/// that the per-iteration products have no scalar remainder (the padding's
/// gradients are zero).
fn padded(inner: usize) -> usize {
    inner.next_multiple_of(8)
}

impl Default for KltOptions {
    fn default() -> Self {
        Self {
            window_radius: 7,
            max_iterations: 30,
            epsilon: 0.01,
            max_forward_backward_error: 0.5,
            min_eigenvalue: 1.5e-6,
        }
    }
}

/// Where a point of the previous frame is in the next one, with its
/// forward–backward error (pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackedPoint {
    pub x: f32,
    pub y: f32,
    pub forward_backward_error: f32,
}

/// Sampling buffers of one thread: the template's samples with a one-pixel rim,
/// its centred gradients, and the other frame's window.
struct Window {
    template: Vec<f32>,
    /// The template without its rim, contiguous.
    inner: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    target: Vec<f32>,
}

impl Window {
    fn new(radius: usize) -> Self {
        let side = 2 * radius + 3;
        let inner = (2 * radius + 1) * padded(2 * radius + 1);
        Self {
            template: vec![0.0; side * side],
            inner: vec![0.0; inner],
            gx: vec![0.0; inner],
            gy: vec![0.0; inner],
            target: vec![0.0; inner],
        }
    }
}

/// The `rows` x `cols` samples of `img` (row-major, `cols` per row) on the unit
/// grid whose first sample is at `(x, y)` (Parallax's convention: pixel `k` covers
/// `[k, k+1)`), bilinearly interpolated. Every sample shares the same fractional
/// offset, so the four weights are computed once; windows that reach past the
/// border read through index tables clamped to it.
#[inline(always)]
fn sample_grid(img: &GrayImage, x: f32, y: f32, cols: usize, rows: usize, out: &mut [f32]) {
    let (ux, uy) = (x - 0.5, y - 0.5);
    // Truncation is the floor of the non-negative (and cheaper than `floor`
    // without SSE4.1).
    let (ix, iy) = (ux as isize, uy as isize);
    let (fx0, fy0) = (ix as f32, iy as f32);
    let (w, h) = (img.width as isize, img.height as isize);
    if ux >= 0.0 && uy >= 0.0 && ix + (cols as isize) < w && iy + (rows as isize) < h {
        let (fx, fy) = (ux - fx0, uy - fy0);
        let (w00, w01) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy));
        let (w10, w11) = ((1.0 - fx) * fy, fx * fy);
        let (ix, iy, stride) = (ix as usize, iy as usize, img.width);
        for (j, row) in out.chunks_exact_mut(cols).take(rows).enumerate() {
            let a = &img.data[(iy + j) * stride + ix..(iy + j) * stride + ix + cols + 1];
            let b = &img.data[(iy + j + 1) * stride + ix..(iy + j + 1) * stride + ix + cols + 1];
            for i in 0..cols {
                row[i] = w00 * a[i] + w01 * a[i + 1] + w10 * b[i] + w11 * b[i + 1];
            }
        }
    } else {
        // Near the border: the same weights, the indices clamped to the frame (as
        // `GrayImage::sample` clamps its coordinates).
        let (ix, iy) = (ux.floor() as isize, uy.floor() as isize);
        let (fx, fy) = (ux - ix as f32, uy - iy as f32);
        let mut col_of = [0usize; PADDED_SIDE + 4];
        let mut row_of = [0usize; PADDED_SIDE + 4];
        for k in 0..=cols {
            col_of[k] = (ix + k as isize).clamp(0, w - 1) as usize;
        }
        for k in 0..=rows {
            row_of[k] = (iy + k as isize).clamp(0, h - 1) as usize * img.width;
        }
        let d = &img.data;
        for j in 0..rows {
            let (r0, r1) = (row_of[j], row_of[j + 1]);
            for i in 0..cols {
                let (c0, c1) = (col_of[i], col_of[i + 1]);
                let top = d[r0 + c0] * (1.0 - fx) + d[r0 + c1] * fx;
                let bottom = d[r1 + c0] * (1.0 - fx) + d[r1 + c1] * fx;
                out[j * cols + i] = top * (1.0 - fy) + bottom * fy;
            }
        }
    }
}

/// `Σ a[k] b[k]` in eight interleaved partial sums, added in a fixed order: the
/// compiler vectorises it, and the result is the same with or without SIMD.
#[inline(always)]
fn dot8(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = (ca.remainder().iter().zip(cb.remainder()))
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// `Σ a[k]` as [`dot8`] adds.
#[inline(always)]
fn sum8(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let c = a.chunks_exact(8);
    let tail: f32 = c.remainder().iter().sum();
    for x in c {
        for l in 0..8 {
            acc[l] += x[l];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Whether the AVX2 builds of the tracking kernels can run here (the same results:
/// no fused multiply–add, and the sums in [`dot8`]'s order).
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| std::arch::is_x86_feature_detected!("avx2"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Outcome of one level's iterations.
enum Step {
    /// The displacement (pixels of the level).
    Moved(f32, f32),
    /// The window has no texture in two directions.
    Flat,
    /// The point left the frame.
    Lost,
}

/// Lucas–Kanade on one level: the displacement `d` of the window around `(px, py)`
/// in `from` that best matches `to`, from the start `d0`. The intensity offset
/// between the windows is eliminated from the normal equations (their bias block's
/// Schur complement: centred gradients and residuals).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn track_level(
    from: &GrayImage,
    to: &GrayImage,
    px: f32,
    py: f32,
    d0: (f32, f32),
    radius: usize,
    opt: &KltOptions,
    min_eigenvalue: Option<f32>,
    w: &mut Window,
) -> Step {
    let side = 2 * radius + 3;
    // Template with a rim for central differences.
    let rim = (radius + 1) as f32;
    sample_grid(from, px - rim, py - rim, side, side, &mut w.template);
    let inner = 2 * radius + 1;
    let stride = padded(inner);
    let n = (inner * inner) as f32;
    for j in 0..inner {
        let row = (j + 1) * side + 1;
        let (up, mid, down) = (
            &w.template[row - side..row - side + inner],
            &w.template[row - 1..row + inner + 1],
            &w.template[row + side..row + side + inner],
        );
        let out = j * stride..j * stride + inner;
        w.inner[out.clone()].copy_from_slice(&mid[1..inner + 1]);
        for (i, (gx, gy)) in (w.gx[out.clone()].iter_mut().zip(&mut w.gy[out])).enumerate() {
            *gx = 0.5 * (mid[i + 2] - mid[i]);
            *gy = 0.5 * (down[i] - up[i]);
        }
    }
    // The padding stays zero (its gradients weigh nothing).
    let (mgx, mgy) = (sum8(&w.gx) / n, sum8(&w.gy) / n);
    for j in 0..inner {
        w.gx[j * stride..j * stride + inner]
            .iter_mut()
            .for_each(|g| *g -= mgx);
        w.gy[j * stride..j * stride + inner]
            .iter_mut()
            .for_each(|g| *g -= mgy);
    }
    let (gxx, gxy, gyy) = (dot8(&w.gx, &w.gx), dot8(&w.gx, &w.gy), dot8(&w.gy, &w.gy));
    let det = gxx * gyy - gxy * gxy;
    let tr = gxx + gyy;
    let least = 0.5 * (tr - ((gxx - gyy) * (gxx - gyy) + 4.0 * gxy * gxy).sqrt());
    if det <= f32::EPSILON * tr * tr || min_eigenvalue.is_some_and(|m| least / n < m) {
        return Step::Flat;
    }
    let (ixx, ixy, iyy) = (gyy / det, -gxy / det, gxx / det);
    // b = Σ g (T - J): the template's part once. Centred gradients sum to zero, so
    // the residual's mean (the intensity offset) drops out.
    let (tx, ty) = (dot8(&w.gx, &w.inner), dot8(&w.gy, &w.inner));
    let (wl, hl) = (to.width as f32, to.height as f32);
    let (mut dx, mut dy) = d0;
    let rf = radius as f32;
    for _ in 0..opt.max_iterations {
        let (cx, cy) = (px + dx, py + dy);
        if !(cx >= 0.0 && cy >= 0.0 && cx <= wl && cy <= hl) {
            return Step::Lost;
        }
        sample_grid(to, cx - rf, cy - rf, stride, inner, &mut w.target);
        let (bx, by) = (tx - dot8(&w.gx, &w.target), ty - dot8(&w.gy, &w.target));
        let (sx, sy) = (ixx * bx + ixy * by, ixy * bx + iyy * by);
        dx += sx;
        dy += sy;
        if sx * sx + sy * sy < opt.epsilon * opt.epsilon {
            break;
        }
    }
    Step::Moved(dx, dy)
}

/// [`track_one`] built for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn track_one_avx2(
    from: &Pyramid,
    to: &Pyramid,
    p: (f32, f32),
    guess: (f32, f32),
    opt: &KltOptions,
    w: &mut Window,
) -> Option<(f32, f32)> {
    track_one(from, to, p, guess, opt, w)
}

/// [`track_one`], on AVX2 where the CPU has it.
fn track_one_fast(
    from: &Pyramid,
    to: &Pyramid,
    p: (f32, f32),
    guess: (f32, f32),
    opt: &KltOptions,
    w: &mut Window,
) -> Option<(f32, f32)> {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU has AVX2 (checked at run time).
        return unsafe { track_one_avx2(from, to, p, guess, opt, w) };
    }
    track_one(from, to, p, guess, opt, w)
}

/// Coarse to fine over the pyramids: where `(x, y)` of `from` is in `to`, starting
/// from `guess` (full-resolution pixels).
#[inline(always)]
fn track_one(
    from: &Pyramid,
    to: &Pyramid,
    (x, y): (f32, f32),
    guess: (f32, f32),
    opt: &KltOptions,
    w: &mut Window,
) -> Option<(f32, f32)> {
    let levels = from.num_levels().min(to.num_levels());
    let radius = opt.window_radius.clamp(1, MAX_WINDOW_RADIUS);
    let top = (1u32 << (levels - 1)) as f32;
    let (mut dx, mut dy) = (guess.0 / top, guess.1 / top);
    for l in (0..levels).rev() {
        let s = (1u32 << l) as f32;
        let min_eig = (l == 0).then_some(opt.min_eigenvalue);
        match track_level(
            from.level(l),
            to.level(l),
            x / s,
            y / s,
            (dx, dy),
            radius,
            opt,
            min_eig,
            w,
        ) {
            Step::Moved(a, b) => (dx, dy) = (a, b),
            // A coarse level too blurred to hold the window keeps its start.
            Step::Flat if l > 0 => {}
            Step::Flat | Step::Lost => return None,
        }
        if l > 0 {
            dx *= 2.0;
            dy *= 2.0;
        }
    }
    let (nx, ny) = (x + dx, y + dy);
    let full = to.level(0);
    let margin = radius as f32;
    let inside = nx >= margin
        && ny >= margin
        && nx <= full.width as f32 - margin
        && ny <= full.height as f32 - margin;
    inside.then_some((nx, ny))
}

/// Tracks `points` of the frame `from` into the frame `to` (both pyramids of the
/// same number of levels and frame size); `None` where a point is lost: its window
/// is flat, it left the frame, or tracking it back misses it by more than
/// [`KltOptions::max_forward_backward_error`]. Each point is independent, so the
/// result does not depend on the thread count.
pub fn track_points(
    from: &Pyramid,
    to: &Pyramid,
    points: &[(f32, f32)],
    opt: &KltOptions,
) -> Vec<Option<TrackedPoint>> {
    let radius = opt.window_radius.clamp(1, MAX_WINDOW_RADIUS);
    points
        .par_iter()
        .map_init(
            || Window::new(radius),
            |w, &p| {
                let q = track_one_fast(from, to, p, (0.0, 0.0), opt, w)?;
                let back = track_one_fast(to, from, q, (p.0 - q.0, p.1 - q.1), opt, w)?;
                let fb = ((back.0 - p.0).powi(2) + (back.1 - p.1).powi(2)).sqrt();
                (fb <= opt.max_forward_backward_error).then_some(TrackedPoint {
                    x: q.0,
                    y: q.1,
                    forward_backward_error: fb,
                })
            },
        )
        .collect()
}

/// A track's first appearance, for aligning it again in later frames so that the
/// track does not drift: the window around its point in the frame where it was
/// found, with an affine warp's steepest-descent images and their Gauss–Newton
/// matrix, precomputed once (inverse compositional alignment, Baker & Matthews,
/// IJCV 2004, §3.2; an affine window against the first frame, as Shi & Tomasi,
/// CVPR 1994, monitor their features). Intensities are normalised to zero mean and
/// unit variance, so that exposure changes along the track do not matter.
#[derive(Clone, Debug)]
pub struct AnchorPatch {
    radius: usize,
    template: Vec<f32>,
    /// `∇T · ∂W/∂p_q` over the window, for `p = (a11, a12, a21, a22, tx, ty)`.
    steepest: [Vec<f32>; 6],
    hessian_inv: nalgebra::Matrix6<f32>,
}

/// Where [`AnchorPatch::align`] put the track: its point, the affine map from
/// the anchor window's offsets to the frame's (row-major 2x2), and the normalised
/// correlation of the aligned windows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnchorAlignment {
    pub x: f32,
    pub y: f32,
    pub affine: [f32; 4],
    pub correlation: f32,
}

impl AnchorPatch {
    /// The window of `radius` around `(x, y)` of `frame` (full resolution); `None`
    /// where it is flat or reaches past the frame.
    pub fn new(frame: &GrayImage, x: f32, y: f32, radius: usize) -> Option<Self> {
        let radius = radius.clamp(1, MAX_WINDOW_RADIUS);
        let side = 2 * radius + 3;
        let rim = (radius + 1) as f32;
        if x < rim + 1.0 || y < rim + 1.0 {
            return None;
        }
        if x > frame.width as f32 - rim - 1.0 || y > frame.height as f32 - rim - 1.0 {
            return None;
        }
        let mut full = vec![0.0; side * side];
        sample_grid(frame, x - rim, y - rim, side, side, &mut full);
        let inner = 2 * radius + 1;
        // Normalised by the window's own statistics (not its rim's), so that the
        // template and its gradients share one scale.
        let window = |k: usize| {
            (k / side).clamp(1, inner) == k / side && (k % side).clamp(1, inner) == k % side
        };
        let n = (inner * inner) as f32;
        let mean = (0..side * side)
            .filter(|&k| window(k))
            .map(|k| full[k])
            .sum::<f32>()
            / n;
        let var = (0..side * side)
            .filter(|&k| window(k))
            .map(|k| (full[k] - mean) * (full[k] - mean))
            .sum::<f32>()
            / n;
        if var <= 1e-12 {
            return None;
        }
        let inv = var.sqrt().recip();
        full.iter_mut().for_each(|a| *a = (*a - mean) * inv);
        let r = radius as f32;
        let mut template = Vec::with_capacity(inner * inner);
        let mut steepest: [Vec<f32>; 6] = Default::default();
        for j in 0..inner {
            for i in 0..inner {
                let c = (j + 1) * side + i + 1;
                let gx = 0.5 * (full[c + 1] - full[c - 1]);
                let gy = 0.5 * (full[c + side] - full[c - side]);
                let (u, v) = (i as f32 - r, j as f32 - r);
                template.push(full[c]);
                for (q, sd) in [gx * u, gx * v, gy * u, gy * v, gx, gy]
                    .into_iter()
                    .enumerate()
                {
                    steepest[q].push(sd);
                }
            }
        }
        // The normalisation of the aligned window takes out its mean and its
        // component along the template: the steepest-descent images lose theirs
        // too ("project out", Baker & Matthews §3.3 for linear appearance), or
        // Gauss–Newton converges only linearly.
        for sd in steepest.iter_mut() {
            let mean = sum8(sd) / n;
            let along = dot8(sd, &template) / n;
            for (v, t) in sd.iter_mut().zip(&template) {
                *v -= mean + along * t;
            }
        }
        let mut h = nalgebra::Matrix6::<f32>::zeros();
        for a in 0..6 {
            for b in 0..6 {
                h[(a, b)] = dot8(&steepest[a], &steepest[b]);
            }
        }
        let hessian_inv = h.try_inverse()?;
        Some(Self {
            radius,
            template,
            steepest,
            hessian_inv,
        })
    }

    /// Aligns the anchor window in `frame` (full resolution) from the point
    /// `guess` and the affine map `affine`; `None` where the window leaves the
    /// frame or the iterations diverge.
    pub fn align(
        &self,
        frame: &GrayImage,
        guess: (f32, f32),
        affine: [f32; 4],
        max_iterations: usize,
        epsilon: f32,
    ) -> Option<AnchorAlignment> {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: the CPU has AVX2 (checked at run time).
            return unsafe { self.align_avx2(frame, guess, affine, max_iterations, epsilon) };
        }
        self.align_impl(frame, guess, affine, max_iterations, epsilon)
    }

    /// [`AnchorPatch::align`] built for AVX2 (the same results).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn align_avx2(
        &self,
        frame: &GrayImage,
        guess: (f32, f32),
        affine: [f32; 4],
        max_iterations: usize,
        epsilon: f32,
    ) -> Option<AnchorAlignment> {
        self.align_impl(frame, guess, affine, max_iterations, epsilon)
    }

    #[inline(always)]
    fn align_impl(
        &self,
        frame: &GrayImage,
        guess: (f32, f32),
        affine: [f32; 4],
        max_iterations: usize,
        epsilon: f32,
    ) -> Option<AnchorAlignment> {
        let inner = 2 * self.radius + 1;
        let r = self.radius as f32;
        let (mut cx, mut cy) = guess;
        let [mut a11, mut a12, mut a21, mut a22] = affine;
        let mut buffer = [0.0f32; (2 * MAX_WINDOW_RADIUS + 1) * (2 * MAX_WINDOW_RADIUS + 1)];
        let warped = &mut buffer[..inner * inner];
        let (w, h) = (frame.width as f32, frame.height as f32);
        let mut correlation = 0.0;
        let mut converged = false;
        for it in 0..=max_iterations {
            // The window's corners bound it: all inside the frame.
            let reach = r * (a11.abs() + a12.abs()).max(a21.abs() + a22.abs()) + 1.0;
            if !(cx > reach && cy > reach && cx < w - reach && cy < h - reach) {
                return None;
            }
            // Inside the frame by a pixel, so the four neighbours of every sample
            // exist: no clamping.
            let stride = frame.width;
            for j in 0..inner {
                let v = j as f32 - r;
                // Pixel-index coordinates of the row's first sample, and the step.
                let (mut x, mut y) = (cx - r * a11 + a12 * v - 0.5, cy - r * a21 + a22 * v - 0.5);
                for out in &mut warped[j * inner..(j + 1) * inner] {
                    // Positive: truncation is the floor.
                    let (x0, y0) = (x as usize, y as usize);
                    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
                    let k = y0 * stride + x0;
                    let d = &frame.data;
                    let top = d[k] + fx * (d[k + 1] - d[k]);
                    let bottom = d[k + stride] + fx * (d[k + stride + 1] - d[k + stride]);
                    *out = top + fy * (bottom - top);
                    x += a11;
                    y += a21;
                }
            }
            // The warped window normalised, `(J - mean) / sd`, enters only through
            // dot products with zero-mean images (the steepest-descent images and
            // the template): `Σ s (J - mean) / sd = Σ s J / sd`.
            let nf = (inner * inner) as f32;
            let mean = sum8(warped) / nf;
            let var = dot8(warped, warped) / nf - mean * mean;
            if var <= 1e-12 {
                return None;
            }
            let inv = var.sqrt().recip();
            // e = J_normalised - T; Σ s T = 0 for the projected-out images.
            let b = nalgebra::Vector6::from_fn(|q, _| dot8(&self.steepest[q], warped) * inv);
            correlation = dot8(&self.template, warped) * inv / nf;
            if converged || it == max_iterations {
                break;
            }
            let d = self.hessian_inv * b;
            // W <- W o dW^-1: A' = A (I + D)^-1, c' = c - A' d.
            let (d11, d12, d21, d22) = (1.0 + d[0], d[1], d[2], 1.0 + d[3]);
            let det = d11 * d22 - d12 * d21;
            if det.abs() < 1e-3 {
                return None;
            }
            let (i11, i12, i21, i22) = (d22 / det, -d12 / det, -d21 / det, d11 / det);
            let n11 = a11 * i11 + a12 * i21;
            let n12 = a11 * i12 + a12 * i22;
            let n21 = a21 * i11 + a22 * i21;
            let n22 = a21 * i12 + a22 * i22;
            (a11, a12, a21, a22) = (n11, n12, n21, n22);
            let (sx, sy) = (a11 * d[4] + a12 * d[5], a21 * d[4] + a22 * d[5]);
            cx -= sx;
            cy -= sy;
            if !(cx.is_finite() && cy.is_finite()) {
                return None;
            }
            // Once converged, one more pass scores the final window.
            converged = sx * sx + sy * sy < epsilon * epsilon && d.norm() < epsilon;
        }
        Some(AnchorAlignment {
            x: cx,
            y: cy,
            affine: [a11, a12, a21, a22],
            correlation,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture: a sum of Gaussian blobs, rendered exactly through
    /// `source` (frame pixel to texture point), so that a moved frame is rendered,
    /// not resampled.
    fn texture_through(
        w: usize,
        h: usize,
        source: impl Fn(f32, f32) -> (f32, f32),
        gain: f32,
        bias: f32,
    ) -> GrayImage {
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f32) / (1u64 << 31) as f32
        };
        let blobs: Vec<(f32, f32, f32, f32)> = (0..400)
            .map(|_| {
                (
                    next() * w as f32,
                    next() * h as f32,
                    2.0 + 4.0 * next(),
                    next() - 0.5,
                )
            })
            .collect();
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = source(x as f32 + 0.5, y as f32 + 0.5);
                let mut s = 0.5;
                for &(bx, by, r, a) in &blobs {
                    let d2 = (u - bx).powi(2) + (v - by).powi(2);
                    if d2 < 16.0 * r * r {
                        s += a * (-d2 / (2.0 * r * r)).exp();
                    }
                }
                img.data[y * w + x] = gain * s + bias;
            }
        }
        img
    }

    fn texture(w: usize, h: usize, dx: f32, dy: f32, gain: f32, bias: f32) -> GrayImage {
        texture_through(w, h, |x, y| (x - dx, y - dy), gain, bias)
    }

    /// The anchor window found again under a rotation of 8°, a zoom of 5 % and an
    /// exposure change, from a start 1.5 px off: the point within a few hundredths
    /// of a pixel, the affine map within a percent, in a handful of iterations
    /// (Gauss–Newton converges quadratically once the photometric normalisation is
    /// projected out of the steepest-descent images).
    #[test]
    fn anchors_are_aligned_under_affine_change() {
        let (w, h) = (160, 120);
        let a = texture(w, h, 0.0, 0.0, 1.0, 0.0);
        let (c, s) = (
            8f32.to_radians().cos() * 1.05,
            8f32.to_radians().sin() * 1.05,
        );
        // Frame 2 = frame 1 under x' = M (x - o) + o + t.
        let (o, t) = ((80.0f32, 60.0f32), (3.2f32, -2.1f32));
        let det = c * c + s * s;
        let inv = |x: f32, y: f32| {
            let (u, v) = (x - o.0 - t.0, y - o.1 - t.1);
            ((c * u + s * v) / det + o.0, (-s * u + c * v) / det + o.1)
        };
        let b = texture_through(w, h, inv, 0.8, 0.1);
        let mut worst = 0.0f32;
        let mut aligned = 0;
        for &(px, py) in &[
            (60.0f32, 50.0f32),
            (90.0, 70.0),
            (75.0, 45.0),
            (100.0, 55.0),
        ] {
            let Some(anchor) = AnchorPatch::new(&a, px, py, 7) else {
                continue;
            };
            let truth = (
                c * (px - o.0) - s * (py - o.1) + o.0 + t.0,
                s * (px - o.0) + c * (py - o.1) + o.1 + t.1,
            );
            let start = (truth.0 + 1.0, truth.1 - 1.1);
            let r = anchor
                .align(&b, start, [1.0, 0.0, 0.0, 1.0], 10, 1e-4)
                .unwrap();
            let e = ((r.x - truth.0).powi(2) + (r.y - truth.1).powi(2)).sqrt();
            worst = worst.max(e);
            for (got, want) in r.affine.iter().zip([c, -s, s, c]) {
                assert!(
                    (got - want).abs() < 0.01,
                    "{:?} vs {:?}",
                    r.affine,
                    [c, -s, s, c]
                );
            }
            assert!(r.correlation > 0.99, "{}", r.correlation);
            aligned += 1;
        }
        assert!(
            aligned >= 3 && worst < 0.05,
            "{aligned} aligned, worst {worst} px"
        );
        // A window of another place does not correlate.
        let anchor = AnchorPatch::new(&a, 60.0, 50.0, 7).unwrap();
        let r = anchor.align(&a, (110.0, 80.0), [1.0, 0.0, 0.0, 1.0], 5, 0.001);
        assert!(r.is_none_or(|r| r.correlation < 0.8 || (r.x - 110.0).abs() > 3.0));
    }

    /// A known shift, large for the window, with a change of exposure: recovered to
    /// a few hundredths of a pixel at every point with texture.
    #[test]
    fn shifts_are_recovered_across_levels() {
        let (w, h) = (160, 120);
        let (tx, ty) = (9.3f32, -6.6f32);
        let a = Pyramid::new(texture(w, h, 0.0, 0.0, 1.0, 0.0), 4, 16);
        let b = Pyramid::new(texture(w, h, tx, ty, 1.0, 0.08), 4, 16);
        let pts: Vec<(f32, f32)> = (0..8)
            .flat_map(|j| (0..10).map(move |i| (30.0 + 11.0 * i as f32, 30.0 + 8.0 * j as f32)))
            .collect();
        let out = track_points(&a, &b, &pts, &KltOptions::default());
        let mut tracked = 0;
        for (p, t) in pts.iter().zip(&out) {
            let Some(t) = t else { continue };
            tracked += 1;
            let e = ((t.x - p.0 - tx).powi(2) + (t.y - p.1 - ty).powi(2)).sqrt();
            assert!(e < 0.05, "{p:?}: error {e} px");
        }
        assert!(tracked >= 70, "{tracked} of {} tracked", pts.len());
    }

    /// Points on a flat patch, or carried out of the frame, are reported lost.
    #[test]
    fn flat_and_departing_points_are_lost() {
        let (w, h) = (120, 90);
        let mut img = texture(w, h, 0.0, 0.0, 1.0, 0.0);
        for y in 0..40 {
            for x in 0..40 {
                img.data[y * w + x] = 0.3;
            }
        }
        let a = Pyramid::new(img.clone(), 3, 16);
        let out = track_points(
            &a,
            &a,
            &[(20.0, 20.0), (80.0, 60.0)],
            &KltOptions::default(),
        );
        assert!(out[0].is_none());
        let t = out[1].expect("textured point tracked onto itself");
        assert!((t.x - 80.0).abs() < 1e-3 && (t.y - 60.0).abs() < 1e-3);
        // Shifted 20 px left: a point near the left edge leaves the frame.
        let b = Pyramid::new(texture(w, h, -20.0, 0.0, 1.0, 0.0), 3, 16);
        let out = track_points(&a, &b, &[(15.0, 60.0)], &KltOptions::default());
        assert!(out[0].is_none());
    }

    /// The AVX2 builds give the portable ones' results bit for bit (the tracks do
    /// not depend on the CPU).
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_builds_match_the_portable_ones() {
        if !has_avx2() {
            return;
        }
        let (w, h) = (160, 120);
        let a = Pyramid::new(texture(w, h, 0.0, 0.0, 1.0, 0.0), 4, 16);
        let b = Pyramid::new(texture(w, h, 4.3, -2.2, 0.9, 0.05), 4, 16);
        let opt = KltOptions::default();
        let mut w1 = Window::new(opt.window_radius);
        let mut w2 = Window::new(opt.window_radius);
        let mut compared = 0;
        for j in 0..6 {
            for i in 0..8 {
                let p = (25.0 + 15.0 * i as f32 + 0.3, 25.0 + 14.0 * j as f32 + 0.7);
                let x = track_one(&a, &b, p, (0.0, 0.0), &opt, &mut w1);
                // SAFETY: AVX2 checked above.
                let y = unsafe { track_one_avx2(&a, &b, p, (0.0, 0.0), &opt, &mut w2) };
                assert_eq!(
                    x.map(|q| (q.0.to_bits(), q.1.to_bits())),
                    y.map(|q| (q.0.to_bits(), q.1.to_bits()))
                );
                let Some(anchor) = AnchorPatch::new(a.level(0), p.0, p.1, 7) else {
                    continue;
                };
                let start = (p.0 + 4.0, p.1 - 2.0);
                let u = anchor.align_impl(b.level(0), start, [1.0, 0.0, 0.0, 1.0], 10, 1e-3);
                // SAFETY: AVX2 checked above.
                let v =
                    unsafe { anchor.align_avx2(b.level(0), start, [1.0, 0.0, 0.0, 1.0], 10, 1e-3) };
                assert_eq!(format!("{u:?}"), format!("{v:?}"));
                compared += 1;
            }
        }
        assert!(compared > 30, "{compared}");
    }
}
