//! Camera models with COLMAP's names, ids and parameter orders.
//!
//! Every model maps a point `X` in the camera frame to the normalised image
//! point `(u, v) = (X/Z, Y/Z)`, distorts it to `(ud, vd)`, and then to pixels
//! `(fx ud + cx, fy vd + cy)` (see the crate docs for the pixel convention).
//!
//! | id | name            | parameters                         |
//! |----|-----------------|------------------------------------|
//! | 0  | SIMPLE_PINHOLE  | f, cx, cy                          |
//! | 1  | PINHOLE         | fx, fy, cx, cy                     |
//! | 2  | SIMPLE_RADIAL   | f, cx, cy, k                       |
//! | 3  | RADIAL          | f, cx, cy, k1, k2                  |
//! | 4  | OPENCV          | fx, fy, cx, cy, k1, k2, p1, p2     |
//! | 5  | OPENCV_FISHEYE  | fx, fy, cx, cy, k1, k2, k3, k4     |
//! | 6  | FULL_OPENCV     | fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6 |
//! | 7  | FOV             | fx, fy, cx, cy, omega              |
//! | 8  | SIMPLE_RADIAL_FISHEYE | f, cx, cy, k                 |
//! | 9  | RADIAL_FISHEYE  | f, cx, cy, k1, k2                  |
//!
//! FULL_OPENCV is OpenCV's rational model (`calibrateCamera` with
//! `CALIB_RATIONAL_MODEL`): the radial factor `(1 + k1 r² + k2 r⁴ + k3 r⁶) /
//! (1 + k4 r² + k5 r⁴ + k6 r⁶)` and OPENCV's tangential terms; OpenCV's common
//! five-coefficient calibration `(k1, k2, p1, p2, k3)` is it with `k4 = k5 = k6 = 0`.
//! FOV is the field-of-view model of Devernay & Faugeras, "Straight lines have
//! to be straight" (MVA 2001); OPENCV_FISHEYE is the equidistant model with a
//! polynomial in the angle (Kannala & Brandt 2006), and SIMPLE_RADIAL_FISHEYE and
//! RADIAL_FISHEYE are the same with one focal length and the polynomial's first one
//! or two terms (`theta_d = theta (1 + k1 theta^2 + k2 theta^4)`), as in COLMAP.

use nalgebra::{Matrix2, Matrix2x3, SMatrix, Vector2, Vector3};
use std::fmt;
use std::str::FromStr;

/// Largest number of parameters of any supported model.
pub const MAX_PARAMS: usize = 12;

/// The camera model, with COLMAP's numeric id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    OpenCv,
    OpenCvFisheye,
    FullOpenCv,
    Fov,
    SimpleRadialFisheye,
    RadialFisheye,
}

impl CameraModel {
    pub const ALL: [CameraModel; 10] = [
        CameraModel::SimplePinhole,
        CameraModel::Pinhole,
        CameraModel::SimpleRadial,
        CameraModel::Radial,
        CameraModel::OpenCv,
        CameraModel::OpenCvFisheye,
        CameraModel::FullOpenCv,
        CameraModel::Fov,
        CameraModel::SimpleRadialFisheye,
        CameraModel::RadialFisheye,
    ];

    /// COLMAP's model id.
    pub fn id(self) -> i32 {
        match self {
            CameraModel::SimplePinhole => 0,
            CameraModel::Pinhole => 1,
            CameraModel::SimpleRadial => 2,
            CameraModel::Radial => 3,
            CameraModel::OpenCv => 4,
            CameraModel::OpenCvFisheye => 5,
            CameraModel::FullOpenCv => 6,
            CameraModel::Fov => 7,
            CameraModel::SimpleRadialFisheye => 8,
            CameraModel::RadialFisheye => 9,
        }
    }

    pub fn from_id(id: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.id() == id)
    }

    /// COLMAP's model name.
    pub fn name(self) -> &'static str {
        match self {
            CameraModel::SimplePinhole => "SIMPLE_PINHOLE",
            CameraModel::Pinhole => "PINHOLE",
            CameraModel::SimpleRadial => "SIMPLE_RADIAL",
            CameraModel::Radial => "RADIAL",
            CameraModel::OpenCv => "OPENCV",
            CameraModel::OpenCvFisheye => "OPENCV_FISHEYE",
            CameraModel::FullOpenCv => "FULL_OPENCV",
            CameraModel::Fov => "FOV",
            CameraModel::SimpleRadialFisheye => "SIMPLE_RADIAL_FISHEYE",
            CameraModel::RadialFisheye => "RADIAL_FISHEYE",
        }
    }

    #[inline]
    pub fn num_params(self) -> usize {
        self.param_names().len()
    }

    /// Parameter names in COLMAP's order.
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            CameraModel::SimplePinhole => &["f", "cx", "cy"],
            CameraModel::Pinhole => &["fx", "fy", "cx", "cy"],
            CameraModel::SimpleRadial => &["f", "cx", "cy", "k"],
            CameraModel::Radial => &["f", "cx", "cy", "k1", "k2"],
            CameraModel::OpenCv => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
            CameraModel::OpenCvFisheye => &["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"],
            CameraModel::FullOpenCv => &[
                "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
            ],
            CameraModel::Fov => &["fx", "fy", "cx", "cy", "omega"],
            CameraModel::SimpleRadialFisheye => &["f", "cx", "cy", "k"],
            CameraModel::RadialFisheye => &["f", "cx", "cy", "k1", "k2"],
        }
    }

    /// True when one focal length serves both axes.
    #[inline]
    pub fn single_focal(self) -> bool {
        matches!(
            self,
            CameraModel::SimplePinhole
                | CameraModel::SimpleRadial
                | CameraModel::Radial
                | CameraModel::SimpleRadialFisheye
                | CameraModel::RadialFisheye
        )
    }

    /// True for the equidistant fisheye models (OPENCV_FISHEYE,
    /// SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE): their distortion is a polynomial in
    /// the angle from the optical axis, not in the perspective radius.
    pub fn is_fisheye(self) -> bool {
        matches!(
            self,
            CameraModel::OpenCvFisheye
                | CameraModel::SimpleRadialFisheye
                | CameraModel::RadialFisheye
        )
    }

    /// How many focal lengths lead the parameters: 1, or 2 (`fx`, `fy`).
    #[inline]
    pub fn focal_count(self) -> usize {
        if self.single_focal() {
            1
        } else {
            2
        }
    }

    /// Index of the first distortion parameter (after the focal lengths and the
    /// principal point).
    #[inline]
    pub fn extra_start(self) -> usize {
        self.focal_count() + 2
    }
}

impl fmt::Display for CameraModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CameraModel {
    type Err = CameraError;
    fn from_str(s: &str) -> Result<Self, CameraError> {
        let upper = s.trim().to_ascii_uppercase();
        Self::ALL
            .into_iter()
            .find(|m| m.name() == upper)
            .ok_or_else(|| CameraError::UnknownModel(s.to_string()))
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("unknown camera model '{0}' (expected one of SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE, FULL_OPENCV, FOV, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE)")]
    UnknownModel(String),
    #[error("camera model {model} takes {expected} parameters ({names}), got {got}")]
    WrongParamCount {
        model: CameraModel,
        expected: usize,
        got: usize,
        names: String,
    },
    #[error("camera parameter {name} = {value} is invalid: {why}")]
    InvalidParam {
        name: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error(
        "malformed camera spec '{0}': expected MODEL:p1,p2,... (e.g. PINHOLE:800,800,320,240)"
    )]
    MalformedSpec(String),
    #[error("undistortion did not converge at normalised point ({0:.6}, {1:.6})")]
    UndistortionFailed(f64, f64),
    #[error("point is outside the domain of the camera model")]
    OutOfDomain,
    #[error("the camera is for {camera_width}x{camera_height} images, not {width}x{height} (another aspect ratio: a crop, not a resize)")]
    SizeMismatch {
        camera_width: u32,
        camera_height: u32,
        width: u32,
        height: u32,
    },
}

/// A projection with its analytic Jacobians.
#[derive(Clone, Copy, Debug)]
pub struct Projection {
    pub pixel: Vector2<f64>,
    /// d pixel / d point (camera frame).
    pub d_point: Matrix2x3<f64>,
    /// d pixel / d params; only the first `num_params` columns are meaningful.
    pub d_params: SMatrix<f64, 2, MAX_PARAMS>,
}

/// A camera: model, image size and parameters (COLMAP order).
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub model: CameraModel,
    pub width: u32,
    pub height: u32,
    params: [f64; MAX_PARAMS],
}

/// Distortion of a normalised point, with Jacobians w.r.t. the point and the
/// distortion parameters.
struct Distorted {
    p: Vector2<f64>,
    d_uv: Matrix2<f64>,
    d_extra: SMatrix<f64, 2, { MAX_PARAMS - 4 }>,
}

impl Camera {
    /// A camera with validated parameters. `width`/`height` may be 0 when unknown.
    pub fn new(
        model: CameraModel,
        width: u32,
        height: u32,
        params: &[f64],
    ) -> Result<Self, CameraError> {
        let names = model.param_names();
        if params.len() != names.len() {
            return Err(CameraError::WrongParamCount {
                model,
                expected: names.len(),
                got: params.len(),
                names: names.join(","),
            });
        }
        for (name, &value) in names.iter().zip(params) {
            if !value.is_finite() {
                return Err(CameraError::InvalidParam {
                    name,
                    value,
                    why: "not finite",
                });
            }
        }
        let nf = if model.single_focal() { 1 } else { 2 };
        for i in 0..nf {
            if params[i] <= 0.0 {
                return Err(CameraError::InvalidParam {
                    name: names[i],
                    value: params[i],
                    why: "focal length must be positive",
                });
            }
        }
        if model == CameraModel::Fov && !(0.0..std::f64::consts::PI).contains(&params[4]) {
            return Err(CameraError::InvalidParam {
                name: "omega",
                value: params[4],
                why: "must be in [0, pi)",
            });
        }
        let mut p = [0.0; MAX_PARAMS];
        p[..params.len()].copy_from_slice(params);
        Ok(Self {
            model,
            width,
            height,
            params: p,
        })
    }

    /// The camera for images of `width` x `height`: itself where its size is unknown
    /// (0) or the same, and scaled (focal lengths and principal point; the
    /// distortion lives in normalised coordinates) for a resized copy of its images,
    /// the aspect ratio the same to within a pixel of rounding. Another aspect ratio
    /// is a crop, whose principal point cannot be known: an error.
    pub fn for_image_size(&self, width: u32, height: u32) -> Result<Camera, CameraError> {
        let mut c = self.clone();
        c.width = width;
        c.height = height;
        if self.width == 0 || self.height == 0 || (self.width, self.height) == (width, height) {
            return Ok(c);
        }
        let (sx, sy) = (
            width as f64 / self.width as f64,
            height as f64 / self.height as f64,
        );
        // Rounding a resized side to whole pixels moves its scale by up to half a
        // pixel of the smaller image.
        let tolerance =
            0.5 / width.min(height).max(1) as f64 + 0.5 / self.width.min(self.height) as f64;
        if ((sx - sy) / sx).abs() > tolerance {
            return Err(CameraError::SizeMismatch {
                camera_width: self.width,
                camera_height: self.height,
                width,
                height,
            });
        }
        let n = if self.model.single_focal() { 1 } else { 2 };
        let scale = [sx, sy];
        let p = c.params_mut();
        if n == 1 {
            p[0] *= 0.5 * (sx + sy);
        } else {
            p[0] *= sx;
            p[1] *= sy;
        }
        p[n] *= scale[0];
        p[n + 1] *= scale[1];
        Ok(c)
    }

    /// A pinhole camera from a calibration matrix's entries.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self::new(CameraModel::Pinhole, 0, 0, &[fx, fy, cx, cy]).expect("valid pinhole parameters")
    }

    /// Parses `MODEL:p1,p2,...` (the command-line form), e.g. `PINHOLE:800,800,320,240`.
    pub fn parse_spec(spec: &str) -> Result<Self, CameraError> {
        let (name, rest) = spec
            .split_once(':')
            .ok_or_else(|| CameraError::MalformedSpec(spec.to_string()))?;
        let model: CameraModel = name.parse()?;
        let params: Result<Vec<f64>, _> =
            rest.split(',').map(|s| s.trim().parse::<f64>()).collect();
        let params = params.map_err(|_| CameraError::MalformedSpec(spec.to_string()))?;
        Self::new(model, 0, 0, &params)
    }

    #[inline]
    pub fn params(&self) -> &[f64] {
        &self.params[..self.model.num_params()]
    }

    pub fn params_mut(&mut self) -> &mut [f64] {
        let n = self.model.num_params();
        &mut self.params[..n]
    }

    #[inline]
    pub fn fx(&self) -> f64 {
        self.params[0]
    }

    #[inline]
    pub fn fy(&self) -> f64 {
        if self.model.single_focal() {
            self.params[0]
        } else {
            self.params[1]
        }
    }

    #[inline]
    pub fn principal_point(&self) -> Vector2<f64> {
        let i = if self.model.single_focal() { 1 } else { 2 };
        Vector2::new(self.params[i], self.params[i + 1])
    }

    /// The distortion parameters (after focal lengths and principal point).
    #[inline]
    pub fn extra_params(&self) -> &[f64] {
        &self.params[self.model.extra_start()..self.model.num_params()]
    }

    /// The calibration matrix `K` (ignoring distortion).
    pub fn calibration_matrix(&self) -> nalgebra::Matrix3<f64> {
        let c = self.principal_point();
        nalgebra::Matrix3::new(self.fx(), 0.0, c.x, 0.0, self.fy(), c.y, 0.0, 0.0, 1.0)
    }

    /// `K` in the convention where pixel centres sit at integers (OpenCV's and
    /// Strecha's): the principal point half a pixel less than here.
    pub fn calibration_matrix_integer_centres(&self) -> nalgebra::Matrix3<f64> {
        let mut k = self.calibration_matrix();
        k[(0, 2)] -= 0.5;
        k[(1, 2)] -= 0.5;
        k
    }

    /// True when the model has no distortion.
    pub fn is_pinhole(&self) -> bool {
        matches!(
            self.model,
            CameraModel::SimplePinhole | CameraModel::Pinhole
        )
    }

    /// Mean focal length, used to convert pixel thresholds to normalised units.
    pub fn mean_focal(&self) -> f64 {
        0.5 * (self.fx() + self.fy())
    }

    /// Sets the focal length (both of them for two-focal models).
    pub fn set_focal(&mut self, f: f64) {
        let n = self.model.focal_count();
        self.params_mut()[..n].iter_mut().for_each(|p| *p = f);
    }

    /// Sets the principal point `(cx, cy)`.
    pub fn set_principal_point(&mut self, c: Vector2<f64>) {
        let i = self.model.focal_count();
        self.params[i] = c.x;
        self.params[i + 1] = c.y;
    }

    fn distort(&self, u: f64, v: f64) -> Distorted {
        self.distorted::<true>(u, v)
    }

    /// The distorted point of [`Self::distort`] alone, without its Jacobians:
    /// projection without derivatives is what RANSAC scoring and cost evaluation
    /// call, and the Jacobians were most of the work.
    #[inline]
    fn distort_point(&self, u: f64, v: f64) -> Vector2<f64> {
        self.distorted::<false>(u, v).p
    }

    /// The distortion of `(u, v)`, with its Jacobians where `JACOBIANS` (else they
    /// are left at zero). One body for both, so the point is the same to the bit.
    #[inline]
    fn distorted<const JACOBIANS: bool>(&self, u: f64, v: f64) -> Distorted {
        let e = self.extra_params();
        let mut d_extra = SMatrix::<f64, 2, { MAX_PARAMS - 4 }>::zeros();
        let r2 = u * u + v * v;
        let uv = Vector2::new(u, v);
        let outer = || uv * uv.transpose();
        // `I s + outer * g`: the Jacobian of a radial factor `s` with `g = ds/d(r²) * 2`.
        let radial = |s: f64, g: f64| {
            if JACOBIANS {
                Matrix2::identity() * s + outer() * g
            } else {
                Matrix2::zeros()
            }
        };
        match self.model {
            CameraModel::SimplePinhole | CameraModel::Pinhole => Distorted {
                p: uv,
                d_uv: Matrix2::identity(),
                d_extra,
            },
            CameraModel::SimpleRadial | CameraModel::Radial => {
                let (k1, k2) = (e[0], if e.len() > 1 { e[1] } else { 0.0 });
                let s = 1.0 + k1 * r2 + k2 * r2 * r2;
                if JACOBIANS {
                    d_extra.set_column(0, &(uv * r2));
                    if e.len() > 1 {
                        d_extra.set_column(1, &(uv * r2 * r2));
                    }
                }
                Distorted {
                    p: uv * s,
                    d_uv: radial(s, 2.0 * k1 + 4.0 * k2 * r2),
                    d_extra,
                }
            }
            CameraModel::OpenCv | CameraModel::FullOpenCv => {
                let (k1, k2, p1, p2) = (e[0], e[1], e[2], e[3]);
                let r4 = r2 * r2;
                // Radial factor s = n / d, g = 2 ds/d(r²), and 1 / d (1 for OPENCV).
                let (s, g, inv_d) = if self.model == CameraModel::OpenCv {
                    (1.0 + k1 * r2 + k2 * r4, 2.0 * k1 + 4.0 * k2 * r2, 1.0)
                } else {
                    let (k3, k4, k5, k6) = (e[4], e[5], e[6], e[7]);
                    let r6 = r4 * r2;
                    let n = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
                    let d = 1.0 + k4 * r2 + k5 * r4 + k6 * r6;
                    let s = n / d;
                    if !JACOBIANS {
                        (s, 0.0, 0.0)
                    } else {
                        let dn = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4;
                        let dd = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
                        d_extra.set_column(4, &(uv * (r6 / d)));
                        d_extra.set_column(5, &(uv * (-s * r2 / d)));
                        d_extra.set_column(6, &(uv * (-s * r4 / d)));
                        d_extra.set_column(7, &(uv * (-s * r6 / d)));
                        (s, 2.0 * (dn - s * dd) / d, 1.0 / d)
                    }
                };
                let p = Vector2::new(
                    u * s + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u),
                    v * s + p1 * (r2 + 2.0 * v * v) + 2.0 * p2 * u * v,
                );
                if !JACOBIANS {
                    return Distorted {
                        p,
                        d_uv: Matrix2::zeros(),
                        d_extra,
                    };
                }
                let cross = g * u * v + 2.0 * p1 * u + 2.0 * p2 * v;
                let d_uv = Matrix2::new(
                    s + g * u * u + 2.0 * p1 * v + 6.0 * p2 * u,
                    cross,
                    cross,
                    s + g * v * v + 6.0 * p1 * v + 2.0 * p2 * u,
                );
                // d s / d k1, d k2: divided by FULL_OPENCV's denominator.
                d_extra.set_column(0, &(uv * (r2 * inv_d)));
                d_extra.set_column(1, &(uv * (r4 * inv_d)));
                d_extra.set_column(2, &Vector2::new(2.0 * u * v, r2 + 2.0 * v * v));
                d_extra.set_column(3, &Vector2::new(r2 + 2.0 * u * u, 2.0 * u * v));
                Distorted { p, d_uv, d_extra }
            }
            CameraModel::OpenCvFisheye
            | CameraModel::SimpleRadialFisheye
            | CameraModel::RadialFisheye => {
                let k = fisheye_coefficients(e);
                let r = r2.sqrt();
                let (s, h, theta_over_r, theta) = if r < 1e-8 {
                    (1.0, 2.0 * (k[0] - 1.0 / 3.0), 1.0, r)
                } else {
                    let theta = r.atan();
                    let (poly, dpoly) = fisheye_polynomial(&k, theta * theta);
                    let thetad = theta * poly;
                    let dthetad_dr = dpoly / (1.0 + r2);
                    let s = thetad / r;
                    let ds_dr = (dthetad_dr * r - thetad) / r2;
                    (s, ds_dr / r, theta / r, theta)
                };
                if JACOBIANS {
                    let t2 = theta * theta;
                    let mut tp = theta_over_r * t2;
                    for i in 0..e.len() {
                        d_extra.set_column(i, &(uv * tp));
                        tp *= t2;
                    }
                }
                Distorted {
                    p: uv * s,
                    d_uv: radial(s, h),
                    d_extra,
                }
            }
            CameraModel::Fov => {
                let (f, h, df_dw) = fov_factor(e[0], r2);
                if JACOBIANS {
                    d_extra.set_column(0, &(uv * df_dw));
                }
                Distorted {
                    p: uv * f,
                    d_uv: radial(f, h),
                    d_extra,
                }
            }
        }
    }

    /// Projects a point in the camera frame to pixels. `None` behind the camera.
    #[inline]
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(self.image_from_normalized(&Vector2::new(p.x / p.z, p.y / p.z)))
    }

    /// As [`Camera::project`], but also for points behind the camera (as
    /// [`Camera::project_with_jacobians_any_depth`], without the Jacobians); `None`
    /// only at zero or non-finite depth.
    #[inline]
    pub fn project_any_depth(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z == 0.0 || !p.z.is_finite() {
            return None;
        }
        Some(self.image_from_normalized(&Vector2::new(p.x / p.z, p.y / p.z)))
    }

    #[inline]
    pub fn image_from_normalized(&self, uv: &Vector2<f64>) -> Vector2<f64> {
        let d = self.distort_point(uv.x, uv.y);
        let c = self.principal_point();
        Vector2::new(self.fx() * d.x + c.x, self.fy() * d.y + c.y)
    }

    /// Projection with Jacobians w.r.t. the point and all parameters. `None` behind the camera.
    pub fn project_with_jacobians(&self, p: &Vector3<f64>) -> Option<Projection> {
        if p.z <= 0.0 {
            return None;
        }
        self.project_with_jacobians_any_depth(p)
    }

    /// As [`Camera::project_with_jacobians`], but also for points behind the camera
    /// (the projection through the centre continues smoothly), as bundle adjusters
    /// such as Ceres' BAL examples do; `None` only at zero depth.
    pub fn project_with_jacobians_any_depth(&self, p: &Vector3<f64>) -> Option<Projection> {
        if p.z == 0.0 || !p.z.is_finite() {
            return None;
        }
        let iz = 1.0 / p.z;
        let (u, v) = (p.x * iz, p.y * iz);
        let d = self.distort(u, v);
        let (fx, fy) = (self.fx(), self.fy());
        let c = self.principal_point();
        let pixel = Vector2::new(fx * d.p.x + c.x, fy * d.p.y + c.y);
        let d_uv_d_p = Matrix2x3::new(iz, 0.0, -u * iz, 0.0, iz, -v * iz);
        let f = Matrix2::new(fx, 0.0, 0.0, fy);
        let d_point = f * d.d_uv * d_uv_d_p;
        let mut d_params = SMatrix::<f64, 2, MAX_PARAMS>::zeros();
        let es = self.model.extra_start();
        if self.model.single_focal() {
            d_params.set_column(0, &d.p);
            d_params[(0, 1)] = 1.0;
            d_params[(1, 2)] = 1.0;
        } else {
            d_params[(0, 0)] = d.p.x;
            d_params[(1, 1)] = d.p.y;
            d_params[(0, 2)] = 1.0;
            d_params[(1, 3)] = 1.0;
        }
        let de = f * d.d_extra;
        for i in 0..(self.model.num_params() - es) {
            d_params.set_column(es + i, &de.column(i));
        }
        Some(Projection {
            pixel,
            d_point,
            d_params,
        })
    }

    /// Maps a pixel to its undistorted normalised image point `(X/Z, Y/Z)`.
    /// Iterative models report when the inversion does not converge.
    pub fn unproject(&self, pixel: &Vector2<f64>) -> Result<Vector2<f64>, CameraError> {
        let c = self.principal_point();
        let d = Vector2::new((pixel.x - c.x) / self.fx(), (pixel.y - c.y) / self.fy());
        self.undistort(&d)
    }

    /// The unit bearing vector of a pixel in the camera frame.
    pub fn unproject_bearing(&self, pixel: &Vector2<f64>) -> Result<Vector3<f64>, CameraError> {
        let n = self.unproject(pixel)?;
        Ok(Vector3::new(n.x, n.y, 1.0).normalize())
    }

    /// Inverts the distortion of a normalised point.
    pub fn undistort(&self, d: &Vector2<f64>) -> Result<Vector2<f64>, CameraError> {
        let e = self.extra_params();
        match self.model {
            CameraModel::SimplePinhole | CameraModel::Pinhole => Ok(*d),
            CameraModel::Fov => {
                let w = e[0];
                let rd2 = d.norm_squared();
                let factor = if w < 1e-4 {
                    // Series of tan(rd w) / (2 tan(w/2) rd) about w = 0.
                    1.0 + w * w * (rd2 / 3.0 - 1.0 / 12.0)
                } else if rd2 < 1e-16 {
                    w / (2.0 * (0.5 * w).tan())
                } else {
                    let rd = rd2.sqrt();
                    if rd * w >= std::f64::consts::FRAC_PI_2 {
                        return Err(CameraError::OutOfDomain);
                    }
                    (rd * w).tan() / (2.0 * (0.5 * w).tan() * rd)
                };
                Ok(d * factor)
            }
            CameraModel::OpenCvFisheye
            | CameraModel::SimpleRadialFisheye
            | CameraModel::RadialFisheye => {
                let k = fisheye_coefficients(e);
                let thetad = d.norm();
                if thetad < 1e-12 {
                    return Ok(*d);
                }
                // Newton on theta * poly(theta) = thetad.
                let mut theta = thetad;
                let mut converged = false;
                for _ in 0..100 {
                    let (poly, dpoly) = fisheye_polynomial(&k, theta * theta);
                    if dpoly <= 0.0 {
                        break;
                    }
                    let step = (theta * poly - thetad) / dpoly;
                    theta -= step;
                    if step.abs() < 1e-15 * (1.0 + theta.abs()) {
                        converged = true;
                        break;
                    }
                }
                if !converged || !theta.is_finite() || theta < 0.0 {
                    return Err(CameraError::UndistortionFailed(d.x, d.y));
                }
                if theta >= std::f64::consts::FRAC_PI_2 {
                    return Err(CameraError::OutOfDomain);
                }
                Ok(d * (theta.tan() / thetad))
            }
            CameraModel::SimpleRadial
            | CameraModel::Radial
            | CameraModel::OpenCv
            | CameraModel::FullOpenCv => {
                // Newton's method on distort(u) = d, started at u = d.
                let mut u = *d;
                for _ in 0..100 {
                    let dist = self.distort(u.x, u.y);
                    let r = dist.p - d;
                    if r.norm() < 1e-14 * (1.0 + d.norm()) {
                        return Self::on_monotone_branch(&dist.d_uv, &u, d);
                    }
                    let Some(inv) = dist.d_uv.try_inverse() else {
                        break;
                    };
                    u -= inv * r;
                    if !u.x.is_finite() || !u.y.is_finite() {
                        break;
                    }
                }
                let r = self.distort(u.x, u.y).p - d;
                if r.norm() < 1e-10 * (1.0 + d.norm()) {
                    Self::on_monotone_branch(&self.distort(u.x, u.y).d_uv, &u, d)
                } else {
                    Err(CameraError::UndistortionFailed(d.x, d.y))
                }
            }
        }
    }
}

impl Camera {
    /// An undistorted point is only valid on the branch of the distortion that is
    /// connected to the principal point (positive Jacobian, same direction as the
    /// distorted point); past a fold-over, Newton's method can land on another root.
    fn on_monotone_branch(
        d_uv: &Matrix2<f64>,
        u: &Vector2<f64>,
        d: &Vector2<f64>,
    ) -> Result<Vector2<f64>, CameraError> {
        if d_uv.determinant() > 0.0 && u.dot(d) >= 0.0 {
            Ok(*u)
        } else {
            Err(CameraError::OutOfDomain)
        }
    }
}

/// The equidistant models' coefficients `k1..k4` (those a model lacks are zero).
fn fisheye_coefficients(extra: &[f64]) -> [f64; 4] {
    let mut k = [0.0; 4];
    k[..extra.len()].copy_from_slice(extra);
    k
}

/// `poly(theta) = 1 + k1 t2 + k2 t2^2 + k3 t2^3 + k4 t2^4` at `t2 = theta^2`, and
/// `d (theta poly) / d theta`.
fn fisheye_polynomial(k: &[f64; 4], t2: f64) -> (f64, f64) {
    let poly = 1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])));
    let dpoly = 1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])));
    (poly, dpoly)
}

/// FOV distortion factor `atan(2 r tan(w/2)) / (w r)` at `r^2`, with
/// `(1/r) d factor/dr` and `d factor/dw`; series where it is singular.
fn fov_factor(w: f64, r2: f64) -> (f64, f64, f64) {
    if w < 1e-4 {
        // factor = 1 + w^2 (1/12 - r^2/3) + O(w^4)
        let f = 1.0 + w * w * (1.0 / 12.0 - r2 / 3.0);
        return (f, -2.0 * w * w / 3.0, 2.0 * w * (1.0 / 12.0 - r2 / 3.0));
    }
    let tan_half = (0.5 * w).tan();
    let a = 2.0 * tan_half;
    let da_dw = 1.0 + tan_half * tan_half;
    if r2 < 1e-16 {
        let f = a / w;
        return (f, -2.0 * a * a * a / (3.0 * w), (da_dw * w - a) / (w * w));
    }
    let r = r2.sqrt();
    let at = (a * r).atan();
    let f = at / (w * r);
    let q = 1.0 / (1.0 + a * a * r2);
    let df_dr = (a * r * q - at) / (w * r2);
    let df_dw = (da_dw * r * q * w - at) / (w * w * r);
    (f, df_dr / r, df_dw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Setting the principal point moves it alone, in every model, and the
    /// focal lengths and distortion parameters lie where `focal_count` and
    /// `extra_start` say.
    #[test]
    fn principal_point_is_set_and_distortion_follows_it() {
        for cam in cameras() {
            let mut moved = cam.clone();
            moved.set_principal_point(Vector2::new(301.5, 250.25));
            assert_eq!(moved.principal_point(), Vector2::new(301.5, 250.25));
            assert_eq!((moved.fx(), moved.fy()), (cam.fx(), cam.fy()));
            assert_eq!(moved.extra_params(), cam.extra_params());
            let names = cam.model.param_names();
            let focals = cam.model.focal_count();
            assert!(names[..focals]
                .iter()
                .all(|n| matches!(*n, "f" | "fx" | "fy")));
            assert_eq!(&names[focals..cam.model.extra_start()], &["cx", "cy"]);
            assert!(names[cam.model.extra_start()..]
                .iter()
                .all(|n| !matches!(*n, "f" | "fx" | "fy" | "cx" | "cy")));
        }
    }

    fn cameras() -> Vec<Camera> {
        let (w, h) = (640, 480);
        vec![
            Camera::new(CameraModel::SimplePinhole, w, h, &[500.0, 320.0, 240.0]).unwrap(),
            Camera::new(CameraModel::Pinhole, w, h, &[510.0, 495.0, 322.0, 238.0]).unwrap(),
            Camera::new(
                CameraModel::SimpleRadial,
                w,
                h,
                &[500.0, 320.0, 240.0, -0.08],
            )
            .unwrap(),
            Camera::new(
                CameraModel::Radial,
                w,
                h,
                &[500.0, 320.0, 240.0, -0.1, 0.02],
            )
            .unwrap(),
            Camera::new(
                CameraModel::OpenCv,
                w,
                h,
                &[505.0, 498.0, 321.0, 241.0, -0.12, 0.03, 0.001, -0.0015],
            )
            .unwrap(),
            Camera::new(
                CameraModel::OpenCvFisheye,
                w,
                h,
                &[300.0, 301.0, 320.0, 240.0, 0.05, -0.01, 0.002, -0.0005],
            )
            .unwrap(),
            // OpenCV's five-coefficient calibration of its chessboard photos.
            Camera::new(
                CameraModel::FullOpenCv,
                w,
                h,
                &[
                    536.0, 536.0, 342.3, 235.6, -0.266, -0.0386, 0.0018, -0.0003, 0.238, 0.0, 0.0,
                    0.0,
                ],
            )
            .unwrap(),
            // A rational model with every term.
            Camera::new(
                CameraModel::FullOpenCv,
                w,
                h,
                &[
                    505.0, 498.0, 321.0, 241.0, 0.4, -0.05, 0.001, -0.0015, 0.01, 0.55, -0.02,
                    0.005,
                ],
            )
            .unwrap(),
            Camera::new(CameraModel::Fov, w, h, &[400.0, 402.0, 320.0, 240.0, 0.9]).unwrap(),
            Camera::new(CameraModel::Fov, w, h, &[400.0, 402.0, 320.0, 240.0, 3e-5]).unwrap(),
            Camera::new(
                CameraModel::SimpleRadialFisheye,
                w,
                h,
                &[300.0, 321.0, 239.0, 0.04],
            )
            .unwrap(),
            Camera::new(
                CameraModel::RadialFisheye,
                w,
                h,
                &[300.0, 320.0, 240.0, 0.06, -0.012],
            )
            .unwrap(),
        ]
    }

    /// Projection without derivatives gives the same bits as the distortion with
    /// its Jacobians, for every model, near the axis and far from it.
    #[test]
    fn distorted_point_alone_is_bit_identical() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for cam in cameras() {
            for k in 0..2000 {
                let scale = [1e-9, 1e-3, 0.3, 1.0, 2.5][k % 5];
                let (u, v) = (
                    rng.random_range(-1.0..1.0) * scale,
                    rng.random_range(-1.0..1.0) * scale,
                );
                let full = cam.distort(u, v).p;
                let alone = cam.distort_point(u, v);
                assert!(
                    full.x.to_bits() == alone.x.to_bits() && full.y.to_bits() == alone.y.to_bits(),
                    "{:?} at ({u}, {v}): {full:?} vs {alone:?}",
                    cam.model
                );
            }
        }
    }

    #[test]
    fn ids_names_and_parsing() {
        for m in CameraModel::ALL {
            assert_eq!(CameraModel::from_id(m.id()), Some(m));
            assert_eq!(m.name().parse::<CameraModel>().unwrap(), m);
        }
        let c = Camera::parse_spec("pinhole:800,810,320,240").unwrap();
        assert_eq!(c.params(), &[800.0, 810.0, 320.0, 240.0]);
        assert!(matches!(
            Camera::parse_spec("PINHOLE:800,320"),
            Err(CameraError::WrongParamCount { .. })
        ));
        assert!(matches!(
            Camera::parse_spec("PINHOLE"),
            Err(CameraError::MalformedSpec(_))
        ));
        assert!(matches!(
            Camera::parse_spec("PINHOLE:a,b,c,d"),
            Err(CameraError::MalformedSpec(_))
        ));
        assert!(matches!(
            Camera::parse_spec("FISH:1,2"),
            Err(CameraError::UnknownModel(_))
        ));
        assert!(matches!(
            Camera::parse_spec("PINHOLE:-1,1,0,0"),
            Err(CameraError::InvalidParam { .. })
        ));
    }

    #[test]
    fn round_trip_over_whole_image() {
        for cam in cameras() {
            for i in 0..=32 {
                for j in 0..=24 {
                    let px = Vector2::new(
                        cam.width as f64 * i as f64 / 32.0,
                        cam.height as f64 * j as f64 / 24.0,
                    );
                    let n = cam
                        .unproject(&px)
                        .unwrap_or_else(|e| panic!("{}: {e} at {px:?}", cam.model));
                    let back = cam.image_from_normalized(&n);
                    assert!(
                        (back - px).norm() < 1e-9,
                        "{} {px:?} -> {back:?}",
                        cam.model
                    );
                    let bearing = cam.unproject_bearing(&px).unwrap();
                    let back = cam.project(&(bearing * 3.7)).unwrap();
                    assert!((back - px).norm() < 1e-9, "{}", cam.model);
                }
            }
        }
    }

    /// The one-focal fisheye models are OPENCV_FISHEYE with fx = fy and the
    /// polynomial's later terms zero (COLMAP's definitions), and with k = 0 the
    /// equidistant projection `r_d = atan(r)`.
    #[test]
    fn one_focal_fisheye_models_are_opencv_fisheye_restricted() {
        let (w, h) = (640, 480);
        let simple = Camera::new(
            CameraModel::SimpleRadialFisheye,
            w,
            h,
            &[310.0, 322.0, 241.0, 0.03],
        )
        .unwrap();
        let radial = Camera::new(
            CameraModel::RadialFisheye,
            w,
            h,
            &[310.0, 322.0, 241.0, 0.03, -0.004],
        )
        .unwrap();
        let full = |k2| {
            Camera::new(
                CameraModel::OpenCvFisheye,
                w,
                h,
                &[310.0, 310.0, 322.0, 241.0, 0.03, k2, 0.0, 0.0],
            )
            .unwrap()
        };
        let equidistant = Camera::new(
            CameraModel::SimpleRadialFisheye,
            w,
            h,
            &[310.0, 322.0, 241.0, 0.0],
        )
        .unwrap();
        for (x, y) in [(0.0, 0.0), (0.3, -0.2), (-1.1, 0.7), (2.5, 1.5)] {
            let p = Vector3::new(x, y, 1.0);
            let a = simple.project(&p).unwrap();
            assert!((a - full(0.0).project(&p).unwrap()).norm() < 1e-12);
            let b = radial.project(&p).unwrap();
            assert!((b - full(-0.004).project(&p).unwrap()).norm() < 1e-12);
            let r = (x * x + y * y).sqrt();
            let e = equidistant.project(&p).unwrap() - Vector2::new(322.0, 241.0);
            assert!((e.norm() - 310.0 * r.atan()).abs() < 1e-9, "{e:?}");
        }
    }

    /// A camera of known size serves resized copies of its images, scaled, and
    /// refuses another aspect ratio.
    #[test]
    fn camera_follows_a_resize_not_a_crop() {
        let cam = Camera::new(
            CameraModel::OpenCv,
            1920,
            1080,
            &[1500.0, 1490.0, 961.0, 539.0, -0.1, 0.02, 0.001, 0.0],
        )
        .unwrap();
        let half = cam.for_image_size(960, 540).unwrap();
        assert_eq!(
            half.params(),
            &[750.0, 745.0, 480.5, 269.5, -0.1, 0.02, 0.001, 0.0]
        );
        // A ray lands at half the pixel coordinates (the pixel corner at the origin).
        let x = Vector3::new(0.4, -0.2, 1.0);
        assert!((half.project(&x).unwrap() - cam.project(&x).unwrap() * 0.5).norm() < 1e-9);
        // 1080 / 1920 * 1366 = 768.4: rounded sides are accepted.
        assert!(cam.for_image_size(1366, 768).is_ok());
        assert!(matches!(
            cam.for_image_size(1440, 1080),
            Err(CameraError::SizeMismatch { .. })
        ));
        let no_size = Camera::pinhole(500.0, 500.0, 320.0, 240.0);
        let c = no_size.for_image_size(800, 600).unwrap();
        assert_eq!(
            (c.width, c.height, c.params()),
            (800, 600, no_size.params())
        );
    }

    #[test]
    fn undistortion_reports_failure() {
        // Strong barrel distortion folds over: beyond the fold there is no inverse.
        let cam = Camera::new(
            CameraModel::SimpleRadial,
            640,
            480,
            &[100.0, 320.0, 240.0, -0.5],
        )
        .unwrap();
        assert!(cam.unproject(&Vector2::new(640.0 + 1e4, 240.0)).is_err());
        let fov = Camera::new(
            CameraModel::Fov,
            640,
            480,
            &[100.0, 100.0, 320.0, 240.0, 1.0],
        )
        .unwrap();
        assert_eq!(
            fov.unproject(&Vector2::new(320.0 + 1e4, 240.0)),
            Err(CameraError::OutOfDomain)
        );
    }

    #[test]
    fn jacobians_match_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for cam in cameras() {
            for _ in 0..200 {
                let p = Vector3::new(
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-0.45..0.45),
                    1.0,
                ) * rng.random_range(0.5..20.0);
                let j = cam.project_with_jacobians(&p).unwrap();
                assert!((j.pixel - cam.project(&p).unwrap()).norm() < 1e-12);
                for k in 0..3 {
                    let h = 1e-6 * p.norm();
                    let mut a = p;
                    let mut b = p;
                    a[k] += h;
                    b[k] -= h;
                    let fd = (cam.project(&a).unwrap() - cam.project(&b).unwrap()) / (2.0 * h);
                    let an = j.d_point.column(k);
                    assert!(
                        (fd - an).norm() < 1e-5 * (1.0 + an.norm()),
                        "{} d/dX{k}: {fd:?} vs {an:?}",
                        cam.model
                    );
                }
                for k in 0..cam.model.num_params() {
                    let h = 1e-6 * (1.0 + cam.params()[k].abs());
                    let mut a = cam.clone();
                    let mut b = cam.clone();
                    a.params_mut()[k] += h;
                    b.params_mut()[k] -= h;
                    if cam.model == CameraModel::Fov && b.params()[4] < 0.0 {
                        b.params_mut()[4] = 0.0;
                        a.params_mut()[4] = 2.0 * h;
                    }
                    let hh = a.params()[k] - b.params()[k];
                    let fd = (a.project(&p).unwrap() - b.project(&p).unwrap()) / hh;
                    let an = j.d_params.column(k);
                    assert!(
                        (fd - an).norm() < 1e-5 * (1.0 + an.norm()),
                        "{} d/d{}: {fd:?} vs {an:?}",
                        cam.model,
                        cam.model.param_names()[k]
                    );
                }
            }
        }
    }
}
