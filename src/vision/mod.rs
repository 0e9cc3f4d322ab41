//! Image-side vision: Bayer demosaicing to gray and corner detection for the
//! feature tracker.

pub mod corners;

pub use corners::{Corner, GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
