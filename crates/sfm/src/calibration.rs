//! Self-calibration of the focal length from the view graph, before mapping: the
//! focal that makes the fundamental matrices of many pairs most "essential"
//! (E = Kᵀ F K with two equal singular values), with the principal point at the
//! image centre. This is the robust many-pair form of Bougnoux's / Sturm's
//! two-view focal estimates (Hartley & Zisserman §19.5; GLOMAP's view-graph
//! calibration uses the same cost), and it reports when the pairs do not
//! determine the focal (e.g. optical axes all meeting in a turntable's centre).

use nalgebra::{Matrix3, Vector2};

/// Options of [`focal_from_fundamentals`]; defaults in [`Default`].
#[derive(Clone, Debug)]
pub struct FocalSearchOptions {
    /// Searched focal range as multiples of the image's longer side. Default 0.25–5.
    pub min_factor: f64,
    pub max_factor: f64,
    /// Per-pair cost cap, so a few wrong F do not decide. Default 0.25.
    pub cost_cap: f64,
    /// Largest relative uncertainty of the focal for the estimate to count as
    /// determined. Default 0.1: photos on an arc around an object (optical axes
    /// nearly meeting) stay above it and keep their prior.
    pub max_relative_uncertainty: f64,
    /// Fewest pairs for an estimate. Default 2.
    pub min_pairs: usize,
}

impl Default for FocalSearchOptions {
    fn default() -> Self {
        Self {
            min_factor: 0.25,
            max_factor: 5.0,
            cost_cap: 0.25,
            max_relative_uncertainty: 0.1,
            min_pairs: 2,
        }
    }
}

/// A focal length found from fundamental matrices.
#[derive(Clone, Debug, PartialEq)]
pub struct FocalEstimate {
    pub focal: f64,
    /// Mean (capped) essential-ness cost at the estimate; 0 is a perfect fit.
    pub cost: f64,
    /// Rise of the mean cost at focal / 1.5 and × 1.5 (the curve's sharpness).
    pub contrast: f64,
    /// Relative half-width of the focal interval whose cost stays within twice the
    /// minimum (the residual cost is the noise level of the F's), from a quadratic
    /// fit of the cost in log focal.
    pub relative_uncertainty: f64,
    pub pairs: usize,
    /// False when the pairs do not determine the focal (flat cost curve).
    pub determined: bool,
}

/// `(s1 − s2) / (s1 + s2)` of `E = Kᵀ F K`: zero when E is a valid essential matrix.
pub fn essential_cost(f: &Matrix3<f64>, focal: f64, pp: &Vector2<f64>) -> f64 {
    let k = Matrix3::new(focal, 0.0, pp.x, 0.0, focal, pp.y, 0.0, 0.0, 1.0);
    let e = k.transpose() * f * k;
    let sv = e.singular_values();
    let mut s = [sv[0], sv[1], sv[2]];
    s.sort_by(|a, b| b.total_cmp(a));
    if s[0] + s[1] <= 0.0 {
        return 1.0;
    }
    (s[0] - s[1]) / (s[0] + s[1])
}

/// The shared focal of images of one camera (size `long_side`, principal point `pp`)
/// from the fundamental matrices of their pairs (`x2ᵀ F x1 = 0`, pixels).
pub fn focal_from_fundamentals(
    fs: &[Matrix3<f64>],
    pp: &Vector2<f64>,
    long_side: f64,
    opt: &FocalSearchOptions,
) -> Option<FocalEstimate> {
    let fs: Vec<Matrix3<f64>> = fs
        .iter()
        .filter(|f| f.iter().all(|v| v.is_finite()) && f.norm() > 0.0)
        .map(|f| f / f.norm())
        .collect();
    if fs.len() < opt.min_pairs || long_side <= 0.0 {
        return None;
    }
    let mean_cost = |focal: f64| {
        fs.iter()
            .map(|f| essential_cost(f, focal, pp).min(opt.cost_cap))
            .sum::<f64>()
            / fs.len() as f64
    };
    // Grid on log focal, then golden-section refinement around the best node.
    let (lo, hi) = (
        (opt.min_factor * long_side).ln(),
        (opt.max_factor * long_side).ln(),
    );
    let steps = 240;
    let at = |k: usize| lo + (hi - lo) * k as f64 / steps as f64;
    let mut best = (f64::INFINITY, 0);
    for k in 0..=steps {
        let c = mean_cost(at(k).exp());
        if c < best.0 {
            best = (c, k);
        }
    }
    let (mut a, mut b) = (at(best.1.saturating_sub(1)), at((best.1 + 1).min(steps)));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (b - g * (b - a), a + g * (b - a));
    let (mut c1, mut c2) = (mean_cost(x1.exp()), mean_cost(x2.exp()));
    for _ in 0..60 {
        if c1 < c2 {
            b = x2;
            x2 = x1;
            c2 = c1;
            x1 = b - g * (b - a);
            c1 = mean_cost(x1.exp());
        } else {
            a = x1;
            x1 = x2;
            c1 = c2;
            x2 = a + g * (b - a);
            c2 = mean_cost(x2.exp());
        }
    }
    let focal = (0.5 * (a + b)).exp();
    let cost = mean_cost(focal);
    let contrast = 0.5 * (mean_cost(focal / 1.5) + mean_cost(focal * 1.5)) - cost;
    // An optimum on the border of the range is not an estimate.
    let inside = best.1 > 0 && best.1 < steps;
    let curvature = contrast / 1.5f64.ln().powi(2);
    let relative_uncertainty = if curvature > 0.0 {
        ((cost.max(0.0) / curvature).sqrt()).exp_m1()
    } else {
        f64::INFINITY
    };
    Some(FocalEstimate {
        focal,
        cost,
        contrast,
        relative_uncertainty,
        pairs: fs.len(),
        determined: inside && relative_uncertainty <= opt.max_relative_uncertainty,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use parallax_geometry::skew;
    use parallax_solvers::fundamental_eight_point;
    use parallax_synthetic as synth;

    /// F of two views of a pinhole camera (focal, centred pp) with relative pose (R, t):
    /// exact when `noise` is 0, else by the 8-point algorithm from projections with
    /// `noise` px Gaussian noise.
    fn pair_f(
        rng: &mut synth::SceneRng,
        focal: f64,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        noise: f64,
    ) -> Matrix3<f64> {
        let k = Matrix3::new(focal, 0.0, 640.0, 0.0, focal, 480.0, 0.0, 0.0, 1.0);
        let k_inv = k.try_inverse().unwrap();
        if noise == 0.0 {
            return k_inv.transpose() * skew(t) * r * k_inv;
        }
        let (mut x1, mut x2) = (Vec::new(), Vec::new());
        while x1.len() < 200 {
            let p = Vector3::new(
                synth::gaussian(rng) * 2.0,
                synth::gaussian(rng) * 2.0,
                6.0 + synth::gaussian(rng) * 1.5,
            );
            let q = r * p + t;
            if p.z < 1.0 || q.z < 1.0 {
                continue;
            }
            let a = k * p / p.z;
            let b = k * q / q.z;
            let n = |rng: &mut synth::SceneRng| synth::gaussian(rng) * noise;
            x1.push(Vector2::new(a.x + n(rng), a.y + n(rng)));
            x2.push(Vector2::new(b.x + n(rng), b.y + n(rng)));
        }
        fundamental_eight_point(&x1, &x2).unwrap()
    }

    fn estimate(fs: &[Matrix3<f64>]) -> FocalEstimate {
        let pp = Vector2::new(640.0, 480.0);
        focal_from_fundamentals(fs, &pp, 1280.0, &FocalSearchOptions::default()).unwrap()
    }

    #[test]
    fn recovers_the_focal_of_general_pairs_with_noise() {
        let mut rng = synth::rng(7);
        for &focal in &[700.0, 1100.0, 2400.0] {
            let mut fs = Vec::new();
            for _ in 0..12 {
                let r = synth::random_rotation_of_angle(&mut rng, 0.25);
                let t = synth::random_unit_vector(&mut rng);
                fs.push(pair_f(&mut rng, focal, &r, &t, 0.5));
            }
            let e = estimate(&fs);
            assert!(e.determined && e.relative_uncertainty < 0.05, "{e:?}");
            assert!((e.focal / focal - 1.0).abs() < 0.03, "focal {focal}: {e:?}");
        }
    }

    #[test]
    fn exact_fundamentals_give_the_exact_focal() {
        let mut rng = synth::rng(3);
        let fs: Vec<_> = (0..5)
            .map(|_| {
                let r = synth::random_rotation_of_angle(&mut rng, 0.3);
                let t = synth::random_unit_vector(&mut rng);
                pair_f(&mut rng, 1000.0, &r, &t, 0.0)
            })
            .collect();
        let e = estimate(&fs);
        assert!((e.focal - 1000.0).abs() < 1e-3, "{e:?}");
        assert!(e.cost < 1e-6);
    }

    #[test]
    fn forward_motion_pairs_are_reported_undetermined() {
        // A car's camera: moving along its optical axis, turning a little between
        // frames. Without rotation every focal makes F essential
        // (D [t]x D = det D [D^-1 t]x for D = K^-1 K'), and these small turns
        // leave the cost nearly flat: the estimate must not be trusted.
        let mut rng = synth::rng(11);
        let fs: Vec<_> = (0..8)
            .map(|_| {
                let r = synth::random_rotation_of_angle(&mut rng, 0.01);
                let t = Vector3::new(
                    0.03 * synth::gaussian(&mut rng),
                    0.01 * synth::gaussian(&mut rng),
                    1.0,
                );
                pair_f(&mut rng, 720.0, &r, &t.normalize(), 0.5)
            })
            .collect();
        let e = estimate(&fs);
        assert!(!e.determined, "{e:?}");
        // Pure translation: flat to the last digit.
        let pure: Vec<_> = (0..4)
            .map(|k| {
                let t = Vector3::new(0.1 * k as f64, 0.05, 1.0).normalize();
                pair_f(&mut rng, 720.0, &Matrix3::identity(), &t, 0.0)
            })
            .collect();
        let e = estimate(&pure);
        assert!(!e.determined && e.contrast < 1e-9, "{e:?}");
    }

    #[test]
    fn turntable_pairs_are_reported_undetermined() {
        // Cameras on a circle looking at its centre: the optical axes all meet,
        // the classical degeneracy of focal-from-F (Bougnoux / Sturm).
        let mut rng = synth::rng(5);
        let cam = |a: f64| {
            let c = Vector3::new(8.0 * a.sin(), 0.0, -8.0 * a.cos());
            let z = (-c).normalize();
            let x = Vector3::y().cross(&z).normalize();
            let y = z.cross(&x);
            let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
            (r, -(r * c))
        };
        let fs: Vec<_> = (0..8)
            .map(|k| {
                let (r1, t1) = cam(0.2 * k as f64);
                let (r2, t2) = cam(0.2 * k as f64 + 0.2);
                let r = r2 * r1.transpose();
                let t = t2 - r * t1;
                // Points around the turntable centre, in camera-1 coordinates.
                pair_f(&mut rng, 900.0, &r, &(t / t.norm()), 0.0)
            })
            .collect();
        let e = estimate(&fs);
        assert!(!e.determined, "{e:?}");
    }
}
