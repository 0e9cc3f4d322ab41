//! Image-side vision: the camera model and its calibration, Bayer demosaicing to
//! gray, corner detection, the KLT feature tracker and relative motion from point
//! correspondences.

pub mod blobs;
pub mod calibration;
pub mod camera_model;
pub mod config;
pub mod corners;
pub mod lines;
pub mod local_filter;
pub mod motion;
pub mod track;

pub use camera_model::{CameraModel, LensModel};
pub use config::{MaskConfig, VisionConfig};
pub use corners::{
    Corner, GoodFeatures, ShiTomasi, bayer_rggb_to_gray, bayer_rggb_to_gray_half,
    bayer_rggb_to_gray_u8, gray_half,
};
pub use track::{MaskRegion, TrackId, Tracker, TrackerConfig};
