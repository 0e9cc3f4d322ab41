//! Relative motion from point correspondences.
pub mod five_point;
pub mod geometry;
