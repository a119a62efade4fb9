//! The bundle adjustment problem: cameras (shared intrinsics), images (poses),
//! points and observations.

use nalgebra::{Matrix2, Vector2, Vector3};
use parallax_geometry::{Camera, Rigid3};
use rayon::prelude::*;

/// A robust loss `rho(s)` of the squared residual norm `s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    /// `rho(s) = s` (least squares).
    Trivial,
    /// Huber with scale `a`: `s` for `s <= a^2`, else `2 a sqrt(s) - a^2`.
    Huber(f64),
    /// Cauchy with scale `a`: `a^2 ln(1 + s / a^2)`.
    Cauchy(f64),
}

impl Loss {
    /// `rho(s)`.
    #[inline]
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            Loss::Trivial => s,
            Loss::Huber(a) => {
                if s <= a * a {
                    s
                } else {
                    2.0 * a * s.sqrt() - a * a
                }
            }
            Loss::Cauchy(a) => {
                let a2 = a * a;
                a2 * (s / a2).ln_1p()
            }
        }
    }

    /// `rho'(s)`: the weight of iteratively reweighted least squares.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            Loss::Trivial => 1.0,
            Loss::Huber(a) => {
                if s <= a * a {
                    1.0
                } else {
                    a / s.sqrt()
                }
            }
            Loss::Cauchy(a) => 1.0 / (1.0 + s / (a * a)),
        }
    }

    /// Parses `huber:1.0`, `cauchy:2`, `trivial`.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let (name, val) = spec.split_once(':').unwrap_or((spec, ""));
        let scale = || -> Result<f64, String> {
            let v: f64 = val
                .parse()
                .map_err(|_| format!("loss '{spec}': scale '{val}' is not a number"))?;
            if v > 0.0 && v.is_finite() {
                Ok(v)
            } else {
                Err(format!("loss '{spec}': the scale must be positive"))
            }
        };
        match name.to_ascii_lowercase().as_str() {
            "trivial" | "none" | "squared" => Ok(Loss::Trivial),
            "huber" => Ok(Loss::Huber(scale()?)),
            "cauchy" => Ok(Loss::Cauchy(scale()?)),
            _ => Err(format!(
                "unknown loss '{spec}' (expected trivial, huber:SCALE or cauchy:SCALE)"
            )),
        }
    }
}

/// One observation: point `point` seen by image `image` at `pixel`.
#[derive(Clone, Copy, Debug)]
pub struct Observation {
    pub image: usize,
    pub point: usize,
    pub pixel: Vector2<f64>,
    /// Square root of the observation's information relative to a unit-variance
    /// pixel (1 / its noise standard deviation in pixels, up to a common scale):
    /// the residual is multiplied by it. 1 for equally trusted observations.
    pub weight: f64,
    /// The shape of the observation's noise: a symmetric positive-definite whitening
    /// of determinant 1 applied before `weight` (residual
    /// `weight * shape * (projected - observed)`), for keypoints located more
    /// sharply one way than the other. The identity for isotropic noise.
    pub shape: Matrix2<f64>,
}

/// What bundle adjustment refines.
#[derive(Clone, Debug)]
pub struct BundleProblem {
    pub cameras: Vec<Camera>,
    /// For each camera, which of its parameters are refined (COLMAP order).
    pub camera_free: Vec<Vec<bool>>,
    /// `cam_from_world` of each image.
    pub poses: Vec<Rigid3>,
    /// The camera of each image.
    pub image_camera: Vec<usize>,
    /// Images whose pose is held fixed (the gauge, for SfM problems).
    pub fixed_poses: Vec<bool>,
    pub points: Vec<Vector3<f64>>,
    /// Points held fixed, by index (empty: none). A held point's observations
    /// still pull on the poses and intrinsics; it is not eliminated and does not
    /// move (a local adjustment's well-seen points, as COLMAP holds them).
    pub fixed_points: Vec<bool>,
    pub observations: Vec<Observation>,
    pub loss: Loss,
    /// Priors on camera parameters, e.g. a principal point that should stay near
    /// the image centre: each adds `loss((value - mean)^2 / sigma^2) / 2` to the cost.
    pub camera_priors: Vec<ParameterPrior>,
}

/// A prior on one intrinsic parameter (COLMAP order) of one camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParameterPrior {
    pub camera: usize,
    pub parameter: usize,
    pub mean: f64,
    pub sigma: f64,
    /// The prior's shape, applied to the squared whitened residual as an
    /// observation's loss is: `Loss::Trivial` for a Gaussian; `Loss::Cauchy(a)` for a
    /// heavy-tailed prior with the Gaussian's curvature at the mean, whose pull is
    /// at most `a / (2 sigma)` however far the data move the parameter (reached at
    /// `a` standard deviations; a Cauchy density of scale `a * sigma`, up to a
    /// factor on its log).
    pub loss: Loss,
}

impl ParameterPrior {
    /// The whitened residual `(value - mean) / sigma`.
    #[inline]
    pub fn residual(&self, cameras: &[Camera]) -> f64 {
        (cameras[self.camera].params()[self.parameter] - self.mean) / self.sigma
    }

    /// The prior's term of the cost, `loss(residual^2) / 2`.
    #[inline]
    pub fn cost(&self, cameras: &[Camera]) -> f64 {
        0.5 * self.loss.rho(self.residual(cameras).powi(2))
    }

    /// The prior's weight in iteratively reweighted least squares at the current
    /// value (`loss'(residual^2)`; 1 for a Gaussian).
    #[inline]
    pub fn weight(&self, cameras: &[Camera]) -> f64 {
        self.loss.weight(self.residual(cameras).powi(2))
    }
}

impl BundleProblem {
    /// Whether point `j` is held fixed ([`Self::fixed_points`]).
    #[inline]
    pub fn point_fixed(&self, j: usize) -> bool {
        self.fixed_points.get(j).copied().unwrap_or(false)
    }

    /// The pixel residual `projected - observed` of one observation at the current
    /// parameters, (1e6, 0) for a point at the camera's centre.
    pub fn residual(&self, o: &Observation) -> Vector2<f64> {
        let cam = &self.cameras[self.image_camera[o.image]];
        let xc = self.poses[o.image].transform_point(&self.points[o.point]);
        match cam.project_any_depth(&xc) {
            Some(px) => px - o.pixel,
            None => Vector2::new(1e6, 0.0),
        }
    }

    /// `|weight * shape * residual|^2` of one observation: its squared whitened
    /// residual, before the loss.
    pub fn whitened_squared_residual(&self, o: &Observation) -> f64 {
        Self::whiten(o, &self.residual(o))
    }

    fn whiten(o: &Observation, r: &Vector2<f64>) -> f64 {
        (o.shape * r).norm_squared() * o.weight * o.weight
    }

    /// `1/2 sum rho(|r|^2)` and the plain RMSE (pixels) at the current parameters.
    /// Summed in parallel over fixed chunks of observations, added in order: the
    /// same bits at any thread count.
    pub fn cost(&self) -> (f64, f64) {
        const CHUNK: usize = 2048;
        let sums: Vec<(f64, f64)> = self
            .observations
            .par_chunks(CHUNK)
            .map(|chunk| {
                let (mut cost, mut sse) = (0.0, 0.0);
                for o in chunk {
                    let r = self.residual(o);
                    cost += 0.5 * self.loss.rho(Self::whiten(o, &r));
                    sse += r.norm_squared();
                }
                (cost, sse)
            })
            .collect();
        let (mut cost, mut sse) = (0.0, 0.0);
        for (c, s) in sums {
            cost += c;
            sse += s;
        }
        for pr in &self.camera_priors {
            cost += pr.cost(&self.cameras);
        }
        (cost, (sse / self.observations.len().max(1) as f64).sqrt())
    }
}
