//! Image-side vision: the camera model and its calibration, Bayer demosaicing to
//! gray and corner detection for the feature tracker.

pub mod blobs;
pub mod calibration;
pub mod camera_model;
pub mod corners;

pub use camera_model::{CameraModel, LensModel};
pub use corners::{Corner, GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
