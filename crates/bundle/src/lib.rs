//! Sparse bundle adjustment (Triggs et al., "Bundle adjustment — a modern
//! synthesis", 2000; H&Z §A6.3): Levenberg–Marquardt over camera poses, camera
//! intrinsics shared per camera, and 3D points, with analytic Jacobians from the
//! camera models, the Schur complement that eliminates the points, and robust
//! losses. The reduced camera system is solved by a dense Cholesky factorisation
//! (faer) — right for up to a few thousand camera parameters.
//!
//! Determinism: residuals and Jacobians are evaluated in parallel into
//! per-observation slots and accumulated in a fixed order, so results do not
//! depend on the number of threads.

mod problem;
mod solver;

pub use problem::{BundleProblem, Loss, Observation, ParameterPrior};
pub use solver::{solve, BundleOptions, BundleSummary};
