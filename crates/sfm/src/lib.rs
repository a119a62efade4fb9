//! Structure from motion. This crate grows with the pipeline; today it holds the
//! verified two-view geometry of an image pair.

pub mod two_view;

pub use two_view::{estimate_two_view, Configuration, TwoViewGeometry, TwoViewOptions};
