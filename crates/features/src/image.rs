//! A single-channel floating-point image and the filters the scale space needs.

use rayon::prelude::*;

/// A grey image with intensities in `[0, 1]`, stored row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl GrayImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// Wraps row-major data; `None` if the size does not match.
    pub fn from_data(width: usize, height: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == width * height).then_some(Self {
            width,
            height,
            data,
        })
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    #[inline]
    pub fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Bilinear sample at continuous array coordinates (pixel centres at integers), clamped.
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let x = x.clamp(0.0, (self.width - 1) as f32);
        let y = y.clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let a = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let b = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        a * (1.0 - fy) + b * fy
    }

    /// Standard deviation of the intensities (a measure of texture).
    pub fn std_dev(&self) -> f32 {
        let n = self.data.len().max(1) as f64;
        let mean = self.data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = self
            .data
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        var.sqrt() as f32
    }

    /// Every second pixel in both directions (the SIFT octave step, after blurring).
    pub fn decimate(&self) -> GrayImage {
        let (w, h) = (self.width.div_ceil(2), self.height.div_ceil(2));
        let mut out = GrayImage::new(w, h);
        out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let src = self.row(2 * y);
            for (x, v) in row.iter_mut().enumerate() {
                *v = src[2 * x];
            }
        });
        out
    }

    /// Mean of 2x2 blocks (anti-aliased halving, used to downscale large inputs).
    pub fn half_box(&self) -> GrayImage {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut out = GrayImage::new(w.max(1), h.max(1));
        out.data
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(y, row)| {
                let (a, b) = (
                    self.row((2 * y).min(self.height - 1)),
                    self.row((2 * y + 1).min(self.height - 1)),
                );
                for (x, v) in row.iter_mut().enumerate() {
                    *v = 0.25 * (a[2 * x] + a[2 * x + 1] + b[2 * x] + b[2 * x + 1]);
                }
            });
        out
    }

    /// Resizes so that the longer side is at most `max_size` (anti-aliased by a
    /// Gaussian prefilter, then bilinear sampling). Returns the image and the scale
    /// factors `(sx, sy)` from new to original pixel coordinates.
    pub fn downscale_to(&self, max_size: usize) -> (GrayImage, f64, f64) {
        let long = self.width.max(self.height);
        if max_size == 0 || long <= max_size {
            return (self.clone(), 1.0, 1.0);
        }
        let s = max_size as f64 / long as f64;
        let (w, h) = (
            ((self.width as f64 * s).round() as usize).max(1),
            ((self.height as f64 * s).round() as usize).max(1),
        );
        let (sx, sy) = (self.width as f64 / w as f64, self.height as f64 / h as f64);
        let f = sx.max(sy);
        let sigma = (0.5 * (f * f - 1.0).max(0.0).sqrt()) as f32;
        let blurred = self.gaussian_blur(sigma.max(0.3));
        let mut out = GrayImage::new(w, h);
        out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            // Pixel centres: new (x + 0.5) maps to original (x + 0.5) * sx, array coordinate minus 0.5.
            let oy = ((y as f64 + 0.5) * sy - 0.5) as f32;
            for (x, v) in row.iter_mut().enumerate() {
                *v = blurred.sample(((x as f64 + 0.5) * sx - 0.5) as f32, oy);
            }
        });
        (out, sx, sy)
    }

    /// Bilinear upsampling by 2 (array coordinates: output pixel i sits at input i/2).
    pub fn upsample2(&self) -> GrayImage {
        let (w, h) = (self.width * 2, self.height * 2);
        let mut out = GrayImage::new(w, h);
        out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let sy = y as f32 * 0.5;
            for (x, v) in row.iter_mut().enumerate() {
                *v = self.sample(x as f32 * 0.5, sy);
            }
        });
        out
    }

    /// Separable Gaussian blur with standard deviation `sigma` (pixels), edges clamped.
    pub fn gaussian_blur(&self, sigma: f32) -> GrayImage {
        if sigma <= 0.0 {
            return self.clone();
        }
        let kernel = gaussian_kernel(sigma);
        let r = kernel.len() / 2;
        let (w, h) = (self.width, self.height);
        // Bands of rows in parallel: each band filters the rows it needs horizontally
        // into a band-local buffer (reused per thread), then vertically into the
        // output; the inner loops run tap by tap over contiguous rows so they vectorise.
        const BAND: usize = 32;
        let mut out = GrayImage::new(w, h);
        out.data.par_chunks_mut(w * BAND).enumerate().for_each_init(
            || (vec![0f32; w + 2 * r], Vec::<f32>::new()),
            |(padded, horiz), (band, orows)| {
                blur_band(self, &kernel, band * BAND, orows, padded, horiz)
            },
        );
        out
    }
}

/// Filters the output rows `orows` (starting at row `y0`): horizontal pass of the
/// rows they need into `horiz`, then the vertical pass. Compiled three times — for
/// AVX-512 and for AVX2 + FMA, chosen at run time, and for the baseline target; no
/// contraction into FMA, so every version gives the same bits.
fn blur_band(
    img: &GrayImage,
    kernel: &[f32],
    y0: usize,
    orows: &mut [f32],
    padded: &mut [f32],
    horiz: &mut Vec<f32>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { blur_band_avx512(img, kernel, y0, orows, padded, horiz) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { blur_band_avx2(img, kernel, y0, orows, padded, horiz) };
            return;
        }
    }
    blur_band_impl(img, kernel, y0, orows, padded, horiz)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn blur_band_avx512(
    img: &GrayImage,
    kernel: &[f32],
    y0: usize,
    orows: &mut [f32],
    padded: &mut [f32],
    horiz: &mut Vec<f32>,
) {
    blur_band_impl(img, kernel, y0, orows, padded, horiz)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn blur_band_avx2(
    img: &GrayImage,
    kernel: &[f32],
    y0: usize,
    orows: &mut [f32],
    padded: &mut [f32],
    horiz: &mut Vec<f32>,
) {
    blur_band_impl(img, kernel, y0, orows, padded, horiz)
}

#[inline(always)]
fn blur_band_impl(
    img: &GrayImage,
    kernel: &[f32],
    y0: usize,
    orows: &mut [f32],
    padded: &mut [f32],
    horiz: &mut Vec<f32>,
) {
    let (w, h) = (img.width, img.height);
    let r = kernel.len() / 2;
    let rows = orows.len() / w;
    let (src0, src1) = (y0 as isize - r as isize, (y0 + rows + r) as isize);
    horiz.clear();
    horiz.resize(((src1 - src0) as usize) * w, 0.0);
    for (k, sy) in (src0..src1).enumerate() {
        let src = img.row(sy.clamp(0, h as isize - 1) as usize);
        for (i, p) in padded.iter_mut().enumerate() {
            *p = src[i.saturating_sub(r).min(w - 1)];
        }
        let out = &mut horiz[k * w..(k + 1) * w];
        for (t, &kv) in kernel.iter().enumerate() {
            for (o, &s) in out.iter_mut().zip(&padded[t..t + w]) {
                *o += kv * s;
            }
        }
    }
    for (yy, orow) in orows.chunks_mut(w).enumerate() {
        for (t, &kv) in kernel.iter().enumerate() {
            let src = &horiz[(yy + t) * w..(yy + t + 1) * w];
            for (o, &s) in orow.iter_mut().zip(src) {
                *o += kv * s;
            }
        }
    }
}

/// Normalised Gaussian kernel of radius `ceil(4 sigma)`.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (4.0 * sigma).ceil().max(1.0) as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    for v in k.iter_mut() {
        *v /= s;
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_preserves_mean_and_smooths() {
        let mut img = GrayImage::new(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                img.data[y * 64 + x] = if (x / 4 + y / 4) % 2 == 0 { 1.0 } else { 0.0 };
            }
        }
        let b = img.gaussian_blur(2.0);
        let m0: f32 = img.data.iter().sum::<f32>() / img.data.len() as f32;
        let m1: f32 = b.data.iter().sum::<f32>() / b.data.len() as f32;
        assert!((m0 - m1).abs() < 0.01);
        assert!(b.std_dev() < 0.2 * img.std_dev());
        // A constant image stays constant.
        let c = GrayImage::from_data(10, 10, vec![0.3; 100])
            .unwrap()
            .gaussian_blur(1.5);
        assert!(c.data.iter().all(|&v| (v - 0.3).abs() < 1e-6));
    }
}
