//! Structure from motion: verified two-view geometry, tracks, and incremental
//! reconstruction.

pub mod calibration;
pub mod camera_models;
pub mod image_focal;
pub mod lines;
pub mod mapper;
pub mod planes;
pub mod projective;
pub mod refine;
pub mod target_calibration;
pub mod tracks;
pub mod two_view;
pub mod video;

pub use calibration::{
    focal_from_fundamentals, focals_from_view_graph, split_by_focal, CalibrationCamera,
    CameraPairFundamental, FocalEstimate, FocalGroup, FocalSearchOptions, FocalSplitOptions,
};
pub use camera_models::{
    convert_camera, corner_distortion, growth_model, intrinsics_jackknife, intrinsics_uncertainty,
    refit_camera, select_camera_model, CameraModelFit, CameraModelSelection, CameraSelection,
    IntrinsicsUncertainty, SmoothErrorFields, AUTO_CANDIDATES, FISHEYE_TRIAL_MIN_DISTORTION,
    SYSTEMATIC_FIELD_PX,
};
pub use image_focal::{image_focal_factors, ImageFocalFit};
pub use mapper::{
    continue_mapping, incremental_mapping, keypoint_noise, readjust, KeypointNoise, MapperImage,
    MapperOptions, MapperReport, MappingProgress, Point3D, Reconstruction, VerifiedPair,
};
pub use refine::{refine_keypoints, KeypointRefinementOptions, RefinementSummary};
pub use tracks::{build_tracks, same_position_representatives, Track};
pub use two_view::{estimate_two_view, Configuration, TwoViewGeometry, TwoViewOptions};
