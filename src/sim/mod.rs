//! Deterministic trajectory and sensor simulator for tests and acceptance runs.
//!
//! Pipeline:
//! 1. [`Route`] — a start pose and road segments (stop, speed change, straight,
//!    clothoid-spiralled banked curve, vertical curve), loadable from TOML
//!    (`config/routes/*.toml`, also embedded: [`Route::shipped`]).
//! 2. [`generate`] — the truth [`Trajectory`]: `NavState` at every IMU epoch and the
//!    *perfect* IMU increments (Δθ = ∫ω_ib^b dt, Δv = ∫f^b dt in the body frame),
//!    consistent with WGS-84 normal gravity, Earth rate and transport rate.
//! 3. [`ImuErrorModel::corrupt`] — biases (constant + Gauss–Markov), scale factors,
//!    angle/velocity random walk and optional quantization, with the drawn errors
//!    returned as [`ImuErrorTruth`].
//! 4. [`simulate_gnss`] — antenna fixes with lever arm, white noise and outages;
//!    [`outage_windows_for`] places the three standard acceptance outages.
//!
//! With an [`InstallationSpec`] ([`installation`]) the route is the path of the
//! vehicle reference point (the rear-axle centre on the road) and the IMU sits at a
//! lever arm from it with its axes turned against the vehicle's:
//! [`generate_mounted`] gives the mounted IMU's truth and exact increments.
//!
//! Conventions are the crate's: NED navigation frame, body x forward / y right /
//! z down, `q_nb`/`C_nb` map body → NED, Tate-Bryant `C_nb = Rz(yaw)Ry(pitch)Rx(roll)`,
//! SI units (radians, metres, seconds). Everything is deterministic: the same inputs
//! and seeds give bit-identical outputs.

pub mod camera;
mod dmi;
mod error;
pub mod faults;
pub(crate) mod gnss;
mod imu_errors;
pub mod installation;
pub mod laser;
mod nmea;
mod outages;
mod profile;
pub mod road;
mod route;
pub mod scenario;
mod tapes;
pub mod target;
mod trajectory;

pub use dmi::{DmiSimConfig, DmiSimOutput, simulate_dmi, simulate_dmi_on_wheel};
pub use error::{SegmentProblem, SimError};
pub use gnss::{GnssSimConfig, simulate_gnss};
pub use imu_errors::{
    G0, ImuErrorModel, ImuErrorSpec, ImuErrorTruth, LN200_ACCEL_QUANTUM_MPS, LN200_GYRO_QUANTUM_RAD,
};
pub use installation::{CrewLevers, InstallationSpec, InstallationTruth, Mount};
pub use nmea::{EpochKind, NmeaSimConfig, NmeaSimEpoch, NmeaSimOutput, simulate_nmea};
pub use outages::{
    AcceptanceOutages, LONG_CURVE_MIN_RADIUS_M, MAX_TANGENT_M, TIGHT_RADIUS_M, outage_windows_for,
};
pub use profile::{Kinematics, Profile, SegmentSpan};
pub use route::{MAX_GRADE, MAX_SUPERELEVATION, Route, SHIPPED_ROUTES, Segment, Turn};
pub use tapes::{
    SurveyPoint, TapeGeometry, TapeLayout, TapeMark, TapeSeries, TapeSimConfig, TapeSimOutput,
    TapeTarget, simulate_tapes, simulate_tapes_at,
};
pub use trajectory::{Trajectory, generate, generate_mounted, generate_on_road};

/// For `skip_serializing_if`: a new setting at its zero default is not written, so
/// scenarios that do not use it serialise (and their captures' bytes stay) as before.
pub(crate) fn is_zero(x: &f64) -> bool {
    *x == 0.0
}
