//! Sparse bundle adjustment (Triggs et al., "Bundle adjustment — a modern
//! synthesis", 2000; H&Z §A6.3): Levenberg–Marquardt over camera poses, camera
//! intrinsics shared per camera, and 3D points, with analytic Jacobians from the
//! camera models, the Schur complement that eliminates the points, and robust
//! losses. The reduced camera system is solved by dense Cholesky (faer) for up to
//! a few hundred images, by sparse Cholesky of its block-sparse form (faer,
//! symbolic factorisation reused across iterations) beyond, and by conjugate
//! gradients with a block-Jacobi preconditioner for the largest problems.
//!
//! Determinism: residuals and Jacobians are evaluated in parallel into
//! per-observation slots and accumulated in a fixed order, so results do not
//! depend on the number of threads.

mod problem;
mod reduced;
mod solver;

pub use problem::{BundleProblem, Loss, Observation, ParameterPrior};
pub use reduced::{LinearSolver, DENSE_LIMIT, SMALL_SYSTEM, SPARSE_LIMIT};
pub use solver::{
    intrinsics_covariance, intrinsics_sensitivity, solve, BundleOptions, BundleSummary,
    InfluenceReduction, IntrinsicsSensitivity,
};
