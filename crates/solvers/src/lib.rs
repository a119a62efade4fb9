//! Minimal and linear solvers of multiple-view geometry.
//!
//! Conventions (shared with the rest of Parallax):
//! - two-view relations map view 1 to view 2: `x2^T F x1 = 0`, `x2 ~ H x1`,
//!   and relative poses `X2 = R X1 + t`;
//! - calibrated solvers take *normalised* image points `(X/Z, Y/Z)` (pixels
//!   passed through [`parallax_geometry::Camera::unproject`]);
//! - absolute poses are `cam_from_world`.
//!
//! Every solver returns `None` or an empty list on degenerate input instead of
//! panicking, and cites its method.

pub mod alignment;
pub mod essential;
pub mod fitting;
pub mod fundamental;
pub mod homography;
pub mod linalg;
pub mod plane_calibration;
pub mod pnp;
pub mod polynomial;
pub mod triangulation;

pub use alignment::{icp, kabsch, umeyama, IcpOptions, IcpResult, Similarity3};
pub use essential::{
    decompose_essential, essential_five_point, essential_from_pose, point_in_front,
    pose_from_essential, RelativePose,
};
pub use fitting::{fit_line_2d, fit_line_3d, fit_plane, fit_plane_weighted, Line2, Line3, Plane};
pub use fundamental::{fundamental_eight_point, fundamental_seven_point, sampson_error_sq};
pub use homography::{
    decompose_homography, homography_dlt, pose_from_homography, rotation_from_homography,
    symmetric_transfer_error_sq, HomographyPose,
};
pub use plane_calibration::{focals_from_plane_homographies, plane_pose_from_homography};
pub use pnp::{dlt_resection, p3p, pnp_dlt, pose_from_projection};
pub use triangulation::{
    closest_points, triangulate_dlt, triangulate_line, triangulate_line_from_segments,
    triangulate_midpoint, triangulation_angle,
};
