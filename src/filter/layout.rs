//! The error-state layout: fixed, named offsets into the state vector and covariance.
//!
//! Every error is *estimated minus true* (Groves' convention):
//! * `POS` δr^n — NED position error of the IMU [m];
//! * `VEL` δv^n — NED velocity error [m/s];
//! * `ATT` φ — attitude error in the navigation frame [rad], defined by
//!   `C_nb(est) = (I − [φ×]) · C_nb(true)`, so the correction is `q_nb ← Exp(φ) · q_nb`;
//! * `BG`, `BA` — gyro [rad/s] and accelerometer [m/s²] bias estimate errors;
//! * `SG`, `SA` — gyro and accelerometer scale-factor estimate errors [–];
//! * `DMI_SCALE` — DMI scale-factor estimate error [–]: the distance is
//!   `ticks · m_per_tick · (1 + k)`, and this is `k̂ − k`;
//! * `CAM_ATT`, `CAM_LEVER`, `CAM_DT` — camera–IMU calibration errors, estimated
//!   online when `vision_aiding.estimate_extrinsics` is set (otherwise their variance
//!   is negligible and no measurement touches them): the mounting rotation error ψ in
//!   body axes, defined by `C_bc(est) = Exp(−ψ) · C_bc(true)` like `ATT` (so the
//!   correction is `C_bc ← Exp(ψ) · C_bc`); the lever-arm error `l̂ − l` [m, body];
//!   the time-offset error `t̂_d − t_d` [s], where a camera timestamp `t` was exposed
//!   at IMU time `t + t_d`;
//! * `CLONE_POS`, `CLONE_ATT` — a stochastic clone (Roumeliotis & Burdick 2002) of the
//!   position and attitude errors at the last camera frame epoch, in the same
//!   conventions as `POS` and `ATT`: relative-pose measurements between two frames are
//!   applied against the states at both epochs, not at arrival. The clone has no
//!   dynamics; re-cloning copies the current rows and columns of `POS`/`ATT`.
//!
//! States `0..NAV_IMU` are the strapdown error model; the rest have no dynamics (their
//! rows of F are zero) and no process noise, so the covariance propagation's structured
//! path covers them.

/// Number of error states.
pub const N: usize = 35;
/// End of the strapdown error model (navigation and IMU-error states).
pub const NAV_IMU: usize = 21;
pub const DMI_SCALE: usize = 21;
pub const CAM_ATT: usize = 22;
pub const CAM_LEVER: usize = 25;
pub const CAM_DT: usize = 28;
/// The clone is the last block (the covariance check treats it on its own).
pub const CLONE_POS: usize = 29;
pub const CLONE_ATT: usize = 32;
pub const POS: usize = 0;
pub const VEL: usize = 3;
pub const ATT: usize = 6;
pub const BG: usize = 9;
pub const BA: usize = 12;
pub const SG: usize = 15;
pub const SA: usize = 18;

/// Names of the strapdown model's 3-vector blocks, in order, for logs and diagnostics.
pub const BLOCK_NAMES: [&str; NAV_IMU / 3] = [
    "position",
    "velocity",
    "attitude",
    "gyro bias",
    "accel bias",
    "gyro scale",
    "accel scale",
];

pub type StateVector = nalgebra::SVector<f64, N>;
pub type StateMatrix = nalgebra::SMatrix<f64, N, N>;
