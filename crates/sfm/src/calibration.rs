//! Self-calibration of the focal length from the view graph, before mapping: the
//! focal that makes the fundamental matrices of many pairs most "essential"
//! (E = Kᵀ F K with two equal singular values), with the principal point at the
//! image centre. This is the robust many-pair form of Bougnoux's / Sturm's
//! two-view focal estimates (Hartley & Zisserman §19.5; GLOMAP's view-graph
//! calibration uses the same cost), and it reports when the pairs do not
//! determine the focal (e.g. optical axes all meeting in a turntable's centre).

use nalgebra::{Matrix3, Vector2};
use rayon::prelude::*;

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
    /// Whether a joint solve also measures how far each focal can move (its
    /// restarts and jackknife, ten more solves). Default true; without it a
    /// `relative_uncertainty` is the curvature's alone, a lower bound.
    pub measure_spread: bool,
}

impl Default for FocalSearchOptions {
    fn default() -> Self {
        Self {
            min_factor: 0.25,
            max_factor: 5.0,
            cost_cap: 0.25,
            max_relative_uncertainty: 0.1,
            min_pairs: 2,
            measure_spread: true,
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
    essential_cost_between(f, (focal, pp), (focal, pp))
}

/// `(s1 − s2) / (s1 + s2)` of `E = K2ᵀ F K1` for a pair of two cameras, `(focal,
/// principal point)` of the first image's (`x1`) and of the second's, where
/// `x2ᵀ F x1 = 0`.
pub fn essential_cost_between(
    f: &Matrix3<f64>,
    first: (f64, &Vector2<f64>),
    second: (f64, &Vector2<f64>),
) -> f64 {
    let k = |(focal, pp): (f64, &Vector2<f64>)| {
        Matrix3::new(focal, 0.0, pp.x, 0.0, focal, pp.y, 0.0, 0.0, 1.0)
    };
    essential_gap(&(k(second).transpose() * f * k(first)))
}

/// `(s1 − s2) / (s1 + s2)` of the two larger singular values of a rank-2 matrix
/// (every estimated F, and so E = K2ᵀ F K1, has rank 2), 1 below rank 2: from
/// the 2 x 2 Gram matrix of `E` restricted to the plane orthogonal to its null
/// vector, whose eigenvalue gap has a closed form without cancellation. Exact to
/// rounding where the two values are equal (a true essential matrix), and a
/// twentieth of an iterative SVD's time. For a matrix of full rank it uses the
/// plane orthogonal to the cross product of its two rows spanning most.
fn essential_gap(e: &Matrix3<f64>) -> f64 {
    let rows = [
        e.row(0).transpose(),
        e.row(1).transpose(),
        e.row(2).transpose(),
    ];
    let null = [
        rows[0].cross(&rows[1]),
        rows[0].cross(&rows[2]),
        rows[1].cross(&rows[2]),
    ]
    .into_iter()
    .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))
    .expect("three candidates");
    let norm = null.norm();
    if !norm.is_finite() || norm <= 0.0 {
        return 1.0;
    }
    let n = null / norm;
    // An axis far from n, then an orthonormal basis (u, v) of the plane.
    let axis = if n.x.abs() <= n.y.abs() && n.x.abs() <= n.z.abs() {
        nalgebra::Vector3::x()
    } else if n.y.abs() <= n.z.abs() {
        nalgebra::Vector3::y()
    } else {
        nalgebra::Vector3::z()
    };
    let u = n.cross(&axis).normalize();
    let v = n.cross(&u);
    let (a, b) = (e * u, e * v);
    let (p, q, r) = (a.norm_squared(), b.norm_squared(), a.dot(&b));
    // Eigenvalues of [[p, r], [r, q]]: s1², s2².
    let gap = (p - q).hypot(2.0 * r);
    let sum = p + q;
    let (l1, l2) = (0.5 * (sum + gap), (0.5 * (sum - gap)).max(0.0));
    let total = l1.sqrt() + l2.sqrt();
    if !total.is_finite() || total <= 0.0 {
        return 1.0;
    }
    // s1 - s2 = (s1² - s2²) / (s1 + s2).
    (gap / (total * total)).min(1.0)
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
    let (lo, hi) = (
        (opt.min_factor * long_side).ln(),
        (opt.max_factor * long_side).ln(),
    );
    let (log_focal, inside) = line_search(lo, hi, GRID_STEPS, 60, |t| mean_cost(t.exp()));
    let focal = log_focal.exp();
    let cost = mean_cost(focal);
    let contrast = 0.5 * (mean_cost(focal / 1.5) + mean_cost(focal * 1.5)) - cost;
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

/// Nodes of the grid over the searched log-focal range.
const GRID_STEPS: usize = 240;

/// The minimiser of `cost` over `[lo, hi]`: the best of `steps + 1` grid nodes, then
/// golden-section search between its neighbours. Also says whether the best node
/// lies inside the range (an optimum on its border is not an estimate).
pub(crate) fn line_search(
    lo: f64,
    hi: f64,
    steps: usize,
    golden_steps: usize,
    mut cost: impl FnMut(f64) -> f64,
) -> (f64, bool) {
    let at = |k: usize| lo + (hi - lo) * k as f64 / steps as f64;
    let mut best = (f64::INFINITY, 0);
    for k in 0..=steps {
        let c = cost(at(k));
        if c < best.0 {
            best = (c, k);
        }
    }
    let (mut a, mut b) = (at(best.1.saturating_sub(1)), at((best.1 + 1).min(steps)));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (b - g * (b - a), a + g * (b - a));
    let (mut c1, mut c2) = (cost(x1), cost(x2));
    for _ in 0..golden_steps {
        if c1 < c2 {
            b = x2;
            x2 = x1;
            c2 = c1;
            x1 = b - g * (b - a);
            c1 = cost(x1);
        } else {
            a = x1;
            x1 = x2;
            c1 = c2;
            x2 = a + g * (b - a);
            c2 = cost(x2);
        }
    }
    (0.5 * (a + b), best.1 > 0 && best.1 < steps)
}

/// A camera of [`focals_from_view_graph`].
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationCamera {
    /// Principal point held during the search (the image centre, as a start).
    pub principal_point: Vector2<f64>,
    /// The image's longer side, px: the unit of the searched range.
    pub long_side: f64,
    /// A focal known beforehand (EXIF, given), held fixed; `None` to estimate.
    pub known_focal: Option<f64>,
}

/// The fundamental matrix of a pair whose first image (`x1`) is of camera `first`
/// and second (`x2`) of camera `second`: `x2ᵀ F x1 = 0`, pixels. The two cameras
/// may be the same.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraPairFundamental {
    pub first: usize,
    pub second: usize,
    pub f: Matrix3<f64>,
}

/// The focals of many cameras at once from the fundamental matrices of all pairs,
/// within a camera and between cameras: the focals that make every pair's
/// `E = K2ᵀ F K1` most essential (the joint form of GLOMAP's view-graph
/// calibration; Hartley & Zisserman §19.5 for one pair). Cameras with a known
/// focal are held and anchor those they share pairs with, so a camera with one
/// photo, or one per photo (`--cameras per-image`), is still calibrated. Returns
/// one entry per camera: `None` for a known camera or one with fewer than
/// `min_pairs` pairs. A camera whose pairs are all within itself gets exactly
/// [`focal_from_fundamentals`]'s estimate.
///
/// Cameras joined by pairs are solved together: all start from one shared focal
/// in units of their longer sides (the best of a grid over the range), then each
/// is searched in turn with the others held (block coordinate descent), damped
/// Newton steps follow, and a last descent. A camera's `relative_uncertainty` is
/// the largest of: its interval of doubled cost from the joint curvature of all
/// costs in log focal (for one camera, the rule of [`focal_from_fundamentals`];
/// jointly, a focal that trades against another's is not taken as fixed); how
/// far it ends when solved from all focals 1.5 times longer or shorter (a flat
/// valley, as where optical axes meet); and its jackknife deviation over groups
/// of pairs left out in turn (a valley where noise alone picks the point). It
/// counts as determined when that is at most `max_relative_uncertainty`.
pub fn focals_from_view_graph(
    cameras: &[CalibrationCamera],
    pairs: &[CameraPairFundamental],
    opt: &FocalSearchOptions,
) -> Vec<Option<FocalEstimate>> {
    let n = cameras.len();
    let mut out = vec![None; n];
    let unknown = |c: usize| cameras[c].known_focal.is_none() && cameras[c].long_side > 0.0;
    let usable_known = |c: usize| {
        cameras[c]
            .known_focal
            .is_some_and(|f| f.is_finite() && f > 0.0)
    };
    // The pairs that tell something: at least one camera to estimate, the other
    // estimated or known. Kept as given (for the one-camera estimate) and
    // normalised.
    let given: Vec<&CameraPairFundamental> = pairs
        .iter()
        .filter(|p| p.first < n && p.second < n)
        .filter(|p| unknown(p.first) || unknown(p.second))
        .filter(|p| {
            (unknown(p.first) || usable_known(p.first))
                && (unknown(p.second) || usable_known(p.second))
        })
        .filter(|p| p.f.iter().all(|v| v.is_finite()) && p.f.norm() > 0.0)
        .collect();
    let pairs: Vec<(usize, usize, Matrix3<f64>)> = given
        .iter()
        .map(|p| (p.first, p.second, p.f / p.f.norm()))
        .collect();
    let mut touching = vec![Vec::new(); n];
    for (k, &(a, b, _)) in pairs.iter().enumerate() {
        if unknown(a) {
            touching[a].push(k);
        }
        if b != a && unknown(b) {
            touching[b].push(k);
        }
    }
    // Components of the unknown cameras, joined by pairs between two of them.
    let mut root: Vec<usize> = (0..n).collect();
    fn find(root: &mut [usize], mut c: usize) -> usize {
        while root[c] != c {
            root[c] = root[root[c]];
            c = root[c];
        }
        c
    }
    for &(a, b, _) in &pairs {
        if unknown(a) && unknown(b) {
            let (ra, rb) = (find(&mut root, a), find(&mut root, b));
            root[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut components: Vec<Vec<usize>> = Vec::new();
    let mut component_of = vec![usize::MAX; n];
    for c in 0..n {
        if !unknown(c) || touching[c].is_empty() {
            continue;
        }
        let r = find(&mut root, c);
        if component_of[r] == usize::MAX {
            component_of[r] = components.len();
            components.push(Vec::new());
        }
        components[component_of[r]].push(c);
    }
    for members in components {
        if let [c] = members[..] {
            if touching[c]
                .iter()
                .all(|&k| pairs[k].0 == c && pairs[k].1 == c)
            {
                let fs: Vec<Matrix3<f64>> = touching[c].iter().map(|&k| given[k].f).collect();
                out[c] = focal_from_fundamentals(
                    &fs,
                    &cameras[c].principal_point,
                    cameras[c].long_side,
                    opt,
                );
                continue;
            }
        }
        for (c, e) in joint_focals(cameras, &pairs, &touching, &members, opt) {
            out[c] = e;
        }
    }
    out
}

/// Sweeps of the block coordinate descent at most.
const MAX_SWEEPS: usize = 100;
/// Focal changes (in log focal) below which a descent stops: the first, before
/// Newton's steps take over; the last; and those that only measure a spread
/// (judged against `max_relative_uncertainty`, a tenth).
const START_TOLERANCE: f64 = 1e-3;
const FINAL_TOLERANCE: f64 = 1e-6;
const SPREAD_TOLERANCE: f64 = 1e-4;
/// Golden-section steps of each search in the joint descent: from a bracket of
/// two grid steps to below 1e-9 in log focal.
const JOINT_GOLDEN_STEPS: usize = 36;
/// Newton's steps: at most this many, from central differences this wide in log
/// focal, for at most this many cameras (a dense solve each step; the joint
/// variances need one decomposition too).
const MAX_NEWTON_STEPS: usize = 30;
const NEWTON_STEP: f64 = 1e-4;
const MAX_NEWTON_CAMERAS: usize = 500;
/// Groups of pairs the jackknife leaves out in turn.
const JACKKNIFE_GROUPS: usize = 8;

/// One component of [`focals_from_view_graph`]: cameras to estimate (`members`)
/// joined by pairs, with the known cameras they share pairs with. Focals are
/// handled as logarithms (`theta`, one per camera of the whole problem).
struct JointProblem<'a> {
    cameras: &'a [CalibrationCamera],
    pairs: &'a [(usize, usize, Matrix3<f64>)],
    touching: &'a [Vec<usize>],
    members: &'a [usize],
    /// Each member's position in `members`; `usize::MAX` for other cameras.
    index: Vec<usize>,
    /// The pairs touching any member.
    in_component: Vec<usize>,
    opt: &'a FocalSearchOptions,
}

impl JointProblem<'_> {
    fn range(&self, c: usize) -> (f64, f64) {
        let l = self.cameras[c].long_side;
        (
            (self.opt.min_factor * l).ln(),
            (self.opt.max_factor * l).ln(),
        )
    }

    fn pair_cost(&self, theta: &[f64], k: usize) -> f64 {
        let (a, b, f) = &self.pairs[k];
        essential_cost_between(
            f,
            (theta[*a].exp(), &self.cameras[*a].principal_point),
            (theta[*b].exp(), &self.cameras[*b].principal_point),
        )
        .min(self.opt.cost_cap)
    }

    /// The summed cost of the pairs in use.
    fn total(&self, theta: &[f64], used: &[bool]) -> f64 {
        self.in_component
            .iter()
            .filter(|&&k| used[k])
            .map(|&k| self.pair_cost(theta, k))
            .sum()
    }

    /// Block coordinate descent: each member in turn searched with the others
    /// held (over the whole range in the first sweep, near its focal after),
    /// then all moved together, which is the direction one focal at a time
    /// converges slowest in (their common scale).
    fn descend(&self, theta: &mut [f64], mut whole_range: bool, tolerance: f64, used: &[bool]) {
        for _ in 0..MAX_SWEEPS {
            let mut change = 0f64;
            for &c in self.members {
                let (lo, hi) = self.range(c);
                let (a, b, steps) = if whole_range {
                    (lo, hi, GRID_STEPS)
                } else {
                    ((theta[c] - 0.05).max(lo), (theta[c] + 0.05).min(hi), 8)
                };
                let before = theta[c];
                let (best, _) = line_search(a, b, steps, JOINT_GOLDEN_STEPS, |v| {
                    theta[c] = v;
                    self.touching[c]
                        .iter()
                        .filter(|&&k| used[k])
                        .map(|&k| self.pair_cost(theta, k))
                        .sum::<f64>()
                });
                change = change.max((best - before).abs());
                theta[c] = best;
            }
            if self.members.len() > 1 {
                let base = theta.to_vec();
                let moved = |theta: &mut [f64], d: f64| {
                    for &c in self.members {
                        let (lo, hi) = self.range(c);
                        theta[c] = (base[c] + d).clamp(lo, hi);
                    }
                };
                let (shift, _) = line_search(-0.05, 0.05, 8, JOINT_GOLDEN_STEPS, |d| {
                    moved(theta, d);
                    self.total(theta, used)
                });
                moved(theta, shift);
                for &c in self.members {
                    change = change.max((theta[c] - base[c]).abs());
                }
            }
            whole_range = false;
            if change < tolerance {
                break;
            }
        }
    }

    /// Gradient and curvature of the summed cost in the members' log focals, by
    /// central differences of step `h`.
    fn derivatives(
        &self,
        theta: &[f64],
        h: f64,
        used: &[bool],
    ) -> (nalgebra::DVector<f64>, nalgebra::DMatrix<f64>) {
        let m = self.members.len();
        let mut gradient = nalgebra::DVector::<f64>::zeros(m);
        let mut hessian = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut t = theta.to_vec();
        let mut shifted = |shifts: &[(usize, f64)], k: usize| {
            for &(c, d) in shifts {
                t[c] = theta[c] + d;
            }
            let v = self.pair_cost(&t, k);
            for &(c, _) in shifts {
                t[c] = theta[c];
            }
            v
        };
        for &k in self.in_component.iter().filter(|&&k| used[k]) {
            let (a, b, _) = self.pairs[k];
            let mid = shifted(&[], k);
            // One focal moved (a pair within a camera moves both its sides).
            for &c in &[a, b][..if a == b { 1 } else { 2 }] {
                let i = self.index[c];
                if i == usize::MAX {
                    continue;
                }
                let (up, down) = (shifted(&[(c, h)], k), shifted(&[(c, -h)], k));
                gradient[i] += (up - down) / (2.0 * h);
                hessian[(i, i)] += (up + down - 2.0 * mid) / (h * h);
            }
            let (ia, ib) = (self.index[a], self.index[b]);
            if a != b && ia != usize::MAX && ib != usize::MAX {
                let v = (shifted(&[(a, h), (b, h)], k)
                    - shifted(&[(a, h), (b, -h)], k)
                    - shifted(&[(a, -h), (b, h)], k)
                    + shifted(&[(a, -h), (b, -h)], k))
                    / (4.0 * h * h);
                hessian[(ia, ib)] += v;
                hessian[(ib, ia)] += v;
            }
        }
        (gradient, hessian)
    }

    /// Newton's steps, damped until the cost falls (Levenberg–Marquardt): they
    /// take the slow modes that searching one focal at a time leaves, such as a
    /// focal drifting smoothly along a long chain of cameras.
    fn polish(&self, theta: &mut [f64], used: &[bool]) {
        if self.members.len() > MAX_NEWTON_CAMERAS {
            return;
        }
        let mut damping = 1e-6;
        for _ in 0..MAX_NEWTON_STEPS {
            let (gradient, hessian) = self.derivatives(theta, NEWTON_STEP, used);
            let before = self.total(theta, used);
            let largest = hessian.diagonal().amax().max(1e-300);
            let step = loop {
                if damping > 1e6 {
                    return;
                }
                let mut a = hessian.clone();
                for i in 0..self.members.len() {
                    a[(i, i)] += damping * (hessian[(i, i)].abs() + 1e-9 * largest);
                }
                let Some(ch) = a.cholesky() else {
                    damping *= 10.0;
                    continue;
                };
                let delta = ch.solve(&(-&gradient));
                let mut trial = theta.to_vec();
                for (i, &c) in self.members.iter().enumerate() {
                    let (lo, hi) = self.range(c);
                    trial[c] = (trial[c] + delta[i]).clamp(lo, hi);
                }
                if self.total(&trial, used) < before {
                    damping = (damping / 10.0).max(1e-9);
                    let step = self
                        .members
                        .iter()
                        .map(|&c| (trial[c] - theta[c]).abs())
                        .fold(0f64, f64::max);
                    theta.copy_from_slice(&trial);
                    break step;
                }
                damping *= 10.0;
            };
            if step < FINAL_TOLERANCE {
                return;
            }
        }
    }

    /// The minimum from `theta`: descent, Newton's steps, descent again.
    fn solve(&self, theta: &mut [f64], whole_range: bool, tolerance: f64, used: &[bool]) {
        self.descend(theta, whole_range, START_TOLERANCE.max(tolerance), used);
        self.polish(theta, used);
        self.descend(theta, false, tolerance, used);
    }
}

/// [`focals_from_view_graph`] on one component of cameras joined by pairs.
fn joint_focals(
    cameras: &[CalibrationCamera],
    pairs: &[(usize, usize, Matrix3<f64>)],
    touching: &[Vec<usize>],
    members: &[usize],
    opt: &FocalSearchOptions,
) -> Vec<(usize, Option<FocalEstimate>)> {
    let mut index = vec![usize::MAX; cameras.len()];
    for (i, &c) in members.iter().enumerate() {
        index[c] = i;
    }
    let mut in_component: Vec<usize> = members
        .iter()
        .flat_map(|&c| touching[c].iter().copied())
        .collect();
    in_component.sort_unstable();
    in_component.dedup();
    let problem = JointProblem {
        cameras,
        pairs,
        touching,
        members,
        index,
        in_component,
        opt,
    };
    let all = vec![true; pairs.len()];
    // Log focals of all cameras: known ones held, members searched, all of them
    // first at one focal in units of their longer sides (the best of a grid).
    let mut theta: Vec<f64> = cameras
        .iter()
        .map(|c| c.known_focal.map_or(0.0, f64::ln))
        .collect();
    let common = |theta: &mut [f64], s: f64| {
        for &c in members {
            theta[c] = s + cameras[c].long_side.ln();
        }
    };
    let (start, _) = line_search(
        opt.min_factor.ln(),
        opt.max_factor.ln(),
        GRID_STEPS,
        JOINT_GOLDEN_STEPS,
        |s| {
            common(&mut theta, s);
            problem.total(&theta, &all)
        },
    );
    common(&mut theta, start);
    problem.solve(&mut theta, true, FINAL_TOLERANCE, &all);
    // How far each focal can move. (1) Where the costs leave the focals free
    // along a curve (optical axes meeting, forward motion), a solve started from
    // all focals 1.5 times longer or shorter ends elsewhere on it. (2) Where
    // noise alone picks a point on such a curve, a jackknife over groups of
    // pairs moves it: the standard deviation of each focal over the solves with
    // one group left out in turn, each started from the estimate.
    // The solves are independent: side by side, collected in order. The shift is
    // the factor of 1.5 that the curvature below is also taken over (the step of
    // focal_from_fundamentals).
    let h = 1.5f64.ln();
    let groups = JACKKNIFE_GROUPS.min(problem.in_component.len());
    let jobs: Vec<Option<usize>> = if opt.measure_spread {
        [None, None]
            .into_iter()
            .chain((0..if groups >= 2 { groups } else { 0 }).map(Some))
            .collect()
    } else {
        Vec::new()
    };
    let solved: Vec<Vec<f64>> = jobs
        .par_iter()
        .enumerate()
        .map(|(j, group)| {
            let mut t = theta.clone();
            let mut used = all.clone();
            match group {
                None => {
                    let d = if j == 0 { h } else { -h };
                    for &c in members {
                        let (lo, hi) = problem.range(c);
                        t[c] = (t[c] + d).clamp(lo, hi);
                    }
                }
                Some(g) => {
                    for (r, &k) in problem.in_component.iter().enumerate() {
                        used[k] = r % groups != *g;
                    }
                }
            }
            problem.solve(&mut t, false, SPREAD_TOLERANCE, &used);
            t
        })
        .collect();
    let mut spread = vec![0f64; cameras.len()];
    for t in solved.iter().take(2) {
        for &c in members {
            spread[c] = spread[c].max((t[c] - theta[c]).abs());
        }
    }
    let replicates = solved.get(2..).unwrap_or_default();
    let jackknife = |c: usize| {
        if !opt.measure_spread {
            return 0.0;
        }
        if replicates.len() < 2 {
            return f64::INFINITY;
        }
        let g = replicates.len() as f64;
        let mean = replicates.iter().map(|t| t[c]).sum::<f64>() / g;
        let ss: f64 = replicates.iter().map(|t| (t[c] - mean).powi(2)).sum();
        ((g - 1.0) / g * ss).sqrt()
    };
    // Curvature over the same factor: variances from its inverse; a flat
    // direction (a focal trading against another) leaves the cameras it involves
    // undetermined.
    let (_, hessian) = problem.derivatives(&theta, h, &all);
    // Beyond the cameras a dense solve is made for, each focal's variance with
    // the others held (smaller: the spread and the jackknife still count).
    let dense = members.len() <= MAX_NEWTON_CAMERAS;
    let diagonal = hessian.diagonal();
    let eigen = dense.then(|| nalgebra::SymmetricEigen::new(hessian));
    let scale = (eigen.iter())
        .flat_map(|e| e.eigenvalues.iter())
        .fold(0f64, |a, v| a.max(v.abs()));
    let variance = |i: usize| {
        let Some(eigen) = &eigen else {
            return if diagonal[i] > 0.0 {
                1.0 / diagonal[i]
            } else {
                f64::INFINITY
            };
        };
        let mut v = 0.0;
        for (k, &l) in eigen.eigenvalues.iter().enumerate() {
            let w = eigen.eigenvectors[(i, k)].powi(2);
            if l > 1e-12 * scale && scale > 0.0 {
                v += w / l;
            } else if w > 1e-9 {
                return f64::INFINITY;
            }
        }
        v
    };
    let noise = problem.total(&theta, &all) / problem.in_component.len() as f64;
    members
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let nc = touching[c].len();
            if nc < opt.min_pairs {
                return (c, None);
            }
            let mean = |d: f64| {
                let mut t = theta.clone();
                t[c] += d;
                touching[c]
                    .iter()
                    .map(|&k| problem.pair_cost(&t, k))
                    .sum::<f64>()
                    / nc as f64
            };
            // An optimum within a grid step of the range's border is not an estimate.
            let (lo, hi) = problem.range(c);
            let step = (hi - lo) / GRID_STEPS as f64;
            let inside = theta[c] > lo + step && theta[c] < hi - step;
            let cost = mean(0.0);
            let contrast = 0.5 * (mean(-h) + mean(h)) - cost;
            // An infinite variance stays infinite (`max` would drop the NaN of
            // a noise-free 0 · ∞).
            let v = variance(i);
            let curvature = if v.is_finite() {
                (2.0 * noise * nc as f64 * v).sqrt()
            } else {
                f64::INFINITY
            };
            let relative_uncertainty = curvature.max(spread[c]).max(jackknife(c)).exp_m1();
            (
                c,
                Some(FocalEstimate {
                    focal: theta[c].exp(),
                    cost,
                    contrast,
                    relative_uncertainty,
                    pairs: nc,
                    determined: inside && relative_uncertainty <= opt.max_relative_uncertainty,
                }),
            )
        })
        .collect()
}

/// Options of [`split_by_focal`]; defaults in [`Default`].
#[derive(Clone, Debug)]
pub struct FocalSplitOptions {
    /// Smallest ratio between the per-image focals on the two sides of a split.
    /// Default 1.03: on the photos of one focal measured, the widest gap between
    /// the sorted per-image focals was below it, or its split failed the cost test.
    pub min_focal_ratio: f64,
    /// How many times lower the median cost of the pairs that touch the smaller
    /// side must be with a focal for each side than with one shared focal.
    /// Default 3: on photos of one focal such a split fitted those pairs at most
    /// 1.03 times better, and on repeated structure 0.35 times; zooms of 6 to 25 %
    /// fitted them 9 to 35 times better (BENCHMARKS.md, "Photos of one size at two
    /// zoom settings").
    pub min_cost_ratio: f64,
    /// Fewest pairs that touch the smaller side. Default 3.
    pub min_pairs: usize,
    /// The searches of the per-image and the shared focals. Default: those of
    /// [`FocalSearchOptions`], without measuring the spread (only the estimates
    /// are compared).
    pub search: FocalSearchOptions,
}

impl Default for FocalSplitOptions {
    fn default() -> Self {
        Self {
            min_focal_ratio: 1.03,
            min_cost_ratio: 3.0,
            min_pairs: 3,
            search: FocalSearchOptions {
                measure_spread: false,
                ..Default::default()
            },
        }
    }
}

/// The median of `v`; `None` when empty.
fn median_of(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    (n > 0).then(|| 0.5 * (v[(n - 1) / 2] + v[n / 2]))
}

/// Rounds of [`split_by_focal`]'s reassignment of images to the sides, at most.
const MAX_REASSIGNMENTS: usize = 10;

/// One side of [`split_by_focal`]: images taken at one focal length.
#[derive(Clone, Debug, PartialEq)]
pub struct FocalGroup {
    /// The images (indices of the caller's), in increasing order.
    pub images: Vec<usize>,
    /// The group's focal from the split that made it; `None` for an unsplit camera.
    pub focal: Option<f64>,
    /// Median cost of the pairs touching the smaller side of that split, with one
    /// shared focal and with a focal for each side (0 for an unsplit camera).
    pub cost_shared: f64,
    pub cost_split: f64,
}

/// The images of one camera (`camera`, images `0..num_images`) grouped by the focal
/// length their fundamental matrices (`(i, j, F)`, `x_jᵀ F x_i = 0`) say they were
/// taken at: photos of one size and device without an EXIF focal share a camera,
/// and a zoom turned between them makes that camera wrong for all of them. Each
/// image's own focal is solved from the view graph ([`focals_from_view_graph`] with
/// a camera per image); a group is cut at the widest gap between its sorted focals
/// when that gap is a ratio of at least `min_focal_ratio` and a focal for each side
/// lowers the median cost ([`essential_cost_between`]) of the pairs touching the
/// smaller side at least `min_cost_ratio` times from one shared focal's (a model
/// comparison on those pairs alone, so that a single zoomed photo among many is
/// found too); the sides are cut again in turn.
/// Images without an estimate of their own stay with the larger side. Groups are
/// returned in the order of their first image; one group is no split.
pub fn split_by_focal(
    camera: &CalibrationCamera,
    num_images: usize,
    pairs: &[(usize, usize, Matrix3<f64>)],
    opt: &FocalSplitOptions,
) -> Vec<FocalGroup> {
    let unsplit = |images: Vec<usize>| FocalGroup {
        images,
        focal: None,
        cost_shared: 0.0,
        cost_split: 0.0,
    };
    let all: Vec<usize> = (0..num_images).collect();
    let pairs: Vec<&(usize, usize, Matrix3<f64>)> = pairs
        .iter()
        .filter(|p| p.0 < num_images && p.1 < num_images && p.0 != p.1)
        .collect();
    if num_images < 2 || pairs.len() < opt.min_pairs || camera.known_focal.is_some() {
        return vec![unsplit(all)];
    }
    let own_camera = CalibrationCamera {
        known_focal: None,
        ..camera.clone()
    };
    // Each image its own camera: its focal from its pairs, the others' free too.
    let per_image = focals_from_view_graph(
        &vec![own_camera.clone(); num_images],
        &(pairs.iter())
            .map(|&&(i, j, f)| CameraPairFundamental {
                first: i,
                second: j,
                f,
            })
            .collect::<Vec<_>>(),
        &opt.search,
    );
    let own: Vec<Option<f64>> = per_image
        .iter()
        .map(|e| e.as_ref().map(|e| e.focal))
        .collect();
    // The focal of each side (`side[image]`, 0 or 1) of `images`, solved jointly
    // from the pairs within them.
    let within = |images: &[usize]| {
        let mut inside = vec![false; num_images];
        images.iter().for_each(|&i| inside[i] = true);
        pairs
            .iter()
            .copied()
            .filter(move |p| inside[p.0] && inside[p.1])
    };
    let solve = |images: &[usize], side: &[u8], sides: usize| -> Vec<Option<f64>> {
        let cams = vec![own_camera.clone(); sides];
        let sided: Vec<CameraPairFundamental> = within(images)
            .map(|&(i, j, f)| CameraPairFundamental {
                first: side[i] as usize,
                second: side[j] as usize,
                f,
            })
            .collect();
        let est = focals_from_view_graph(&cams, &sided, &opt.search);
        est.iter().map(|e| e.as_ref().map(|e| e.focal)).collect()
    };
    // The median cost, under the focal of each image, of the pairs within
    // `images` that touch side 1 (a median: the wrong F of look-alike views fit
    // no focal, and a mean lets a split that fits them a little better win);
    // and how many there are.
    let touching_cost = |images: &[usize], side: &[u8], focal_of: &dyn Fn(usize) -> Option<f64>| {
        let pp = &camera.principal_point;
        let costs: Vec<f64> = within(images)
            .filter(|p| side[p.0] == 1 || side[p.1] == 1)
            .filter_map(|&(i, j, f)| {
                let (fi, fj) = (focal_of(i)?, focal_of(j)?);
                Some(essential_cost_between(&(f / f.norm()), (fi, pp), (fj, pp)))
            })
            .collect();
        let n = costs.len();
        (median_of(costs), n)
    };
    let mut done = Vec::new();
    let mut todo = vec![unsplit(all)];
    while let Some(group) = todo.pop() {
        let mut known: Vec<(f64, usize)> = (group.images.iter())
            .filter_map(|&i| own[i].map(|f| (f.ln(), i)))
            .collect();
        known.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let cut = (1..known.len())
            .map(|k| (known[k].0 - known[k - 1].0, k))
            .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
        let Some((_, k)) = cut.filter(|c| c.0 >= opt.min_focal_ratio.ln()) else {
            done.push(group);
            continue;
        };
        // Side 1: the images above the cut, or below it where those are fewer;
        // images without a focal of their own stay with the larger side (0).
        let upper_is_smaller = known.len() - k <= k;
        let mut side = vec![0u8; num_images];
        for (rank, &(_, i)) in known.iter().enumerate() {
            side[i] = u8::from((rank >= k) == upper_is_smaller);
        }
        // Each image then goes to the side whose focal fits its pairs better (by
        // their median cost, its partners at their sides' focals), the sides'
        // focals are solved again, until no image moves: the per-image focals only
        // start it, since where they scatter (few or weak pairs) the gap between
        // two zoom settings need not be their widest.
        let mut of_image: Vec<Vec<&(usize, usize, Matrix3<f64>)>> = vec![Vec::new(); num_images];
        for p in within(&group.images) {
            of_image[p.0].push(p);
            of_image[p.1].push(p);
        }
        let mut split = solve(&group.images, &side, 2);
        for _ in 0..MAX_REASSIGNMENTS {
            let pp = &camera.principal_point;
            let mut moved = false;
            let mut next = side.clone();
            for &i in &group.images {
                let cost_at = |focal: f64| {
                    let at = |k: usize| {
                        if k == i {
                            Some(focal)
                        } else {
                            split[side[k] as usize]
                        }
                    };
                    median_of(
                        (of_image[i].iter())
                            .filter_map(|&&(a, b, f)| {
                                let (fa, fb) = (at(a)?, at(b)?);
                                Some(essential_cost_between(&(f / f.norm()), (fa, pp), (fb, pp)))
                            })
                            .collect(),
                    )
                };
                if let (Some(f0), Some(f1)) = (split[0], split[1]) {
                    if let (Some(c0), Some(c1)) = (cost_at(f0), cost_at(f1)) {
                        let better = u8::from(c1 < c0);
                        moved |= better != side[i];
                        next[i] = better;
                    }
                }
            }
            let ones = group.images.iter().filter(|&&i| next[i] == 1).count();
            if !moved || ones == 0 || ones == group.images.len() {
                break;
            }
            // Side 1 stays the smaller one.
            if 2 * ones > group.images.len() {
                group.images.iter().for_each(|&i| next[i] = 1 - next[i]);
            }
            side = next;
            split = solve(&group.images, &side, 2);
        }
        let shared = solve(&group.images, &vec![0; num_images], 1);
        let (cost_shared, _) = touching_cost(&group.images, &side, &|_| shared[0]);
        let (cost_split, count) = touching_cost(&group.images, &side, &|i| split[side[i] as usize]);
        let accepted = match (cost_shared, cost_split) {
            (Some(a), Some(b)) => count >= opt.min_pairs && a >= opt.min_cost_ratio * b,
            _ => false,
        };
        if !accepted {
            done.push(group);
            continue;
        }
        for s in [0, 1] {
            todo.push(FocalGroup {
                images: (group.images.iter().copied())
                    .filter(|&i| side[i] == s)
                    .collect(),
                focal: split[s as usize],
                cost_shared: cost_shared.unwrap_or(0.0),
                cost_split: cost_split.unwrap_or(0.0),
            });
        }
    }
    done.sort_by_key(|g| g.images[0]);
    done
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
        pair_f_between(rng, (focal, focal), r, t, noise)
    }

    /// [`pair_f`] between two cameras: the first image's focal, then the second's.
    fn pair_f_between(
        rng: &mut synth::SceneRng,
        (focal1, focal2): (f64, f64),
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        noise: f64,
    ) -> Matrix3<f64> {
        let kf = |focal: f64| Matrix3::new(focal, 0.0, 640.0, 0.0, focal, 480.0, 0.0, 0.0, 1.0);
        let (k, k2) = (kf(focal1), kf(focal2));
        let k_inv = k.try_inverse().unwrap();
        let k2_inv = k2.try_inverse().unwrap();
        if noise == 0.0 {
            return k2_inv.transpose() * skew(t) * r * k_inv;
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
            let b = k2 * q / q.z;
            let n = |rng: &mut synth::SceneRng| synth::gaussian(rng) * noise;
            x1.push(Vector2::new(a.x + n(rng), a.y + n(rng)));
            x2.push(Vector2::new(b.x + n(rng), b.y + n(rng)));
        }
        fundamental_eight_point(&x1, &x2).unwrap()
    }

    /// The relative pose (R, unit t) between two cameras on a circle of radius 8
    /// looking at its centre, at angles `a1` and `a2`: a turntable.
    fn turntable_pair(a1: f64, a2: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let cam = |a: f64| {
            let c = Vector3::new(8.0 * a.sin(), 0.0, -8.0 * a.cos());
            let z = (-c).normalize();
            let x = Vector3::y().cross(&z).normalize();
            let y = z.cross(&x);
            let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
            (r, -(r * c))
        };
        let ((r1, t1), (r2, t2)) = (cam(a1), cam(a2));
        let r = r2 * r1.transpose();
        let t = t2 - r * t1;
        (r, t / t.norm())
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

    /// Every pair of `focals.len()` images, each with a random motion and its own
    /// focal, F from 200 projections with 0.5 px noise; `i < j`, `x_jᵀ F x_i = 0`.
    fn pairs_of(rng: &mut synth::SceneRng, focals: &[f64]) -> Vec<(usize, usize, Matrix3<f64>)> {
        let mut pairs = Vec::new();
        for i in 0..focals.len() {
            for j in i + 1..focals.len() {
                let r = synth::random_rotation_of_angle(rng, 0.25);
                let t = synth::random_unit_vector(rng);
                pairs.push((
                    i,
                    j,
                    pair_f_between(rng, (focals[i], focals[j]), &r, &t, 0.5),
                ));
            }
        }
        pairs
    }

    fn split(focals: &[f64], pairs: &[(usize, usize, Matrix3<f64>)]) -> Vec<FocalGroup> {
        let camera = CalibrationCamera {
            principal_point: Vector2::new(640.0, 480.0),
            long_side: 1280.0,
            known_focal: None,
        };
        split_by_focal(&camera, focals.len(), pairs, &FocalSplitOptions::default())
    }

    /// Photos of one size at two zoom settings (900 and 1150 px), and one zoomed
    /// photo among eight: each focal gets its group, near its truth. Photos of one
    /// focal, on random motions or on a turntable (optical axes meeting, where a
    /// photo's own focal is weakly fixed), stay one group.
    #[test]
    fn photos_are_grouped_by_the_focal_they_were_taken_at() {
        let mut rng = synth::rng(21);
        let two: Vec<f64> = (0..10)
            .map(|i| if i % 3 == 0 && i > 0 { 1150.0 } else { 900.0 })
            .collect();
        let groups = split(&two, &pairs_of(&mut rng, &two));
        assert_eq!(groups.len(), 2, "{groups:?}");
        assert_eq!(groups[0].images, vec![0, 1, 2, 4, 5, 7, 8]);
        assert_eq!(groups[1].images, vec![3, 6, 9]);
        for (g, truth) in groups.iter().zip([900.0, 1150.0]) {
            let f = g.focal.unwrap();
            assert!((f / truth - 1.0).abs() < 0.05, "{truth}: {g:?}");
            assert!(g.cost_shared > 5.0 * g.cost_split, "{g:?}");
        }
        let one_zoomed: Vec<f64> = (0..9)
            .map(|i| if i == 4 { 1100.0 } else { 900.0 })
            .collect();
        let groups = split(&one_zoomed, &pairs_of(&mut rng, &one_zoomed));
        assert_eq!(groups.len(), 2, "{groups:?}");
        assert_eq!(groups[1].images, vec![4]);
        for seed in 0..6 {
            let mut rng = synth::rng(100 + seed);
            let same = vec![900.0; 10];
            let groups = split(&same, &pairs_of(&mut rng, &same));
            assert_eq!(groups.len(), 1, "seed {seed}: {groups:?}");
            assert_eq!(groups[0].images, (0..10).collect::<Vec<_>>());
        }
        // A turntable: 12 photos 30° apart, each with its next three.
        use std::f64::consts::FRAC_PI_6;
        let mut turntable = Vec::new();
        for i in 0..12 {
            for d in 1..=3 {
                let j = (i + d) % 12;
                let (r, t) = turntable_pair(i as f64 * FRAC_PI_6, j as f64 * FRAC_PI_6);
                turntable.push((i, j, pair_f_between(&mut rng, (900.0, 900.0), &r, &t, 0.5)));
            }
        }
        assert_eq!(split(&[900.0; 12], &turntable).len(), 1);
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
        let fs: Vec<_> = (0..8)
            .map(|k| {
                let (r, t) = turntable_pair(0.2 * k as f64, 0.2 * k as f64 + 0.2);
                // Points around the turntable centre, in camera-1 coordinates.
                pair_f(&mut rng, 900.0, &r, &t, 0.0)
            })
            .collect();
        let e = estimate(&fs);
        assert!(!e.determined, "{e:?}");
    }

    const PP: Vector2<f64> = Vector2::new(640.0, 480.0);

    fn unknown_camera() -> CalibrationCamera {
        CalibrationCamera {
            principal_point: PP,
            long_side: 1280.0,
            known_focal: None,
        }
    }

    /// A random pair between two cameras, as [`CameraPairFundamental`].
    fn random_pair(
        rng: &mut synth::SceneRng,
        (first, second): (usize, usize),
        focals: &[f64],
        noise: f64,
    ) -> CameraPairFundamental {
        let r = synth::random_rotation_of_angle(rng, 0.25);
        let t = synth::random_unit_vector(rng);
        CameraPairFundamental {
            first,
            second,
            f: pair_f_between(rng, (focals[first], focals[second]), &r, &t, noise),
        }
    }

    #[test]
    fn one_camera_per_photo_from_the_pairs_between_them() {
        // Six photos from six unknown cameras: no pair lies within a camera.
        let mut rng = synth::rng(21);
        let focals = [700.0, 850.0, 1000.0, 1200.0, 900.0, 1500.0];
        let cameras = vec![unknown_camera(); focals.len()];
        let mut pairs = Vec::new();
        for a in 0..focals.len() {
            for b in a + 1..focals.len() {
                pairs.push(random_pair(&mut rng, (a, b), &focals, 0.5));
            }
        }
        let est = focals_from_view_graph(&cameras, &pairs, &FocalSearchOptions::default());
        for (c, e) in est.iter().enumerate() {
            let e = e.as_ref().expect("an estimate");
            eprintln!("camera {c} (focal {}): {e:?}", focals[c]);
            assert_eq!(e.pairs, 5);
            assert!(e.determined, "camera {c}: {e:?}");
            assert!(
                (e.focal / focals[c] - 1.0).abs() < 0.03,
                "camera {c}: {} against {}",
                e.focal,
                focals[c]
            );
        }
        // Exact pairs give the exact focals.
        let exact: Vec<_> = (0..focals.len())
            .flat_map(|a| (a + 1..focals.len()).map(move |b| (a, b)))
            .map(|ab| random_pair(&mut rng, ab, &focals, 0.0))
            .collect();
        let est = focals_from_view_graph(&cameras, &exact, &FocalSearchOptions::default());
        for (c, e) in est.iter().enumerate() {
            let e = e.as_ref().unwrap();
            assert!(
                (e.focal / focals[c] - 1.0).abs() < 1e-6,
                "camera {c}: {e:?}"
            );
        }
    }

    #[test]
    fn a_camera_with_one_photo_is_anchored_by_a_known_one() {
        // Five photos of a camera whose focal is known (EXIF) and one photo of
        // another camera: its five pairs with the first camera fix its focal.
        let mut rng = synth::rng(22);
        let focals = [1000.0, 1400.0];
        let mut cameras = vec![unknown_camera(); 2];
        cameras[0].known_focal = Some(1000.0);
        let mut pairs: Vec<_> = (0..5)
            .map(|_| random_pair(&mut rng, (0, 1), &focals, 0.5))
            .collect();
        // Pairs within the known camera tell nothing and change nothing.
        let est = focals_from_view_graph(&cameras, &pairs, &FocalSearchOptions::default());
        pairs.push(random_pair(&mut rng, (0, 0), &focals, 0.5));
        let again = focals_from_view_graph(&cameras, &pairs, &FocalSearchOptions::default());
        assert_eq!(est, again);
        assert!(est[0].is_none());
        let e = est[1].as_ref().unwrap();
        assert!(e.determined && e.pairs == 5, "{e:?}");
        assert!((e.focal / 1400.0 - 1.0).abs() < 0.02, "{e:?}");
        // The same photo as the second image of each pair: F transposed.
        let flipped: Vec<_> = pairs[..5]
            .iter()
            .map(|p| CameraPairFundamental {
                first: 1,
                second: 0,
                f: p.f.transpose(),
            })
            .collect();
        let e2 = focals_from_view_graph(&cameras, &flipped, &FocalSearchOptions::default());
        assert!((e2[1].as_ref().unwrap().focal / e.focal - 1.0).abs() < 1e-9);
        // A pair the wrong way round (the known camera's F read as the other's)
        // does not fit: so the orientation is used, not ignored.
        let wrong: Vec<_> = flipped
            .iter()
            .map(|p| CameraPairFundamental {
                f: p.f.transpose(),
                ..p.clone()
            })
            .collect();
        let e3 = focals_from_view_graph(&cameras, &wrong, &FocalSearchOptions::default());
        let e3 = e3[1].as_ref().unwrap();
        assert!(e3.cost > 10.0 * e.cost.max(1e-4), "{e3:?} against {e:?}");
    }

    #[test]
    fn a_camera_only_within_itself_gets_the_single_camera_estimate() {
        let mut rng = synth::rng(23);
        let focals = [900.0, 1100.0];
        let mut pairs: Vec<_> = (0..6)
            .map(|_| random_pair(&mut rng, (0, 0), &focals, 0.5))
            .collect();
        pairs.extend((0..4).map(|_| random_pair(&mut rng, (1, 1), &focals, 0.5)));
        let cameras = vec![unknown_camera(); 2];
        let est = focals_from_view_graph(&cameras, &pairs, &FocalSearchOptions::default());
        for c in 0..2 {
            let fs: Vec<_> = pairs.iter().filter(|p| p.first == c).map(|p| p.f).collect();
            assert_eq!(est[c], Some(estimate(&fs)), "camera {c}");
            assert!((est[c].as_ref().unwrap().focal / focals[c] - 1.0).abs() < 0.03);
        }
        // Fewer than min_pairs: no estimate.
        let est = focals_from_view_graph(&cameras, &pairs[..7], &FocalSearchOptions::default());
        assert!(est[0].is_some() && est[1].is_none());
    }

    #[test]
    fn a_turntable_with_a_camera_per_photo_is_undetermined() {
        // Optical axes all meeting: no focal is fixed, alone or jointly.
        let mut rng = synth::rng(24);
        let focals = [900.0, 950.0, 1000.0, 1050.0, 1100.0, 1150.0];
        let mut pairs = Vec::new();
        for a in 0..focals.len() {
            for b in a + 1..(a + 3).min(focals.len()) {
                let (r, t) = turntable_pair(0.2 * a as f64, 0.2 * b as f64);
                pairs.push(CameraPairFundamental {
                    first: a,
                    second: b,
                    f: pair_f_between(&mut rng, (focals[a], focals[b]), &r, &t, 0.3),
                });
            }
        }
        let cameras = vec![unknown_camera(); focals.len()];
        let est = focals_from_view_graph(&cameras, &pairs, &FocalSearchOptions::default());
        for (c, e) in est.iter().enumerate() {
            let e = e.as_ref().unwrap();
            eprintln!("turntable, camera {c}: {e:?}");
            assert!(!e.determined, "camera {c}: {e:?}");
        }
    }

    #[test]
    fn forward_motion_with_a_camera_per_photo_is_undetermined() {
        let mut rng = synth::rng(25);
        let focals = [700.0, 720.0, 760.0, 800.0, 740.0];
        let mut pairs = Vec::new();
        for a in 0..focals.len() {
            for b in a + 1..focals.len() {
                let r = synth::random_rotation_of_angle(&mut rng, 0.01);
                let t = Vector3::new(
                    0.03 * synth::gaussian(&mut rng),
                    0.01 * synth::gaussian(&mut rng),
                    1.0,
                );
                pairs.push(CameraPairFundamental {
                    first: a,
                    second: b,
                    f: pair_f_between(&mut rng, (focals[a], focals[b]), &r, &t.normalize(), 0.5),
                });
            }
        }
        let cameras = vec![unknown_camera(); focals.len()];
        let est = focals_from_view_graph(&cameras, &pairs, &FocalSearchOptions::default());
        for (c, e) in est.iter().enumerate() {
            eprintln!("forward, camera {c}: {e:?}");
            assert!(!e.as_ref().unwrap().determined, "camera {c}: {e:?}");
        }
    }

    #[test]
    fn the_essential_gap_agrees_with_the_svd() {
        let mut rng = synth::rng(31);
        let by_svd = |a: &Matrix3<f64>| {
            let mut sv: Vec<f64> = a.singular_values().iter().copied().collect();
            sv.sort_by(|x, y| y.total_cmp(x));
            (sv[0] - sv[1]) / (sv[0] + sv[1])
        };
        for k in 0..3000 {
            let a = Matrix3::from_fn(|_, _| synth::gaussian(&mut rng));
            let svd = a.svd(true, true);
            let (u, v) = (svd.u.unwrap(), svd.v_t.unwrap());
            // Rank 2 at scales from 1e-3 to 1e3, some with equal singular values
            // (essential), some with a small third one.
            let s1 = 10f64.powi(k % 7 - 3);
            let s2 = if k % 4 == 0 {
                s1
            } else {
                s1 * (0.05 + 0.9 * (k % 13) as f64 / 13.0)
            };
            let s3 = if k % 5 == 0 { 1e-7 * s1 } else { 0.0 };
            let e = u * Matrix3::from_diagonal(&Vector3::new(s1, s2, s3)) * v;
            let (ours, svd_gap) = (essential_gap(&e), by_svd(&e));
            let tolerance = if s3 > 0.0 { 1e-6 } else { 1e-12 };
            assert!(
                (ours - svd_gap).abs() <= tolerance,
                "{k}: {ours} against {svd_gap}"
            );
            if k % 4 == 0 && s3 == 0.0 {
                assert!(ours < 1e-12, "{k}: an essential matrix: {ours}");
            }
        }
        // Below rank 2: not essential.
        let rank1 = Vector3::new(1.0, 2.0, 3.0) * Vector3::new(0.5, -1.0, 2.0).transpose();
        assert_eq!(essential_gap(&rank1), 1.0);
        assert_eq!(essential_gap(&Matrix3::zeros()), 1.0);
    }
}
