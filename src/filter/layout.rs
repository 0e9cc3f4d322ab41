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
//! * `GNSS_BIAS` δg = ĝ − g — the time-correlated part of the GNSS receiver's
//!   position error, per NED axis, in units of `√c · σ_fix` (c the configured
//!   `gnss.correlated_fraction`, σ_fix the 1σ the receiver reports for the fix, per
//!   axis): the receiver's error is `b_n = √c · σ_fix ∘ g`, with `g` a unit-variance
//!   first-order Gauss–Markov process of time constant `gnss.correlation_time_s`
//!   (see [`super::measurements::gnss_position`] for why the state is scaled by the
//!   reported σ rather than held in metres). Off (c = 0): the block is decoupled
//!   from everything, has no dynamics and no measurement touches it;
//! * `CLONE_POS`, `CLONE_ATT` — a stochastic clone (Roumeliotis & Burdick 2002) of the
//!   position and attitude errors at the last camera frame epoch, in the same
//!   conventions as `POS` and `ATT`: relative-pose measurements between two frames are
//!   applied against the states at both epochs, not at arrival. The clone has no
//!   dynamics; re-cloning copies the current rows and columns of `POS`/`ATT`.
//!
//! States `0..NAV_IMU` are the strapdown error model. Of the rest only `GNSS_BIAS` has
//! dynamics, a decay `−δg/τ` with process noise (a diagonal block of F, as for the IMU
//! biases); the others have none and no process noise. Diagonal dynamics below the
//! navigation rows are what the covariance propagation's structured path covers.

/// Number of error states.
pub const N: usize = 38;
/// End of the strapdown error model (navigation and IMU-error states).
pub const NAV_IMU: usize = 21;
pub const DMI_SCALE: usize = 21;
pub const CAM_ATT: usize = 22;
pub const CAM_LEVER: usize = 25;
pub const CAM_DT: usize = 28;
/// The receiver's correlated position error (NED, normalised; see above).
pub const GNSS_BIAS: usize = 29;
/// The clone is the last block (the covariance check treats it on its own).
pub const CLONE_POS: usize = 32;
pub const CLONE_ATT: usize = 35;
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
