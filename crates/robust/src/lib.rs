//! Robust estimation: one LO-RANSAC engine over one [`Estimator`] trait, with
//! MSAC scoring (Torr & Zisserman, CVIU 2000), adaptive stopping, local
//! optimisation by non-linear least squares on the current inliers (Chum, Matas
//! & Kittler, DAGM 2003; Lebeda et al., BMVC 2012), rejection of degenerate
//! samples and a seeded generator, followed by a final refinement on all
//! inliers. Estimators for the essential matrix (relative pose), the
//! fundamental matrix, homographies and absolute pose live in [`estimators`],
//! planes in 3D point sets in [`plane`]; the maximum-likelihood 3D line of image
//! segments in [`line`].

pub mod estimators;
pub mod line;
pub mod lm;
pub mod plane;

pub use estimators::{
    sampson_px_sq, AbsolutePoseEstimator, EssentialEstimator, EssentialModel, FundamentalEstimator,
    HomographyEstimator, HomographyModel,
};
pub use lm::{levenberg_marquardt, LeastSquares, LmOptions, LmSummary};
pub use plane::PlaneEstimator;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A model family that RANSAC can estimate.
pub trait Estimator {
    type Model: Clone;
    /// Size of a minimal sample.
    fn sample_size(&self) -> usize;
    /// Number of data points.
    fn num_data(&self) -> usize;
    /// Solves a minimal sample; pushes zero or more models.
    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<Self::Model>);
    /// Squared residual of datum `i`, in the squared units of the threshold (pixels^2).
    fn residual_sq(&self, model: &Self::Model, i: usize) -> f64;
    /// [`Self::residual_sq`] of the data `start..start + out.len()` (at most
    /// [`SCORE_BLOCK`] of them) into `out`, where only values below `t2` matter:
    /// at or above it any value at least `t2` may be written. Scoring and inlier
    /// sets use this, so that an estimator can score a block at once in
    /// straight-line code the compiler vectorises.
    #[inline]
    fn residuals_sq_below(&self, model: &Self::Model, start: usize, t2: f64, out: &mut [f64]) {
        let _ = t2;
        for (k, r) in out.iter_mut().enumerate() {
            *r = self.residual_sq(model, start + k);
        }
    }
    /// True when a sample cannot give a meaningful model (e.g. collinear points for H).
    fn is_degenerate(&self, _sample: &[usize]) -> bool {
        false
    }
    /// Non-linear refinement on the given inliers; `None` if it fails.
    fn refine(
        &self,
        model: &Self::Model,
        inliers: &[usize],
        opt: &RefineOptions,
    ) -> Option<Self::Model>;
}

/// Options of a refinement: the scale of its Cauchy loss (in the units of the
/// threshold; infinity for plain least squares) and its iteration budget.
#[derive(Clone, Copy, Debug)]
pub struct RefineOptions {
    pub loss_scale: f64,
    pub max_iterations: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            loss_scale: f64::INFINITY,
            max_iterations: 30,
        }
    }
}

/// RANSAC options. Defaults: threshold 4 px, confidence 0.9999, 100 to 10 000
/// iterations, seed 0, local optimisation and final refinement on.
#[derive(Clone, Debug)]
pub struct RansacOptions {
    /// Inlier threshold on the residual (pixels).
    pub threshold: f64,
    /// Probability of having drawn at least one all-inlier sample when stopping.
    pub confidence: f64,
    pub min_iterations: usize,
    pub max_iterations: usize,
    pub seed: u64,
    /// LO-RANSAC: refine each new best model on its inliers.
    pub local_optimization: bool,
    /// Refine the final model on all its inliers.
    pub final_refinement: bool,
    /// Scale of the Cauchy loss of the refinements, as a fraction of the threshold
    /// (robustness to the outliers that fall inside the threshold).
    pub loss_scale_fraction: f64,
    /// The fewest inliers the caller would accept (0: no such bound). When no model
    /// with that many has been found after the iterations that would find one with
    /// `confidence`, the search stops: what it could still find would be rejected
    /// anyway. Pairs of unrelated photos then cost hundreds of iterations, not
    /// `max_iterations`.
    pub min_useful_inliers: usize,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            threshold: 4.0,
            confidence: 0.9999,
            min_iterations: 100,
            max_iterations: 10_000,
            seed: 0,
            local_optimization: true,
            final_refinement: true,
            loss_scale_fraction: 0.5,
            min_useful_inliers: 0,
        }
    }
}

/// The outcome of a robust estimation.
#[derive(Clone, Debug)]
pub struct RansacReport<M> {
    pub model: M,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    /// Number of minimal samples drawn.
    pub iterations: usize,
    /// MSAC score (sum of truncated squared residuals; lower is better).
    pub score: f64,
    /// Number of local optimisations that improved the model.
    pub lo_improvements: usize,
}

impl<M> RansacReport<M> {
    pub fn inlier_indices(&self) -> Vec<usize> {
        self.inliers
            .iter()
            .enumerate()
            .filter_map(|(i, &b)| b.then_some(i))
            .collect()
    }

    pub fn inlier_ratio(&self) -> f64 {
        self.num_inliers as f64 / self.inliers.len().max(1) as f64
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RansacError {
    #[error("need at least {needed} correspondences, got {got}")]
    TooFewData { needed: usize, got: usize },
    #[error("invalid options: {0}")]
    InvalidOptions(&'static str),
    #[error("no model found: every sample was degenerate or gave no solution ({0})")]
    NoModel(&'static str),
}

/// Number of iterations needed to draw an all-inlier sample of size `k` with
/// probability `confidence` at inlier ratio `w`.
pub fn required_iterations(w: f64, k: usize, confidence: f64, min: usize, max: usize) -> usize {
    let p = w.powi(k as i32);
    if p >= 1.0 {
        return min;
    }
    if p <= 0.0 {
        return max;
    }
    let n = (1.0 - confidence).ln() / (1.0 - p).ln();
    if !n.is_finite() {
        return max;
    }
    (n.ceil() as usize).clamp(min, max)
}

/// Draws `k` distinct indices from `0..n` into `out`.
fn draw_sample(rng: &mut ChaCha8Rng, n: usize, k: usize, out: &mut Vec<usize>) {
    out.clear();
    while out.len() < k {
        let i = rng.random_range(0..n);
        if !out.contains(&i) {
            out.push(i);
        }
    }
}

struct Scored {
    score: f64,
    num_inliers: usize,
}

/// The number of data [`Estimator::residuals_sq_below`] scores at once.
pub const SCORE_BLOCK: usize = 16;

/// The MSAC score of `model`, or `None` once it exceeds `best`. The truncated
/// residuals are summed in data order; the sum only grows, so testing it
/// against `best` after each block decides as testing after each datum would.
fn score<E: Estimator>(est: &E, model: &E::Model, t2: f64, best: f64) -> Option<Scored> {
    let mut s = 0.0;
    let mut n = 0;
    let mut block = [0.0; SCORE_BLOCK];
    let total = est.num_data();
    for start in (0..total).step_by(SCORE_BLOCK) {
        let out = &mut block[..SCORE_BLOCK.min(total - start)];
        est.residuals_sq_below(model, start, t2, out);
        for &r in out.iter() {
            if r < t2 {
                s += r;
                n += 1;
            } else {
                s += t2;
            }
        }
        if s > best {
            return None; // cannot beat the best model any more
        }
    }
    Some(Scored {
        score: s,
        num_inliers: n,
    })
}

fn inliers_of<E: Estimator>(est: &E, model: &E::Model, t2: f64, out: &mut Vec<usize>) {
    out.clear();
    let mut block = [0.0; SCORE_BLOCK];
    let total = est.num_data();
    for start in (0..total).step_by(SCORE_BLOCK) {
        let res = &mut block[..SCORE_BLOCK.min(total - start)];
        est.residuals_sq_below(model, start, t2, res);
        out.extend((0..res.len()).filter(|&k| res[k] < t2).map(|k| start + k));
    }
}

/// Full local optimisation of the best model (Chum et al. 2003, Lebeda et al. 2012):
/// iterated refinement on its inliers, then an inner RANSAC that refines from
/// random non-minimal subsets of the inliers to escape the basin of the minimal
/// sample. Returns the number of improvements.
fn local_optimization<E: Estimator>(
    est: &E,
    cand: &mut (E::Model, Scored),
    t2: f64,
    ropt: &RefineOptions,
    rng: &mut ChaCha8Rng,
    inl: &mut Vec<usize>,
) -> usize {
    let k = est.sample_size();
    let mut improvements = 0;
    let iterate = |m: E::Model, s: Scored, inl: &mut Vec<usize>| -> (E::Model, Scored, usize) {
        let (mut m, mut s, mut imp) = (m, s, 0);
        for _ in 0..3 {
            inliers_of(est, &m, t2, inl);
            let Some(r) = est.refine(&m, inl, ropt) else {
                break;
            };
            match score(est, &r, t2, s.score) {
                Some(sr) if sr.score < s.score => {
                    m = r;
                    s = sr;
                    imp += 1;
                }
                _ => break,
            }
        }
        (m, s, imp)
    };
    let (m, s, imp) = iterate(
        cand.0.clone(),
        Scored {
            score: cand.1.score,
            num_inliers: cand.1.num_inliers,
        },
        inl,
    );
    *cand = (m, s);
    improvements += imp;
    inliers_of(est, &cand.0, t2, inl);
    let pool = inl.clone();
    let subset_size = (pool.len() / 2).min(12 * k);
    if subset_size <= k {
        return improvements;
    }
    let mut subset = Vec::with_capacity(subset_size);
    let probe = RefineOptions {
        max_iterations: 10,
        ..*ropt
    };
    for _ in 0..10 {
        subset.clear();
        draw_sample(rng, pool.len(), subset_size, &mut subset);
        for s in subset.iter_mut() {
            *s = pool[*s];
        }
        let Some(r) = est.refine(&cand.0, &subset, &probe) else {
            continue;
        };
        // Only a subset fit that beats the current model is worth iterating.
        let Some(sr) = score(est, &r, t2, cand.1.score) else {
            continue;
        };
        let (m, s, _) = iterate(r, sr, inl);
        *cand = (m, s);
        improvements += 1;
    }
    improvements
}

/// LO-RANSAC with MSAC scoring over any [`Estimator`].
pub fn ransac<E: Estimator>(
    est: &E,
    opt: &RansacOptions,
) -> Result<RansacReport<E::Model>, RansacError> {
    let n = est.num_data();
    let k = est.sample_size();
    if n < k {
        return Err(RansacError::TooFewData { needed: k, got: n });
    }
    if !(opt.threshold > 0.0 && opt.threshold.is_finite()) {
        return Err(RansacError::InvalidOptions(
            "threshold must be positive and finite",
        ));
    }
    if !(opt.confidence > 0.0 && opt.confidence < 1.0) {
        return Err(RansacError::InvalidOptions("confidence must be in (0, 1)"));
    }
    let t2 = opt.threshold * opt.threshold;
    let loss = opt.threshold * opt.loss_scale_fraction;
    let light = RefineOptions {
        loss_scale: loss,
        max_iterations: 5,
    };
    let full = RefineOptions {
        loss_scale: loss,
        max_iterations: 30,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(opt.seed);
    let mut sample = Vec::with_capacity(k);
    let mut models = Vec::with_capacity(10);
    let mut inl = Vec::with_capacity(n);
    let mut best: Option<(E::Model, Scored)> = None;
    let mut needed = opt.max_iterations.max(opt.min_iterations);
    // Iterations after which a model with `min_useful_inliers` would have been found.
    let useful = (opt.min_useful_inliers > 0).then(|| {
        let w = (opt.min_useful_inliers as f64 / n as f64).min(1.0);
        required_iterations(w, k, opt.confidence, opt.min_iterations, opt.max_iterations)
    });
    let mut iterations = 0;
    let mut lo_improvements = 0;
    let max_tries_degenerate = 100;
    while iterations < needed {
        if useful.is_some_and(|u| iterations >= u)
            && best
                .as_ref()
                .is_none_or(|b| b.1.num_inliers < opt.min_useful_inliers)
        {
            break;
        }
        iterations += 1;
        let mut tries = 0;
        loop {
            draw_sample(&mut rng, n, k, &mut sample);
            if !est.is_degenerate(&sample) || tries >= max_tries_degenerate {
                break;
            }
            tries += 1;
        }
        if est.is_degenerate(&sample) {
            continue;
        }
        models.clear();
        est.minimal_solve(&sample, &mut models);
        for m in models.drain(..) {
            let bound = best.as_ref().map_or(f64::INFINITY, |b| b.1.score);
            let Some(s) = score(est, &m, t2, bound) else {
                continue;
            };
            let mut cand = (m, s);
            if opt.local_optimization && cand.1.num_inliers > k {
                // Light local optimisation of each new best model: a few LM steps on its inliers.
                inliers_of(est, &cand.0, t2, &mut inl);
                if let Some(r) = est.refine(&cand.0, &inl, &light) {
                    if let Some(s) = score(est, &r, t2, cand.1.score) {
                        cand = (r, s);
                        lo_improvements += 1;
                    }
                }
            }
            let w = cand.1.num_inliers as f64 / n as f64;
            needed =
                required_iterations(w, k, opt.confidence, opt.min_iterations, opt.max_iterations)
                    .min(needed);
            best = Some(cand);
        }
    }
    let Some(mut best) = best else {
        return Err(RansacError::NoModel(
            "the correspondences may be degenerate",
        ));
    };
    if opt.local_optimization && best.1.num_inliers > k {
        lo_improvements += local_optimization(est, &mut best, t2, &full, &mut rng, &mut inl);
    }
    let (mut model, mut sc) = best;
    if opt.final_refinement {
        // Least squares on the inliers is the maximum-likelihood estimate under
        // Gaussian noise; it may raise the truncated (MSAC) score slightly, so it is
        // accepted unless it loses a noticeable share of the inliers.
        for _ in 0..3 {
            inliers_of(est, &model, t2, &mut inl);
            let before = inl.len();
            let Some(r) = est.refine(&model, &inl, &full) else {
                break;
            };
            let Some(s) = score(est, &r, t2, f64::INFINITY) else {
                break;
            };
            if 10 * s.num_inliers < 9 * before {
                break;
            }
            let settled = s.num_inliers == before;
            model = r;
            sc = s;
            if settled {
                break;
            }
        }
    }
    inliers_of(est, &model, t2, &mut inl);
    let mut inliers = vec![false; n];
    for &i in &inl {
        inliers[i] = true;
    }
    let num_inliers = inl.len();
    Ok(RansacReport {
        model,
        inliers,
        num_inliers,
        iterations,
        score: sc.score,
        lo_improvements,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iteration_count_formula() {
        // 50 % inliers, sample of 5, 0.9999: ~290 iterations.
        let n = required_iterations(0.5, 5, 0.9999, 1, 100_000);
        assert!((290..=300).contains(&n), "{n}");
        assert_eq!(required_iterations(1.0, 5, 0.9999, 10, 100), 10);
        assert_eq!(required_iterations(0.0, 5, 0.9999, 10, 100), 100);
    }
}
