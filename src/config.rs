//! Configuration: parsed from TOML in engineering units (deg/h, µg, ppm, degrees),
//! validated, converted once to SI for the estimator, and logged in full at start-up.
//!
//! Every field has a default, so an empty file (or none) is a valid LN-200 land-vehicle
//! configuration; `config/georef.toml` is the annotated example.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Standard gravity g₀ [m/s²], for µg and g at the edges.
pub const G0: f64 = 9.806_65;
const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("config {path}: {source}")]
    Parse {
        path: String,
        source: Box<toml::de::Error>,
    },
    #[error("config: {0}")]
    Invalid(String),
}

/// The whole configuration file.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub imu: ImuConfig,
    pub gnss: GnssConfig,
    pub nhc: NhcConfig,
    pub zupt: ZuptConfig,
    pub alignment: AlignmentConfig,
    pub initial_sigma: InitialSigmaConfig,
    /// The camera front end (`georef vo`): tracker, track rule, mask.
    pub vision: crate::vision::VisionConfig,
    /// DMI (wheel odometer) aiding.
    pub dmi: DmiConfig,
    /// Relative-pose (visual odometry) aiding.
    pub vision_aiding: VisionAidingConfig,
    /// How the IMU sits in the vehicle (mounting angles, lever-arm frame).
    pub installation: InstallationConfig,
    /// Running NIS of every aiding stream against its χ² band.
    pub consistency: ConsistencyConfig,
}

/// The IMU's mounting in the vehicle. The vehicle frame `v` has x forward along the
/// wheels' rolling direction, y right, z down; the non-holonomic constraint and the DMI
/// hold in it, at their own points.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct InstallationConfig {
    /// `C_vb` (IMU body → vehicle, `v_v = C_vb · v_b`) as Tate-Bryant roll, pitch, yaw
    /// [deg]: the vehicle axes are the body axes turned by yaw about z, then pitch about
    /// y, then roll about x. The starting value when estimated.
    pub imu_to_vehicle_rpy_deg: [f64; 3],
    /// Prior 1σ of those angles (roll, pitch, yaw) [deg].
    pub imu_to_vehicle_sigma_deg: [f64; 3],
    /// Estimate the mounting angles online (filter states, from NHC, DMI and GNSS
    /// velocity; roll only where turns with lever arms make it observable).
    pub estimate_imu_to_vehicle: bool,
    /// Axes in which the lever arms of `[gnss]`, `[nhc]`, `[dmi]` and
    /// `[vision_aiding]` are given: `imu` (the IMU body axes) or `vehicle` (measured
    /// along the car; turned into IMU axes with `imu_to_vehicle_rpy_deg`). Either way
    /// they are vectors from the IMU's centre.
    pub lever_arm_frame: LeverArmFrame,
}

/// See [`InstallationConfig::lever_arm_frame`].
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum LeverArmFrame {
    #[default]
    Imu,
    Vehicle,
}

impl Default for InstallationConfig {
    fn default() -> Self {
        Self {
            imu_to_vehicle_rpy_deg: [0.0; 3],
            imu_to_vehicle_sigma_deg: [3.0, 3.0, 3.0],
            estimate_imu_to_vehicle: true,
            lever_arm_frame: LeverArmFrame::Imu,
        }
    }
}

/// Consistency monitors: each aiding stream's normalised innovations over a window,
/// against the χ² band they would keep if the stream's model were right.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ConsistencyConfig {
    /// Updates per window (each stream keeps its own).
    pub window: usize,
    /// Two-sided probability of the band (a consistent stream leaves it with 1 − p
    /// per window).
    pub band_probability: f64,
    /// Windows in a row outside the band before the stream is flagged (and back
    /// inside before the flag clears).
    pub persistence: usize,
    /// Scale a flagged stream's noise by its measured innovation excess (at most
    /// `max_deweight`), so it cannot drag the state.
    pub deweight: bool,
    pub max_deweight: f64,
}

impl Default for ConsistencyConfig {
    fn default() -> Self {
        Self {
            window: 50,
            band_probability: 0.999,
            persistence: 2,
            deweight: true,
            max_deweight: 1000.0,
        }
    }
}

/// DMI aiding: distance increments between updates against the INS along-track
/// distance, with a scale-factor state.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DmiConfig {
    pub enabled: bool,
    /// Nominal distance per tick [m] (`--dmi-scale`; a capture's `devices.dmi` gives
    /// `1 / ticks_per_m`). 0: from the capture, else refused.
    pub m_per_tick: f64,
    /// Shortest span of one distance increment [s]: long enough that the tick
    /// quantization is small against the distance, short enough that the error states
    /// are constant across it.
    pub interval_s: f64,
    /// 1σ of the scale factor before any GNSS [ppm].
    pub scale_sigma_ppm: f64,
    /// Distance noise 1σ per metre travelled [m/m] (tyre slip, road texture), added to
    /// the tick quantization.
    pub noise_per_m: f64,
    /// Wheel contact point (where the DMI measures) in the body frame [m].
    pub lever_arm_m: [f64; 3],
    /// Innovation gate probability (χ², 1 dof): a slipping wheel is refused, not
    /// believed.
    pub gate_probability: f64,
    /// Estimate the wheel lever arm online (filter states; the lateral part shows in
    /// turns).
    pub estimate_lever_arm: bool,
    /// Prior 1σ of the lever arm per axis [m] (when estimated).
    pub lever_arm_sigma_m: f64,
    /// A reading stamped `t` counts the ticks up to `t − latency_s` (CAN transport,
    /// the encoder's latch) [s].
    pub latency_s: f64,
    /// Estimate the latency online (a filter state; observable while the speed
    /// changes). On by default: a CAN wheel-speed or DMI reading is always some
    /// milliseconds old, and on the drives measured (seed-sr26, seed-i4 with none,
    /// mount-ln200 with 15 ms) estimating it never cost more than 0.05 m at an
    /// outage's end and gained up to 3.4 m.
    pub estimate_latency: bool,
    /// Prior 1σ of the latency [s] (when estimated).
    pub latency_sigma_s: f64,
}

impl Default for DmiConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            m_per_tick: 0.0,
            interval_s: 0.2,
            scale_sigma_ppm: 5000.0,
            noise_per_m: 5e-4,
            lever_arm_m: [0.0, 0.0, 0.0],
            gate_probability: 0.9999,
            estimate_lever_arm: false,
            lever_arm_sigma_m: 0.2,
            latency_s: 0.0,
            estimate_latency: true,
            latency_sigma_s: 0.02,
        }
    }
}

/// Relative-pose aiding from visual odometry (`rel.csv` rows or the front end): the
/// rotation between two frames on SO(3) and the translation direction on S², against
/// the states cloned at the two frame epochs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct VisionAidingConfig {
    pub enabled: bool,
    /// 1σ per axis of the relative rotation [deg] (rel.csv carries no covariance).
    pub rotation_sigma_deg: f64,
    /// 1σ per axis of the translation direction [deg].
    pub direction_sigma_deg: f64,
    /// Raise the two σ above while the innovations show a noisier camera (robust
    /// spread over the last 64 pairs, `fusion::vision_noise`); the σ above stay the
    /// floor. For relative poses from another visual odometry than ours.
    pub adapt_noise: bool,
    /// Shortest camera travel for a direction update [m]: below it the direction is
    /// dominated by noise, and only the rotation is used.
    pub min_baseline_m: f64,
    /// Innovation gate probability (χ², 5 or 3 dof).
    pub gate_probability: f64,
    /// Camera → body rotation as roll, pitch, yaw [deg] (`None`: from the capture's
    /// camera mount or `--camera-imu`).
    pub mount_rpy_deg: Option<[f64; 3]>,
    /// Camera optical centre in the body frame [m] (with `mount_rpy_deg`).
    pub lever_arm_m: [f64; 3],
    /// `clone`: SO(3) × S² residuals against the states cloned at both frame epochs
    /// (ours). `seed`: Randeniya's Eqs. 6-17 … 6-20, a position residual
    /// `|P_IMU| (U_vis − U_IMU)` and an orientation residual, both applied to the
    /// current state at arrival (for comparison).
    pub formulation: VisionFormulation,
    /// Camera time offset [s]: a frame stamped `t` was exposed at IMU time
    /// `t + time_offset_s` (the initial value when it is estimated).
    pub time_offset_s: f64,
    /// Refine the camera–IMU mounting rotation, lever arm and time offset online as
    /// filter states (from the relative poses; they need turns and speed changes to
    /// be observable).
    pub estimate_extrinsics: bool,
    /// Initial 1σ of the estimated mounting rotation per axis [deg], lever arm per
    /// axis [m] and time offset [s] (with `estimate_extrinsics`).
    pub mount_sigma_deg: f64,
    pub lever_sigma_m: f64,
    pub time_offset_sigma_s: f64,
}

/// See [`VisionAidingConfig::formulation`].
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum VisionFormulation {
    #[default]
    Clone,
    Seed,
}

/// How the relative poses reach the master filter: `Centralised` (ours: every
/// `rel.csv` row straight into the INS filter) or `Decentralised` (the seed's: through
/// the vision-only local filter first, [`crate::vision::local_filter`]).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum VisionArchitecture {
    #[default]
    Centralised,
    Decentralised,
}

impl Default for VisionAidingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rotation_sigma_deg: 0.01,
            direction_sigma_deg: 0.5,
            adapt_noise: true,
            min_baseline_m: 0.5,
            gate_probability: 0.9999,
            mount_rpy_deg: None,
            lever_arm_m: [0.0, 0.0, 0.0],
            formulation: VisionFormulation::Clone,
            time_offset_s: 0.0,
            estimate_extrinsics: false,
            mount_sigma_deg: 0.5,
            lever_sigma_m: 0.05,
            time_offset_sigma_s: 0.02,
        }
    }
}

/// IMU stochastic model (defaults: LN-200 specification values) and mounting.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ImuConfig {
    /// Nominal sample rate [Hz]; used for the first interval and gap detection.
    pub rate_hz: f64,
    /// An IMU gap longer than this [s] (lost frames, a stalled link) is bridged with
    /// inflated covariance but the solution is declared degraded until GNSS has
    /// re-converged ([`crate::fusion::RECOVERY_FIXES`] fixes in a row through the
    /// gate); shorter gaps are bridged silently apart from the log line.
    pub gap_degraded_s: f64,
    /// Gyro turn-on bias 1σ [deg/h] (bias repeatability): the initial uncertainty.
    pub gyro_bias_deg_h: f64,
    /// Gyro in-run bias instability 1σ [deg/h]: a first-order Gauss–Markov process
    /// with `gyro_bias_tau_s` drives the bias state's process noise.
    pub gyro_bias_instability_deg_h: f64,
    /// Gyro bias correlation time [s].
    pub gyro_bias_tau_s: f64,
    /// Angle random walk [deg/√h].
    pub arw_deg_sqrt_h: f64,
    /// Accelerometer turn-on bias 1σ [µg] (repeatability): the initial uncertainty.
    pub accel_bias_ug: f64,
    /// Accelerometer in-run bias instability 1σ [µg] (Gauss–Markov, `accel_bias_tau_s`).
    pub accel_bias_instability_ug: f64,
    /// Accelerometer bias correlation time [s].
    pub accel_bias_tau_s: f64,
    /// Velocity random walk [m/s/√h].
    pub vrw_mps_sqrt_h: f64,
    /// Gyro scale-factor error 1σ [ppm].
    pub gyro_scale_ppm: f64,
    /// Accelerometer scale-factor error 1σ [ppm].
    pub accel_scale_ppm: f64,
    /// Scale-factor correlation time [s].
    pub scale_tau_s: f64,
    /// Estimate the scale-factor states (else they are frozen at zero).
    pub estimate_scale_factors: bool,
    /// Rotation of the sensor axes into the body frame (forward-right-down) as
    /// Tate-Bryant roll, pitch, yaw [deg]: `C_b_sensor`. Identity for LN-200 and KF-GINS
    /// files; EuRoC and others need it.
    pub sensor_to_body_rpy_deg: [f64; 3],
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            rate_hz: 200.0,
            gap_degraded_s: 0.5,
            gyro_bias_deg_h: 1.0,
            gyro_bias_instability_deg_h: 0.35,
            gyro_bias_tau_s: 3600.0,
            arw_deg_sqrt_h: 0.07,
            accel_bias_ug: 300.0,
            accel_bias_instability_ug: 50.0,
            accel_bias_tau_s: 3600.0,
            vrw_mps_sqrt_h: 0.03,
            gyro_scale_ppm: 100.0,
            accel_scale_ppm: 300.0,
            scale_tau_s: 36_000.0,
            estimate_scale_factors: true,
            sensor_to_body_rpy_deg: [0.0; 3],
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GnssConfig {
    /// Antenna phase centre in the body frame (forward, right, down) [m]. Zero by
    /// default (unknown): set it for the installation, e.g. [0, 0, −1.5] for an
    /// antenna 1.5 m above the IMU.
    pub lever_arm_m: [f64; 3],
    /// Lower bound on the position σ the receiver reports (N, E, D) [m].
    pub sigma_floor_m: [f64; 3],
    /// 1σ (N, E, D) given to fixes whose file carries none (KITTI's local GPS) [m];
    /// fixes that report their σ (NMEA GST, KF-GINS files) keep it.
    pub unreported_sigma_m: [f64; 3],
    /// Probability of the χ² innovation gate (a valid fix is rejected with 1 − p).
    pub gate_probability: f64,
    /// Fixes rejected in a row after which the gate opens (the filter is the one
    /// that is wrong): protects against a stale, overconfident state.
    pub max_consecutive_rejections: u32,
    /// Shortest spacing of the fixes used [s]; fixes in between are skipped (counted).
    /// A receiver's errors are correlated over seconds (multipath, atmosphere, its own
    /// filter), so 10 Hz fixes used as independent make the filter overconfident.
    pub update_interval_s: f64,
    /// Share c of the reported position variance σ² that is time-correlated (first-order
    /// Gauss–Markov, estimated as the `GNSS_BIAS` filter states); the rest, (1 − c)σ², is
    /// white. 0 (the default): all white, no receiver states, the filter as before.
    /// Must be in [0, 1).
    pub correlated_fraction: f64,
    /// Correlation time τ of that part [s] (> 0; used only with `correlated_fraction` > 0).
    pub correlation_time_s: f64,
    /// Estimate the antenna lever arm online (filter states; horizontal parts show in
    /// turns, the vertical one hardly at all).
    pub estimate_lever_arm: bool,
    /// Prior 1σ of the lever arm per axis [m] (when estimated).
    pub lever_arm_sigma_m: f64,
    /// A fix time-tagged `t` is the antenna's position at `t − latency_s` (a receiver
    /// whose time tag lags its solution) [s].
    pub latency_s: f64,
    /// Estimate the latency online (a filter state; observable in turns and speed
    /// changes). Off by default, by evidence: a receiver tags its solution with the
    /// epoch it is valid at, and where the true latency is zero the state costs
    /// accuracy and consistency: highway-a (1 Hz, constant speed) 0.29 → 0.59 m
    /// horizontal RMS and NEES 3.0 → 6.2, KITTI-00 +0.02 m (it settles at −37 ms),
    /// seed-sr26 +0.02 m. Where a receiver does lag (mount-ln200: 50 ms) it is what
    /// `calibrate installation` measures (47 ± 4 ms there), and `--installation` then
    /// applies it.
    pub estimate_latency: bool,
    /// Prior 1σ of the latency [s] (when estimated).
    pub latency_sigma_s: f64,
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            lever_arm_m: [0.0, 0.0, 0.0],
            sigma_floor_m: [0.05, 0.05, 0.1],
            unreported_sigma_m: crate::datasets::KITTI00_GPS_SIGMA_NED_M,
            gate_probability: 0.9999,
            max_consecutive_rejections: 5,
            update_interval_s: 0.95,
            correlated_fraction: 0.0,
            correlation_time_s: 60.0,
            estimate_lever_arm: false,
            lever_arm_sigma_m: 0.1,
            latency_s: 0.0,
            estimate_latency: false,
            latency_sigma_s: 0.05,
        }
    }
}

/// Non-holonomic constraint: a land vehicle does not slide sideways or leave the road.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct NhcConfig {
    pub enabled: bool,
    /// Update rate [Hz].
    pub rate_hz: f64,
    /// 1σ of the lateral and vertical body velocity [m/s].
    pub sigma_mps: [f64; 2],
    /// Minimum speed for the constraint [m/s] (at rest ZUPT takes over).
    pub min_speed_mps: f64,
    /// Point where the constraint holds (rear-axle centre on the road) from the IMU
    /// [m], in the axes `installation.lever_arm_frame` names. The constraint holds in
    /// the vehicle frame there.
    pub lever_arm_m: [f64; 3],
    /// Estimate that lever arm online (filter states; the forward part shows in
    /// turns).
    pub estimate_lever_arm: bool,
    /// Prior 1σ of the lever arm per axis [m] (when estimated).
    pub lever_arm_sigma_m: f64,
}

impl Default for NhcConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 10.0,
            sigma_mps: [0.05, 0.05],
            min_speed_mps: 2.0,
            lever_arm_m: [0.0, 0.0, 0.0],
            estimate_lever_arm: false,
            lever_arm_sigma_m: 0.5,
        }
    }
}

/// Zero-velocity updates and the stationarity detector.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ZuptConfig {
    pub enabled: bool,
    /// Update rate while stationary [Hz].
    pub rate_hz: f64,
    /// 1σ of the zero velocity [m/s].
    pub sigma_mps: f64,
    /// Detector window [s].
    pub window_s: f64,
    /// Detector threshold on the standard deviation of specific force [m/s²].
    pub accel_std_mps2: f64,
    /// Detector threshold on the standard deviation of angular rate [deg/s].
    pub gyro_std_deg_s: f64,
    /// Detector threshold on the drift of the mean specific force since the rest
    /// began [m/s²] (catches smooth pull-aways).
    pub accel_mean_change_mps2: f64,
}

impl Default for ZuptConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 10.0,
            sigma_mps: 0.01,
            window_s: 1.0,
            accel_std_mps2: 0.05,
            gyro_std_deg_s: 0.2,
            accel_mean_change_mps2: 0.02,
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum AlignmentMode {
    /// Static alignment if the run starts at rest, in-motion alignment otherwise.
    Auto,
    Static,
    Motion,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct AlignmentConfig {
    pub mode: AlignmentMode,
    /// Averaging time for static coarse alignment [s].
    pub static_time_s: f64,
    /// GNSS speed at which in-motion alignment takes the heading [m/s].
    pub motion_min_speed_mps: f64,
}

impl Default for AlignmentConfig {
    fn default() -> Self {
        Self {
            mode: AlignmentMode::Auto,
            static_time_s: 30.0,
            motion_min_speed_mps: 5.0,
        }
    }
}

/// Initial 1σ when the state comes from a file (`--init-from`) or from a truth
/// record; self-alignment computes its own.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct InitialSigmaConfig {
    pub position_m: [f64; 3],
    pub velocity_mps: [f64; 3],
    /// Roll, pitch, yaw [deg].
    pub attitude_deg: [f64; 3],
}

impl Default for InitialSigmaConfig {
    fn default() -> Self {
        Self {
            position_m: [0.1, 0.1, 0.2],
            velocity_mps: [0.02, 0.02, 0.02],
            attitude_deg: [0.005, 0.005, 0.02],
        }
    }
}

/// The estimator's parameters in SI, derived from [`Config`] by [`Config::params`].
#[derive(Debug, Clone, PartialEq)]
pub struct FilterParams {
    pub imu_dt: f64,
    /// IMU gaps longer than this declare the solution degraded [s].
    pub imu_gap_degraded: f64,
    /// Initial gyro bias 1σ (turn-on and in-run combined) [rad/s].
    pub gyro_bias_sigma: f64,
    /// Gyro bias instability 1σ (process noise) [rad/s].
    pub gyro_bias_instability: f64,
    pub gyro_bias_tau: f64,
    /// Angle random walk [rad/√s].
    pub arw: f64,
    /// Initial accelerometer bias 1σ (turn-on and in-run combined) [m/s²].
    pub accel_bias_sigma: f64,
    /// Accelerometer bias instability 1σ (process noise) [m/s²].
    pub accel_bias_instability: f64,
    pub accel_bias_tau: f64,
    /// Velocity random walk [m/s/√s].
    pub vrw: f64,
    /// Estimate the six scale-factor states (else they are not in the state).
    pub estimate_scale_factors: bool,
    pub gyro_scale_sigma: f64,
    pub accel_scale_sigma: f64,
    pub scale_tau: f64,
    pub c_b_sensor: nalgebra::Matrix3<f64>,
    /// IMU body → vehicle frame, `v_v = C_vb · v_b` (the configured value; the starting
    /// point when the mounting is estimated).
    pub c_vb: nalgebra::Matrix3<f64>,
    /// Prior 1σ of the mounting angles about the vehicle's x, y, z axes [rad] when they
    /// are estimated (`None`: held at `c_vb`).
    pub mount_sigma: Option<nalgebra::Vector3<f64>>,
    /// GNSS antenna in the body frame [m].
    pub gnss_lever_b: nalgebra::Vector3<f64>,
    /// Prior 1σ per axis of the antenna lever arm when it is estimated [m].
    pub gnss_lever_sigma: Option<f64>,
    /// A fix tagged `t` is the antenna position at `t − gnss_latency` [s].
    pub gnss_latency: f64,
    /// Prior 1σ of that latency when it is estimated [s].
    pub gnss_latency_sigma: Option<f64>,
    pub gnss_sigma_floor: nalgebra::Vector3<f64>,
    /// 1σ (N, E, D) for fixes whose source reports none [m].
    pub gnss_unreported_sigma: nalgebra::Vector3<f64>,
    pub gnss_gate_probability: f64,
    pub gnss_max_rejections: u32,
    /// Shortest spacing of the GNSS fixes used [s].
    pub gnss_update_interval: f64,
    /// The receiver's time-correlated error model; `None`: the error is white.
    pub gnss_error: Option<GnssErrorParams>,
    pub nhc: Option<NhcParams>,
    pub zupt: Option<ZuptParams>,
    pub dmi: Option<DmiParams>,
    pub vision: Option<VisionAidingParams>,
    pub zupt_detector: DetectorParams,
    pub alignment: AlignmentConfig,
    pub consistency: ConsistencyParams,
    pub init_sigma_pos: nalgebra::Vector3<f64>,
    pub init_sigma_vel: nalgebra::Vector3<f64>,
    pub init_sigma_att: nalgebra::Vector3<f64>,
}

/// The time-correlated part of the GNSS position error (the `GNSS_BIAS` states): per
/// NED axis `b = √c · σ_fix · g`, `ġ = −g/τ + w`, `g` of unit stationary variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssErrorParams {
    /// c, in (0, 1).
    pub correlated_fraction: f64,
    /// τ [s].
    pub correlation_time: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NhcParams {
    pub interval_s: f64,
    pub sigma: nalgebra::Vector2<f64>,
    pub min_speed: f64,
    /// The constrained point from the IMU, body frame [m].
    pub lever_b: nalgebra::Vector3<f64>,
    /// Prior 1σ per axis of that lever arm when it is estimated [m].
    pub lever_sigma: Option<f64>,
}

/// The consistency monitors (see [`ConsistencyConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsistencyParams {
    pub window: usize,
    pub band_probability: f64,
    pub persistence: usize,
    /// Largest noise scale applied to a flagged stream (`None`: flag only).
    pub max_deweight: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DmiParams {
    /// Distance per tick [m]; 0 until known (from a capture or `--dmi-scale`).
    pub m_per_tick: f64,
    pub interval_s: f64,
    pub scale_sigma: f64,
    pub noise_per_m: f64,
    /// The wheel from the IMU, body frame [m].
    pub lever_b: nalgebra::Vector3<f64>,
    pub gate_probability: f64,
    /// Prior 1σ per axis of the wheel lever arm when it is estimated [m].
    pub lever_sigma: Option<f64>,
    /// A reading stamped `t` counts the ticks up to `t − latency` [s].
    pub latency: f64,
    /// Prior 1σ of the latency when it is estimated [s].
    pub latency_sigma: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct VisionAidingParams {
    pub rotation_sigma: f64,
    pub direction_sigma: f64,
    /// Raise the σ while the innovations show a noisier camera (clone formulation).
    pub adapt_noise: bool,
    pub min_baseline: f64,
    pub gate_probability: f64,
    /// Camera → body rotation (maps camera x right, y down, z forward into body
    /// x forward, y right, z down); `None` until known.
    pub c_bc: Option<nalgebra::Matrix3<f64>>,
    /// Camera optical centre in the body frame [m].
    pub lever_b: nalgebra::Vector3<f64>,
    pub formulation: VisionFormulation,
    /// Camera time offset [s] (see [`VisionAidingConfig::time_offset_s`]).
    pub time_offset: f64,
    /// Refine the camera–IMU calibration online (the `CAM_*` filter states).
    pub estimate_extrinsics: bool,
    /// Initial 1σ of the camera–IMU states per axis [rad, m, s] (when estimated).
    pub extrinsics_sigma: (f64, f64, f64),
}

impl VisionAidingParams {
    /// The configured camera–IMU calibration (`None` until the mounting is known).
    pub fn camera(&self) -> Option<crate::filter::measurements::CameraExtrinsics> {
        self.c_bc
            .map(|c_bc| crate::filter::measurements::CameraExtrinsics {
                c_bc,
                lever_b: self.lever_b,
                time_offset: self.time_offset,
            })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ZuptParams {
    pub interval_s: f64,
    pub sigma: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DetectorParams {
    pub window_s: f64,
    pub accel_std: f64,
    pub gyro_std: f64,
    pub accel_mean_change: f64,
}

/// One command-line override of a configuration value, `section.key=value`
/// (`georef replay --set gnss.correlated_fraction=0.5`). The value is TOML (`0.5`,
/// `true`, `[0.0, 0.0, -1.5]`, `"seed"`); a bare word that is not TOML is taken as a
/// string, so `--set vision_aiding.formulation=seed` works unquoted.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigOverride {
    /// The dotted key, split: `["gnss", "correlated_fraction"]`.
    pub key: Vec<String>,
    pub value: toml::Value,
}

impl std::str::FromStr for ConfigOverride {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (key, value) = s
            .split_once('=')
            .ok_or_else(|| format!("`{s}`: expected section.key=value"))?;
        let key: Vec<String> = key.trim().split('.').map(|k| k.trim().to_owned()).collect();
        if key.iter().any(String::is_empty) {
            return Err(format!("`{s}`: empty part in the key"));
        }
        let value = value.trim();
        // A TOML value is parsed as the right-hand side of a one-key document.
        let value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(mut t) => t
                .remove("v")
                .unwrap_or(toml::Value::String(value.to_owned())),
            Err(_) => toml::Value::String(value.to_owned()),
        };
        Ok(Self { key, value })
    }
}

impl Config {
    /// This configuration with `overrides` applied in order, validated as a file
    /// would be: an unknown key or a bad value is an error naming it.
    pub fn with_overrides(&self, overrides: &[ConfigOverride]) -> Result<Self, ConfigError> {
        if overrides.is_empty() {
            return Ok(self.clone());
        }
        let invalid = |e: &dyn std::fmt::Display| ConfigError::Invalid(e.to_string());
        let mut table = toml::Table::try_from(self).map_err(|e| invalid(&e))?;
        for o in overrides {
            let name = o.key.join(".");
            let (last, sections) = o.key.split_last().ok_or_else(|| invalid(&"empty key"))?;
            let mut t = &mut table;
            for k in sections {
                t = t
                    .entry(k.clone())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                    .as_table_mut()
                    .ok_or_else(|| invalid(&format!("--set {name}: `{k}` is not a section")))?;
            }
            t.insert(last.clone(), o.value.clone());
        }
        let text = toml::to_string(&table).map_err(|e| invalid(&e))?;
        Self::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse { source, .. } => ConfigError::Parse {
                path: "--set".into(),
                source,
            },
            other => other,
        })
    }

    /// This configuration with every value of the TOML file at `path` in force over
    /// it: a partial configuration such as `georef calibrate installation` writes
    /// (`--installation FILE`). Validated as a whole, errors naming the file.
    pub fn with_file(&self, path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: name.clone(),
            source,
        })?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: name.clone(),
            source: Box::new(e),
        })?;
        let mut overrides = Vec::new();
        for (section, value) in table {
            match value {
                toml::Value::Table(t) => {
                    for (key, value) in t {
                        overrides.push(ConfigOverride {
                            key: vec![section.clone(), key],
                            value,
                        });
                    }
                }
                value => overrides.push(ConfigOverride {
                    key: vec![section],
                    value,
                }),
            }
        }
        self.with_overrides(&overrides).map_err(|e| match e {
            ConfigError::Parse { source, .. } => ConfigError::Parse { path: name, source },
            ConfigError::Invalid(m) => ConfigError::Invalid(format!("{name}: {m}")),
            other => other,
        })
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse { source, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                source,
            },
            other => other,
        })
    }

    /// Parses the navigation settings; the daemon's own sections of the same file
    /// (see `daemon::config::DAEMON_SECTIONS`) are left to the daemon.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let parse = |e| ConfigError::Parse {
            path: "<text>".into(),
            source: Box::new(e),
        };
        let table: toml::Table = toml::from_str(text).map_err(parse)?;
        let daemon = crate::daemon::config::DAEMON_SECTIONS
            .iter()
            .any(|s| table.contains_key(*s));
        // Without daemon sections, parse the text itself: its errors carry the line.
        let cfg: Config = if daemon {
            let mut table = table;
            for s in crate::daemon::config::DAEMON_SECTIONS {
                table.remove(*s);
            }
            table.try_into().map_err(parse)?
        } else {
            toml::from_str(text).map_err(parse)?
        };
        cfg.params()?;
        Ok(cfg)
    }

    /// Checks every value and converts to SI.
    pub fn params(&self) -> Result<FilterParams, ConfigError> {
        self.vision.validate()?;
        let i = &self.imu;
        positive("imu.rate_hz", i.rate_hz)?;
        positive("imu.gap_degraded_s", i.gap_degraded_s)?;
        for (name, v) in [
            ("imu.gyro_bias_deg_h", i.gyro_bias_deg_h),
            ("imu.arw_deg_sqrt_h", i.arw_deg_sqrt_h),
            ("imu.accel_bias_ug", i.accel_bias_ug),
            (
                "imu.gyro_bias_instability_deg_h",
                i.gyro_bias_instability_deg_h,
            ),
            ("imu.accel_bias_instability_ug", i.accel_bias_instability_ug),
            ("imu.vrw_mps_sqrt_h", i.vrw_mps_sqrt_h),
            ("imu.gyro_scale_ppm", i.gyro_scale_ppm),
            ("imu.accel_scale_ppm", i.accel_scale_ppm),
        ] {
            non_negative(name, v)?;
        }
        positive("imu.gyro_bias_tau_s", i.gyro_bias_tau_s)?;
        positive("imu.accel_bias_tau_s", i.accel_bias_tau_s)?;
        positive("imu.scale_tau_s", i.scale_tau_s)?;
        for v in i
            .sensor_to_body_rpy_deg
            .iter()
            .chain(&self.gnss.lever_arm_m)
        {
            finite("imu.sensor_to_body_rpy_deg / gnss.lever_arm_m", *v)?;
        }
        for v in self.gnss.sigma_floor_m {
            non_negative("gnss.sigma_floor_m", v)?;
        }
        for v in self.gnss.unreported_sigma_m {
            positive("gnss.unreported_sigma_m", v)?;
        }
        non_negative("gnss.update_interval_s", self.gnss.update_interval_s)?;
        let c = self.gnss.correlated_fraction;
        if !(c.is_finite() && (0.0..1.0).contains(&c)) {
            return Err(ConfigError::Invalid(format!(
                "gnss.correlated_fraction must be in [0, 1), got {c}"
            )));
        }
        positive("gnss.correlation_time_s", self.gnss.correlation_time_s)?;
        let p = self.gnss.gate_probability;
        if !(p > 0.5 && p < 1.0) {
            return Err(ConfigError::Invalid(format!(
                "gnss.gate_probability must be in (0.5, 1), got {p}"
            )));
        }
        let n = &self.nhc;
        positive("nhc.rate_hz", n.rate_hz)?;
        positive("nhc.sigma_mps", n.sigma_mps[0])?;
        positive("nhc.sigma_mps", n.sigma_mps[1])?;
        non_negative("nhc.min_speed_mps", n.min_speed_mps)?;
        let z = &self.zupt;
        positive("zupt.rate_hz", z.rate_hz)?;
        positive("zupt.sigma_mps", z.sigma_mps)?;
        positive("zupt.window_s", z.window_s)?;
        positive("zupt.accel_std_mps2", z.accel_std_mps2)?;
        positive("zupt.gyro_std_deg_s", z.gyro_std_deg_s)?;
        positive("zupt.accel_mean_change_mps2", z.accel_mean_change_mps2)?;
        positive("alignment.static_time_s", self.alignment.static_time_s)?;
        positive(
            "alignment.motion_min_speed_mps",
            self.alignment.motion_min_speed_mps,
        )?;
        let s = &self.initial_sigma;
        for v in s
            .position_m
            .iter()
            .chain(&s.velocity_mps)
            .chain(&s.attitude_deg)
        {
            positive("initial_sigma", *v)?;
        }
        let d = &self.dmi;
        non_negative("dmi.m_per_tick", d.m_per_tick)?;
        positive("dmi.interval_s", d.interval_s)?;
        positive("dmi.scale_sigma_ppm", d.scale_sigma_ppm)?;
        non_negative("dmi.noise_per_m", d.noise_per_m)?;
        let va = &self.vision_aiding;
        positive("vision_aiding.rotation_sigma_deg", va.rotation_sigma_deg)?;
        positive("vision_aiding.direction_sigma_deg", va.direction_sigma_deg)?;
        non_negative("vision_aiding.min_baseline_m", va.min_baseline_m)?;
        finite("vision_aiding.time_offset_s", va.time_offset_s)?;
        positive("vision_aiding.mount_sigma_deg", va.mount_sigma_deg)?;
        positive("vision_aiding.lever_sigma_m", va.lever_sigma_m)?;
        positive("vision_aiding.time_offset_sigma_s", va.time_offset_sigma_s)?;
        for (name, p) in [
            ("dmi.gate_probability", d.gate_probability),
            ("vision_aiding.gate_probability", va.gate_probability),
        ] {
            if !(p > 0.5 && p < 1.0) {
                return Err(ConfigError::Invalid(format!(
                    "{name} must be in (0.5, 1), got {p}"
                )));
            }
        }
        for v in d
            .lever_arm_m
            .iter()
            .chain(&va.lever_arm_m)
            .chain(va.mount_rpy_deg.iter().flatten())
        {
            finite("dmi / vision_aiding lever arms and mount", *v)?;
        }
        let inst = &self.installation;
        for v in inst.imu_to_vehicle_rpy_deg {
            finite("installation.imu_to_vehicle_rpy_deg", v)?;
        }
        if inst.imu_to_vehicle_rpy_deg.iter().any(|a| a.abs() > 90.0) {
            return Err(ConfigError::Invalid(format!(
                "installation.imu_to_vehicle_rpy_deg must be within ±90° (a small mounting \
                 misalignment; turn the axes themselves with imu.sensor_to_body_rpy_deg), got {:?}",
                inst.imu_to_vehicle_rpy_deg
            )));
        }
        for v in inst.imu_to_vehicle_sigma_deg {
            positive("installation.imu_to_vehicle_sigma_deg", v)?;
        }
        for (name, v) in [
            ("gnss.lever_arm_sigma_m", self.gnss.lever_arm_sigma_m),
            ("gnss.latency_sigma_s", self.gnss.latency_sigma_s),
            ("nhc.lever_arm_sigma_m", n.lever_arm_sigma_m),
            ("dmi.lever_arm_sigma_m", d.lever_arm_sigma_m),
            ("dmi.latency_sigma_s", d.latency_sigma_s),
        ] {
            positive(name, v)?;
        }
        finite("gnss.latency_s", self.gnss.latency_s)?;
        finite("dmi.latency_s", d.latency_s)?;
        for (name, v) in [
            ("gnss.latency_s", self.gnss.latency_s),
            ("dmi.latency_s", d.latency_s),
        ] {
            if v.abs() > 1.0 {
                return Err(ConfigError::Invalid(format!(
                    "{name} must be within ±1 s (a sensor's latency, not a clock offset), got {v}"
                )));
            }
        }
        let cons = &self.consistency;
        if !(5..=crate::fusion::monitor::MAX_WINDOW).contains(&cons.window) {
            return Err(ConfigError::Invalid(format!(
                "consistency.window must be 5 to {} updates, got {}",
                crate::fusion::monitor::MAX_WINDOW,
                cons.window
            )));
        }
        let bp = cons.band_probability;
        if !(bp > 0.5 && bp < 1.0) {
            return Err(ConfigError::Invalid(format!(
                "consistency.band_probability must be in (0.5, 1), got {bp}"
            )));
        }
        if cons.persistence == 0 {
            return Err(ConfigError::Invalid(
                "consistency.persistence must be at least 1 window".into(),
            ));
        }
        if !(cons.max_deweight.is_finite() && cons.max_deweight >= 1.0) {
            return Err(ConfigError::Invalid(format!(
                "consistency.max_deweight must be ≥ 1, got {}",
                cons.max_deweight
            )));
        }
        let v3 = |a: [f64; 3]| nalgebra::Vector3::new(a[0], a[1], a[2]);
        let mrpy = inst.imu_to_vehicle_rpy_deg;
        let c_vb = crate::attitude::Euler::from_degrees(mrpy[0], mrpy[1], mrpy[2]).to_dcm();
        // Lever arms measured along the car are turned into IMU axes once, here.
        let lever = |a: [f64; 3]| match inst.lever_arm_frame {
            LeverArmFrame::Imu => v3(a),
            LeverArmFrame::Vehicle => c_vb.transpose() * v3(a),
        };
        let rpy = i.sensor_to_body_rpy_deg;
        Ok(FilterParams {
            imu_dt: 1.0 / i.rate_hz,
            imu_gap_degraded: i.gap_degraded_s,
            gyro_bias_sigma: i.gyro_bias_deg_h.hypot(i.gyro_bias_instability_deg_h) * DEG_PER_H,
            gyro_bias_instability: i.gyro_bias_instability_deg_h * DEG_PER_H,
            gyro_bias_tau: i.gyro_bias_tau_s,
            arw: i.arw_deg_sqrt_h.to_radians() / 60.0,
            accel_bias_sigma: i.accel_bias_ug.hypot(i.accel_bias_instability_ug) * 1e-6 * G0,
            accel_bias_instability: i.accel_bias_instability_ug * 1e-6 * G0,
            accel_bias_tau: i.accel_bias_tau_s,
            vrw: i.vrw_mps_sqrt_h / 60.0,
            estimate_scale_factors: i.estimate_scale_factors,
            // A zero datasheet figure keeps a variance far below any effect (1e-3 ppm)
            // so the covariance stays positive definite.
            gyro_scale_sigma: i.gyro_scale_ppm.max(1e-3) * 1e-6,
            accel_scale_sigma: i.accel_scale_ppm.max(1e-3) * 1e-6,
            scale_tau: i.scale_tau_s,
            c_b_sensor: crate::attitude::Euler::from_degrees(rpy[0], rpy[1], rpy[2]).to_dcm(),
            c_vb,
            mount_sigma: inst
                .estimate_imu_to_vehicle
                .then(|| v3(inst.imu_to_vehicle_sigma_deg).map(f64::to_radians)),
            gnss_lever_b: lever(self.gnss.lever_arm_m),
            gnss_lever_sigma: self
                .gnss
                .estimate_lever_arm
                .then_some(self.gnss.lever_arm_sigma_m),
            gnss_latency: self.gnss.latency_s,
            gnss_latency_sigma: self
                .gnss
                .estimate_latency
                .then_some(self.gnss.latency_sigma_s),
            gnss_sigma_floor: v3(self.gnss.sigma_floor_m),
            gnss_unreported_sigma: v3(self.gnss.unreported_sigma_m),
            gnss_gate_probability: p,
            gnss_max_rejections: self.gnss.max_consecutive_rejections,
            gnss_update_interval: self.gnss.update_interval_s,
            gnss_error: (c > 0.0).then_some(GnssErrorParams {
                correlated_fraction: c,
                correlation_time: self.gnss.correlation_time_s,
            }),
            nhc: n.enabled.then(|| NhcParams {
                interval_s: 1.0 / n.rate_hz,
                sigma: nalgebra::Vector2::new(n.sigma_mps[0], n.sigma_mps[1]),
                min_speed: n.min_speed_mps,
                lever_b: lever(n.lever_arm_m),
                lever_sigma: n.estimate_lever_arm.then_some(n.lever_arm_sigma_m),
            }),
            zupt: z.enabled.then(|| ZuptParams {
                interval_s: 1.0 / z.rate_hz,
                sigma: z.sigma_mps,
            }),
            dmi: d.enabled.then(|| DmiParams {
                m_per_tick: d.m_per_tick,
                interval_s: d.interval_s,
                scale_sigma: d.scale_sigma_ppm * 1e-6,
                noise_per_m: d.noise_per_m,
                lever_b: lever(d.lever_arm_m),
                gate_probability: d.gate_probability,
                lever_sigma: d.estimate_lever_arm.then_some(d.lever_arm_sigma_m),
                latency: d.latency_s,
                latency_sigma: d.estimate_latency.then_some(d.latency_sigma_s),
            }),
            vision: va.enabled.then(|| VisionAidingParams {
                rotation_sigma: va.rotation_sigma_deg.to_radians(),
                direction_sigma: va.direction_sigma_deg.to_radians(),
                adapt_noise: va.adapt_noise,
                min_baseline: va.min_baseline_m,
                gate_probability: va.gate_probability,
                c_bc: va.mount_rpy_deg.map(|r| {
                    crate::sim::camera::CameraMount::from_table8(
                        r[0].to_radians(),
                        r[1].to_radians(),
                        r[2].to_radians(),
                        lever(va.lever_arm_m),
                    )
                    .c_bc
                }),
                lever_b: lever(va.lever_arm_m),
                formulation: va.formulation,
                time_offset: va.time_offset_s,
                estimate_extrinsics: va.estimate_extrinsics,
                extrinsics_sigma: (
                    va.mount_sigma_deg.to_radians(),
                    va.lever_sigma_m,
                    va.time_offset_sigma_s,
                ),
            }),
            zupt_detector: DetectorParams {
                window_s: z.window_s,
                accel_std: z.accel_std_mps2,
                gyro_std: z.gyro_std_deg_s.to_radians(),
                accel_mean_change: z.accel_mean_change_mps2,
            },
            alignment: self.alignment.clone(),
            consistency: ConsistencyParams {
                window: cons.window,
                band_probability: cons.band_probability,
                persistence: cons.persistence,
                max_deweight: cons.deweight.then_some(cons.max_deweight),
            },
            init_sigma_pos: v3(s.position_m),
            init_sigma_vel: v3(s.velocity_mps),
            init_sigma_att: v3(s.attitude_deg).map(f64::to_radians),
        })
    }

    /// Logs every value in force, in the units of the file.
    pub fn log(&self) {
        log_values(self);
    }
}

/// Logs every value of a serialisable configuration, one `section.key = value` line
/// each (the navigation settings and the daemon's sections alike).
pub fn log_values(cfg: &impl serde::Serialize) {
    let text = toml::to_string(cfg).unwrap_or_else(|e| format!("<unprintable: {e}>"));
    let mut section = String::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        if let Some(name) = line.strip_prefix('[') {
            section = name.trim_end_matches(']').to_string();
        } else {
            tracing::info!(target: "georef::config", "{section}.{line}");
        }
    }
}

fn finite(name: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!(
            "{name} must be finite, got {v}"
        )))
    }
}

fn positive(name: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!(
            "{name} must be a positive number, got {v}"
        )))
    }
}

fn non_negative(name: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!("{name} must be ≥ 0, got {v}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_ln200_default() {
        let cfg = Config::from_toml("").expect("defaults are valid");
        assert_eq!(cfg, Config::default());
        let p = cfg.params().expect("valid");
        // Turn-on and in-run parts combine in the initial uncertainty.
        assert!((p.gyro_bias_sigma - 1f64.hypot(0.35).to_radians() / 3600.0).abs() < 1e-15);
        assert!((p.gyro_bias_instability - 0.35f64.to_radians() / 3600.0).abs() < 1e-15);
        assert!((p.accel_bias_sigma - 300f64.hypot(50.0) * 1e-6 * G0).abs() < 1e-15);
        assert!((p.arw - 0.07f64.to_radians() / 60.0).abs() < 1e-15);
    }

    #[test]
    fn bad_values_are_named() {
        let e = Config::from_toml("[imu]\nrate_hz = -200\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("imu.rate_hz"), "{e}");
        let e = Config::from_toml("[gnss]\ngate_probability = 1.5\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("gate_probability"), "{e}");
        for bad in [
            "correlated_fraction = 1.0",
            "correlated_fraction = -0.1",
            "correlated_fraction = nan",
            "correlation_time_s = 0.0",
        ] {
            let e = Config::from_toml(&format!("[gnss]\n{bad}\n"))
                .and_then(|c| c.params().map(|_| c))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(bad.split(' ').next().unwrap_or("")),
                "{bad}: {e}"
            );
        }
        let p = Config::from_toml("[gnss]\ncorrelated_fraction = 0.5\ncorrelation_time_s = 30\n")
            .and_then(|c| c.params())
            .expect("valid");
        assert_eq!(
            p.gnss_error,
            Some(GnssErrorParams {
                correlated_fraction: 0.5,
                correlation_time: 30.0
            })
        );
        assert_eq!(Config::default().params().expect("valid").gnss_error, None);
        let e = Config::from_toml("[imu]\ngap_degraded_s = 0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("imu.gap_degraded_s"), "{e}");
        let e = Config::from_toml("[imu]\nrate = 200\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field"), "{e}");
    }

    #[test]
    fn overrides_change_only_their_keys_and_are_validated() {
        let base = Config::from_toml("[gnss]\nlever_arm_m = [0.0, 0.0, -1.5]\n").unwrap();
        let o = |s: &str| s.parse::<ConfigOverride>().unwrap();
        let cfg = base
            .with_overrides(&[
                o("gnss.correlated_fraction=0.5"),
                o("vision_aiding.formulation = seed"),
                o("nhc.sigma_mps=[0.1, 0.2]"),
                o("vision_aiding.mount_rpy_deg=[1.9, -0.6, 4.7]"),
            ])
            .unwrap();
        assert_eq!(cfg.gnss.correlated_fraction, 0.5);
        assert_eq!(cfg.gnss.lever_arm_m, [0.0, 0.0, -1.5], "the rest is kept");
        assert_eq!(cfg.vision_aiding.formulation, VisionFormulation::Seed);
        assert_eq!(cfg.nhc.sigma_mps, [0.1, 0.2]);
        assert_eq!(cfg.vision_aiding.mount_rpy_deg, Some([1.9, -0.6, 4.7]));
        let mut expect = base.clone();
        expect.gnss.correlated_fraction = 0.5;
        expect.vision_aiding.formulation = VisionFormulation::Seed;
        expect.nhc.sigma_mps = [0.1, 0.2];
        expect.vision_aiding.mount_rpy_deg = Some([1.9, -0.6, 4.7]);
        assert_eq!(cfg, expect);
        assert_eq!(base.with_overrides(&[]).unwrap(), base);
        for (bad, says) in [
            ("gnss.correlated_fraction=1.5", "gnss.correlated_fraction"),
            ("gnss.corelated_fraction=0.5", "unknown field"),
            ("gnss.lever_arm_m.x=1", "not a section"),
            ("imu.rate_hz=fast", "invalid type"),
        ] {
            let e = base.with_overrides(&[o(bad)]).unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
        for bad in ["gnss.correlated_fraction", "=1", "gnss..x=1"] {
            assert!(bad.parse::<ConfigOverride>().is_err(), "{bad}");
        }
    }

    /// Lever arms measured along the car are turned into IMU axes with the mounting;
    /// the installation's values are checked.
    #[test]
    fn installation_turns_vehicle_lever_arms_into_imu_axes() {
        let text = "[installation]\nimu_to_vehicle_rpy_deg = [0.0, 3.0, 1.0]\n\
                    lever_arm_frame = \"vehicle\"\n[gnss]\nlever_arm_m = [0.0, 0.0, -1.5]\n";
        let p = Config::from_toml(text)
            .and_then(|c| c.params())
            .expect("valid");
        let c_vb = crate::attitude::Euler::from_degrees(0.0, 3.0, 1.0).to_dcm();
        // The antenna straight above the IMU in the car's axes …
        let v = c_vb * p.gnss_lever_b;
        assert!(
            (v - nalgebra::Vector3::new(0.0, 0.0, -1.5)).norm() < 1e-12,
            "{v}"
        );
        // … has a part along the IMU's x axis, which points nose up: 1.5 m · sin 3°.
        assert!((p.gnss_lever_b.x - 1.5 * 3f64.to_radians().sin()).abs() < 1e-3);
        assert!((p.c_vb - c_vb).norm() < 1e-15);
        let sigma = p.mount_sigma.expect("estimated by default");
        assert!((sigma - nalgebra::Vector3::repeat(3f64.to_radians())).norm() < 1e-15);
        let held = Config::from_toml("[installation]\nestimate_imu_to_vehicle = false\n")
            .and_then(|c| c.params())
            .expect("valid");
        assert_eq!(held.mount_sigma, None);
        for (bad, says) in [
            (
                "[installation]\nimu_to_vehicle_rpy_deg = [0.0, 95.0, 0.0]",
                "within ±90°",
            ),
            (
                "[installation]\nimu_to_vehicle_sigma_deg = [0.0, 1.0, 1.0]",
                "imu_to_vehicle_sigma_deg",
            ),
            ("[gnss]\nlatency_s = 2.5", "gnss.latency_s"),
            ("[dmi]\nlatency_sigma_s = -1.0", "dmi.latency_sigma_s"),
            ("[consistency]\nwindow = 2", "consistency.window"),
            ("[consistency]\nwindow = 500", "consistency.window"),
            (
                "[consistency]\nmax_deweight = 0.5",
                "consistency.max_deweight",
            ),
        ] {
            let e = Config::from_toml(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn shipped_example_parses() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/georef.toml");
        Config::load(Path::new(path)).expect("config/georef.toml is valid");
    }
}
