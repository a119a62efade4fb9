//! Image features: a Gaussian scale space with separable convolution, SIFT
//! keypoints and descriptors (Lowe, "Distinctive image features from
//! scale-invariant keypoints", IJCV 2004), and sub-pixel Harris corners
//! (Harris & Stephens 1988) for small-motion video, tracked from frame to frame
//! by pyramidal Lucas–Kanade (`klt`), affine Lucas–Kanade patch
//! alignment (Baker & Matthews 2004) that refines corresponding keypoints, and the
//! inner corners of chessboard calibration targets (`chessboard`), and straight
//! line segments (`lines`: LSD, Grompone von Gioi et al., PAMI 2010).
//!
//! Coordinates: keypoints are reported in Parallax's pixel convention (the
//! centre of the top-left pixel is (0.5, 0.5)) and in the pixels of the image
//! that was passed in.

pub mod align;
pub mod chessboard;
pub mod harris;
pub mod image;
pub mod klt;
pub mod lines;
pub mod sift;

pub use align::{align, AlignOptions, Alignment, Pyramid, ReferencePatch};
pub use harris::{harris_corners, HarrisOptions};
pub use image::GrayImage;
pub use klt::{track_points, AnchorAlignment, AnchorPatch, KltOptions, TrackedPoint};
pub use sift::{extract_sift, Features, Keypoint, SiftOptions, DESCRIPTOR_SIZE, ISOTROPIC};
