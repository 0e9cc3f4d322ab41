//! Camera–IMU calibration from one pass over surveyed tape marks (the seed's §6.2,
//! Eqs. 6-1 … 6-16).
//!
//! Why a module of its own and not `vision/`: these are tools run once per
//! installation (the `calib/` of the tree's plan), built from vision pieces (the
//! camera model, the disk centroids) and navigation pieces (the smoothed INS
//! attitude), and used by neither the tracker nor the filter.
//!
//! * [`pnp`] — camera pose in the survey frame from imaged control points
//!   (homography initialisation, Gauss–Newton on the reprojection error, pixel and
//!   survey covariance from the Jacobian).
//! * [`so3`] — Log/Exp on SO(3), SLERP, and the weighted Gauss–Newton mean of
//!   rotations (the joint refinement of `R_body_cam`).
//! * [`disks`] — sub-pixel centroids of dark disks on a bright stripe.
//! * [`camera_imu`] — the pipeline: frames → PnP → closed form per frame and per
//!   mark → refinement, lever arm, and the survey verification (Table 10).

pub mod camera_imu;
pub mod disks;
pub mod pnp;
pub mod so3;
