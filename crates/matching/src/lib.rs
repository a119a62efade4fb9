//! Matching: exact nearest neighbours of SIFT descriptors — a fused 8-bit kernel
//! (AVX-512 VNNI) where the CPU has it, else a blocked f32 matrix product (faer
//! GEMM) — Lowe's ratio test and mutual consistency; guided
//! matching along epipolar lines once the geometry is known (H&Z §11.6, the
//! seeds' 003 §5.1); and normalised cross-correlation matching of corners
//! within a disparity window; image retrieval (a visual vocabulary and tf-idf
//! bags of words) to choose the pairs worth matching in large collections.

pub mod correlation;
pub mod descriptor;
mod int8;
pub mod retrieval;

pub use correlation::{match_by_correlation, CorrelationOptions};
pub use descriptor::{guided_matches, match_descriptors, Candidates, MatchOptions, NUM_CANDIDATES};
pub use retrieval::{RetrievalIndex, RetrievalOptions, Vocabulary};
