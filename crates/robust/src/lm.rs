//! A small dense Levenberg–Marquardt solver for refinement problems with a
//! fixed number of parameters (Nocedal & Wright §10.3; Marquardt 1963).

use nalgebra::{SMatrix, SVector};

/// A least-squares problem on a manifold with `P` local parameters.
pub trait LeastSquares<const P: usize> {
    type State: Clone;
    /// Accumulates `J^T J` and `J^T r` at `state` into the zeroed outputs and
    /// returns the cost `1/2 sum r^2`.
    fn linearize(
        &self,
        state: &Self::State,
        jtj: &mut SMatrix<f64, P, P>,
        jtr: &mut SVector<f64, P>,
    ) -> f64;
    /// As [`Self::linearize`] where the caller already knows the cost at `state`
    /// (from [`Self::cost`], after a step it accepted): an implementation may skip
    /// the cost, which under a robust loss takes a logarithm per residual, and
    /// return `None`. Default: `linearize`'s cost.
    fn linearize_known_cost(
        &self,
        state: &Self::State,
        jtj: &mut SMatrix<f64, P, P>,
        jtr: &mut SVector<f64, P>,
    ) -> Option<f64> {
        Some(self.linearize(state, jtj, jtr))
    }
    /// The cost `1/2 sum r^2` at `state`.
    fn cost(&self, state: &Self::State) -> f64;
    /// Moves `state` by the local step `delta`.
    fn retract(&self, state: &Self::State, delta: &SVector<f64, P>) -> Self::State;
}

/// Options of [`levenberg_marquardt`]. Defaults: 30 iterations, initial damping
/// 1e-4 (relative to the diagonal), stop at a relative cost decrease below 1e-10.
#[derive(Clone, Debug)]
pub struct LmOptions {
    pub max_iterations: usize,
    pub initial_lambda: f64,
    pub function_tolerance: f64,
    pub step_tolerance: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            initial_lambda: 1e-4,
            function_tolerance: 1e-10,
            step_tolerance: 1e-12,
        }
    }
}

#[derive(Clone, Debug)]
pub struct LmSummary {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
}

/// Levenberg–Marquardt with multiplicative damping of the normal equations'
/// diagonal. Never returns a state with a higher cost than the initial one.
pub fn levenberg_marquardt<const P: usize, L: LeastSquares<P>>(
    problem: &L,
    initial: &L::State,
    opt: &LmOptions,
) -> (L::State, LmSummary) {
    let mut state = initial.clone();
    let mut jtj = SMatrix::<f64, P, P>::zeros();
    let mut jtr = SVector::<f64, P>::zeros();
    let mut cost = problem.linearize(&state, &mut jtj, &mut jtr);
    let initial_cost = cost;
    let mut lambda = opt.initial_lambda;
    let mut iterations = 0;
    if !cost.is_finite() {
        return (
            state,
            LmSummary {
                initial_cost,
                final_cost: cost,
                iterations,
            },
        );
    }
    while iterations < opt.max_iterations {
        iterations += 1;
        let mut a = jtj;
        for i in 0..P {
            a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
            continue;
        };
        let delta = -chol.solve(&jtr);
        let next = problem.retract(&state, &delta);
        let next_cost = problem.cost(&next);
        if next_cost.is_finite() && next_cost < cost {
            let decrease = (cost - next_cost) / cost.max(1e-300);
            state = next;
            cost = next_cost;
            lambda = (lambda * 0.1).max(1e-12);
            // The last step is not linearised: nothing would use it.
            if decrease < opt.function_tolerance
                || delta.norm() < opt.step_tolerance
                || iterations == opt.max_iterations
            {
                break;
            }
            jtj.fill(0.0);
            jtr.fill(0.0);
            cost = problem
                .linearize_known_cost(&state, &mut jtj, &mut jtr)
                .unwrap_or(next_cost);
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
        }
    }
    (
        state,
        LmSummary {
            initial_cost,
            final_cost: cost,
            iterations,
        },
    )
}
