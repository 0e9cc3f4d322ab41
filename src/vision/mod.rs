//! Image-side vision: Bayer demosaicing to gray and corner detection for the
//! feature tracker.

pub mod corners;
pub mod motion;

pub use corners::{Corner, GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
