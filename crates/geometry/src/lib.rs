//! Geometry core of Parallax: rotations, rigid transforms named by frames, and
//! camera models with COLMAP's names, ids and parameter orders.
//!
//! # Pixel convention
//! Everywhere in Parallax image coordinates follow COLMAP: `x` grows to the
//! right, `y` grows downwards, and the **centre of the top-left pixel is
//! (0.5, 0.5)** — the image covers `[0, width] x [0, height]`. A principal
//! point at the image centre is therefore `(width / 2, height / 2)`.
//! Data whose pixel centres sit at integers (OpenCV, Strecha's `K`) is
//! converted by adding 0.5 to both coordinates.

pub mod camera;
pub mod pose;
pub mod rotation;
pub mod undistort;

pub use camera::{Camera, CameraError, CameraModel, Projection, MAX_PARAMS};
pub use pose::Rigid3;
pub use rotation::{angle_between_deg, exp_so3, log_so3, skew};

pub use nalgebra;
