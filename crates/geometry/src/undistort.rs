//! Undistortion to a pinhole camera, for tools that only take pinhole images (most
//! NeRF / Gaussian-splatting trainers). The pinhole camera keeps the image size and
//! is chosen, as COLMAP's undistorter does with no blank pixels allowed, so that
//! every output pixel looks at a pixel of the input image.

use crate::{Camera, CameraError, CameraModel};
use nalgebra::{Vector2, Vector3};

/// Samples along each image edge used to bound the undistorted image.
const EDGE_SAMPLES: usize = 64;

/// The least focal length of the undistorted camera, as a fraction of the
/// distorted camera's (per axis). A pinhole image of a wide fisheye that reached
/// its edges would squeeze the middle of the photo into a few pixels (a 160° lens:
/// 0.23 of its focal); the field is cropped instead, trading the periphery for
/// three quarters of the photo's sharpness at its centre (the 160° lens keeps 121°
/// across its width). Lenses that reach their edges with less squeezing are not
/// cropped: quarter-size Strecha photos warped through barrel distortion of 5–10 %
/// at the corners, or a mild fisheye, need 0.89–0.98.
pub const MIN_FOCAL_SCALE: f64 = 0.75;

/// The PINHOLE camera of the same size whose field of view is the largest
/// axis-aligned rectangle of undistorted normalised coordinates seen by every
/// edge of `cam`'s image (so the undistorted image has no blank pixels), cropped to
/// a focal of at least [`MIN_FOCAL_SCALE`] times `cam`'s, with its principal point
/// then as near to `cam`'s as the rectangle allows. Edge points that no
/// perspective ray reaches (a fisheye's, more than 90° off the axis) do not bound
/// it. A pinhole camera maps to itself.
pub fn undistorted_pinhole(cam: &Camera) -> Result<Camera, CameraError> {
    let (w, h) = (cam.width as f64, cam.height as f64);
    if cam.width == 0 || cam.height == 0 {
        return Err(CameraError::InvalidParam {
            name: "width/height",
            value: 0.0,
            why: "an undistorted camera needs the image size",
        });
    }
    if cam.is_pinhole() {
        let c = cam.principal_point();
        return Camera::new(
            CameraModel::Pinhole,
            cam.width,
            cam.height,
            &[cam.fx(), cam.fy(), c.x, c.y],
        );
    }
    let mut left = f64::NEG_INFINITY;
    let mut right = f64::INFINITY;
    let mut top = f64::NEG_INFINITY;
    let mut bottom = f64::INFINITY;
    let ray = |x: f64, y: f64| -> Result<Option<Vector2<f64>>, CameraError> {
        match cam.unproject(&Vector2::new(x, y)) {
            Ok(n) => Ok(Some(n)),
            Err(CameraError::OutOfDomain) => Ok(None),
            Err(e) => Err(e),
        }
    };
    for k in 0..=EDGE_SAMPLES {
        let s = k as f64 / EDGE_SAMPLES as f64;
        if let Some(n) = ray(0.0, s * h)? {
            left = left.max(n.x);
        }
        if let Some(n) = ray(w, s * h)? {
            right = right.min(n.x);
        }
        if let Some(n) = ray(s * w, 0.0)? {
            top = top.max(n.y);
        }
        if let Some(n) = ray(s * w, h)? {
            bottom = bottom.min(n.y);
        }
    }
    if !(left.is_finite() && right.is_finite() && top.is_finite() && bottom.is_finite()) {
        return Err(CameraError::InvalidParam {
            name: "distortion",
            value: f64::INFINITY,
            why: "no point of an image edge lies within 90° of the axis: no pinhole image reaches them",
        });
    }
    if right <= left || bottom <= top {
        return Err(CameraError::InvalidParam {
            name: "distortion",
            value: right - left,
            why: "the undistorted image edges cross: the distortion cannot be inverted over the image",
        });
    }
    let fx = (w / (right - left)).max(MIN_FOCAL_SCALE * cam.fx());
    let fy = (h / (bottom - top)).max(MIN_FOCAL_SCALE * cam.fy());
    // The principal point where the rectangle puts it; where the field is cropped,
    // as near to the distorted camera's as the rectangle allows.
    let pp = cam.principal_point();
    let place = |c: f64, size: f64, f: f64, lo: f64, hi: f64| c.max(size - hi * f).min(-lo * f);
    Camera::new(
        CameraModel::Pinhole,
        cam.width,
        cam.height,
        &[
            fx,
            fy,
            place(pp.x, w, fx, left, right),
            place(pp.y, h, fy, top, bottom),
        ],
    )
}

/// For each pixel of the `pinhole` image (row-major, pixel centres at +0.5), the
/// position in the `distorted` image that it shows.
#[derive(Clone, Debug)]
pub struct UndistortionMap {
    pub width: usize,
    pub height: usize,
    /// Source position of each output pixel, in Parallax pixel coordinates.
    pub source: Vec<[f32; 2]>,
}

impl UndistortionMap {
    pub fn new(distorted: &Camera, pinhole: &Camera) -> Self {
        let (width, height) = (pinhole.width as usize, pinhole.height as usize);
        let mut source = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let n = pinhole
                    .unproject(&Vector2::new(x as f64 + 0.5, y as f64 + 0.5))
                    .unwrap_or_default();
                let p = distorted
                    .project(&Vector3::new(n.x, n.y, 1.0))
                    .unwrap_or(Vector2::new(-1.0, -1.0));
                source.push([p.x as f32, p.y as f32]);
            }
        }
        Self {
            width,
            height,
            source,
        }
    }

    /// Resamples an interleaved image with `C` channels (bilinear; clamped at the
    /// borders) into the pinhole image.
    pub fn remap<const C: usize>(
        &self,
        src_width: usize,
        src_height: usize,
        src: &[[u8; C]],
    ) -> Vec<[u8; C]> {
        assert_eq!(src.len(), src_width * src_height, "image size");
        let at = |x: isize, y: isize| -> &[u8; C] {
            let xi = x.clamp(0, src_width as isize - 1) as usize;
            let yi = y.clamp(0, src_height as isize - 1) as usize;
            &src[yi * src_width + xi]
        };
        self.source
            .iter()
            .map(|&[sx, sy]| {
                // Array coordinates: pixel centres at integers.
                let (fx, fy) = (sx - 0.5, sy - 0.5);
                let (x0, y0) = (fx.floor(), fy.floor());
                let (ax, ay) = (fx - x0, fy - y0);
                let (x0, y0) = (x0 as isize, y0 as isize);
                let (p00, p10) = (at(x0, y0), at(x0 + 1, y0));
                let (p01, p11) = (at(x0, y0 + 1), at(x0 + 1, y0 + 1));
                std::array::from_fn(|c| {
                    let top = p00[c] as f32 * (1.0 - ax) + p10[c] as f32 * ax;
                    let bot = p01[c] as f32 * (1.0 - ax) + p11[c] as f32 * ax;
                    (top * (1.0 - ay) + bot * ay).round().clamp(0.0, 255.0) as u8
                })
            })
            .collect()
    }
}

/// Moves a pixel of the `distorted` image to where the `pinhole` image shows it.
pub fn undistort_pixel(
    distorted: &Camera,
    pinhole: &Camera,
    pixel: &Vector2<f64>,
) -> Result<Vector2<f64>, CameraError> {
    let n = distorted.unproject(pixel)?;
    Ok(pinhole.image_from_normalized(&n))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth pattern over normalised coordinates.
    fn pattern(n: Vector2<f64>) -> f64 {
        127.5 + 100.0 * (9.0 * n.x).sin() * (7.0 * n.y).cos()
    }

    fn render(cam: &Camera) -> Vec<[u8; 1]> {
        let mut v = Vec::new();
        for y in 0..cam.height {
            for x in 0..cam.width {
                let n = cam
                    .unproject(&Vector2::new(x as f64 + 0.5, y as f64 + 0.5))
                    .unwrap();
                v.push([pattern(n).round() as u8]);
            }
        }
        v
    }

    #[test]
    fn pinhole_maps_to_itself() {
        let c = Camera::new(CameraModel::SimplePinhole, 640, 480, &[500.0, 321.0, 239.0]).unwrap();
        let p = undistorted_pinhole(&c).unwrap();
        assert_eq!(p.params(), &[500.0, 500.0, 321.0, 239.0]);
        let m = UndistortionMap::new(&c, &p);
        for (k, s) in m.source.iter().enumerate() {
            let (x, y) = ((k % 640) as f32 + 0.5, (k / 640) as f32 + 0.5);
            assert!((s[0] - x).abs() < 1e-3 && (s[1] - y).abs() < 1e-3);
        }
    }

    /// A fisheye 160° wide, whose corners are more than 90° off the axis: its
    /// pinhole image is cropped across the width to 3/4 of its focal, around the
    /// principal point, and every output pixel still samples inside the photo.
    #[test]
    fn wide_fisheye_is_cropped_not_squeezed() {
        let cam = Camera::new(
            CameraModel::SimpleRadialFisheye,
            640,
            480,
            &[240.0, 326.0, 236.5, 0.0],
        )
        .unwrap();
        assert_eq!(
            cam.unproject(&Vector2::new(0.0, 0.0)),
            Err(CameraError::OutOfDomain)
        );
        let pin = undistorted_pinhole(&cam).unwrap();
        // Cropped both ways: down the height (57° each side) the edges would need
        // a focal of 154 px.
        assert_eq!(pin.fx(), 180.0);
        assert_eq!(pin.fy(), 180.0);
        let m = UndistortionMap::new(&cam, &pin);
        assert!(m
            .source
            .iter()
            .all(|s| s[0] >= 0.0 && s[1] >= 0.0 && s[0] <= 640.0 && s[1] <= 480.0));
        // Across the width the principal point stays where it was.
        assert_eq!(pin.principal_point().x, 326.0);
    }

    /// An image rendered through a distorting camera, undistorted, matches the same
    /// pattern rendered directly through the pinhole camera; keypoints move onto it.
    #[test]
    fn undistorted_image_matches_the_pinhole_rendering() {
        for (model, params) in [
            (CameraModel::SimpleRadial, vec![400.0, 322.0, 238.0, -0.12]),
            (CameraModel::Radial, vec![400.0, 320.0, 240.0, 0.08, -0.02]),
            (
                CameraModel::OpenCv,
                vec![410.0, 395.0, 318.0, 243.0, -0.1, 0.02, 0.001, -0.0005],
            ),
            (
                CameraModel::FullOpenCv,
                vec![
                    536.0, 536.0, 342.3, 235.6, -0.266, -0.0386, 0.0018, -0.0003, 0.238, 0.01,
                    -0.005, 0.002,
                ],
            ),
            (
                CameraModel::OpenCvFisheye,
                vec![300.0, 300.0, 320.0, 240.0, 0.05, -0.01, 0.0, 0.0],
            ),
            (
                CameraModel::RadialFisheye,
                vec![300.0, 321.0, 239.0, 0.04, -0.005],
            ),
        ] {
            let cam = Camera::new(model, 640, 480, &params).unwrap();
            let pin = undistorted_pinhole(&cam).unwrap();
            let src = render(&cam);
            let out = UndistortionMap::new(&cam, &pin).remap(640, 480, &src);
            let want = render(&pin);
            let mean_err = out
                .iter()
                .zip(&want)
                .map(|(a, b)| (a[0] as f64 - b[0] as f64).abs())
                .sum::<f64>()
                / out.len() as f64;
            assert!(mean_err < 1.5, "{}: mean error {mean_err}", model.name());
            // No blank pixels: every output pixel samples inside the input image.
            let m = UndistortionMap::new(&cam, &pin);
            assert!(m
                .source
                .iter()
                .all(|s| s[0] >= -0.01 && s[1] >= -0.01 && s[0] <= 640.01 && s[1] <= 480.01));
            // A keypoint moves to where the pinhole camera projects its ray.
            let ray = Vector3::new(0.21, -0.13, 1.0);
            let k = cam.project(&ray).unwrap();
            let moved = undistort_pixel(&cam, &pin, &k).unwrap();
            assert!((moved - pin.project(&ray).unwrap()).norm() < 1e-6);
        }
    }
}
