//! Image-side vision: Bayer demosaicing to gray, corner detection and the KLT
//! feature tracker.

pub mod corners;
pub mod motion;
pub mod track;

pub use corners::{Corner, GoodFeatures, ShiTomasi, bayer_rggb_to_gray, bayer_rggb_to_gray_u8};
pub use track::{MaskRegion, TrackId, Tracker, TrackerConfig};
