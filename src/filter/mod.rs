//! Error-state (indirect, feedback) Kalman filter around the strapdown mechanization.
//!
//! [`NavFilter`] holds the nominal state (the [`Strapdown`] integrator plus the IMU error
//! estimates) and the [`Covariance`], which is the only place `P` lives. A measurement
//! model in [`measurements`] turns a nominal state and an observation into a linearised
//! [`Measurement`]; [`NavFilter::apply`] runs the update through the covariance owner,
//! feeds the estimate back into the nominal state and resets the error state to zero.

pub mod covariance;
pub mod layout;
pub mod measurements;
pub mod process;
pub mod smoother;

pub use covariance::{Covariance, CovarianceFault, Jacobian, Measurement, UpdateResult};
pub use layout::{Block, Layout};

use crate::attitude::quat_from_rotvec;
use crate::config::FilterParams;
use crate::ins::{ImuSample, NavState, Strapdown};
use layout::StateVector;
use nalgebra::{Matrix3, Vector3};

/// Estimates of the IMU's systematic errors, in the sensor model
/// ω̃ = (1 + s_g)∘ω + b_g, f̃ = (1 + s_a)∘f + b_a (body frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuErrors {
    /// Gyro bias [rad/s].
    pub b_g: Vector3<f64>,
    /// Accelerometer bias [m/s²].
    pub b_a: Vector3<f64>,
    /// Gyro scale-factor error [–].
    pub s_g: Vector3<f64>,
    /// Accelerometer scale-factor error [–].
    pub s_a: Vector3<f64>,
}

impl ImuErrors {
    /// Subtracts the IMU blocks' error estimates (estimated − true) of `dx`: the
    /// filter's feedback and the smoother's both.
    pub fn feed_back(&mut self, layout: &Layout, dx: &StateVector) {
        self.b_g -= dx.fixed_rows::<3>(layout::BG);
        self.b_a -= dx.fixed_rows::<3>(layout::BA);
        if let Some(o) = layout.offset(Block::GyroScale) {
            self.s_g -= dx.fixed_rows::<3>(o);
        }
        if let Some(o) = layout.offset(Block::AccelScale) {
            self.s_a -= dx.fixed_rows::<3>(o);
        }
    }

    /// Removes the estimated errors from a raw body-frame sample.
    pub fn correct(&self, raw: &ImuSample) -> ImuSample {
        let one = Vector3::repeat(1.0);
        ImuSample {
            t: raw.t,
            dt: raw.dt,
            dtheta_b: (raw.dtheta_b - self.b_g * raw.dt).component_div(&(one + self.s_g)),
            dvel_b: (raw.dvel_b - self.b_a * raw.dt).component_div(&(one + self.s_a)),
        }
    }
}

/// 1σ of the navigation solution, from the covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavSigma {
    /// Position, NED [m].
    pub pos_ned: Vector3<f64>,
    /// Velocity, NED [m/s].
    pub vel_ned: Vector3<f64>,
    /// Attitude error about the N, E, D axes [rad] (≈ roll, pitch, yaw when level).
    pub att_ned: Vector3<f64>,
}

/// The nominal pose stored with the stochastic clone (the IMU's position and
/// `q_nb`, body to navigation, at a camera frame epoch), with the velocity and rate
/// there that carry it across the camera time offset. Only `pos` and `q_nb` have
/// error states (`ClonePos`, `CloneAtt`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseClone {
    /// Time of the clone [s].
    pub t: f64,
    pub pos: crate::earth::Geodetic,
    pub q_nb: nalgebra::UnitQuaternion<f64>,
    /// NED velocity [m/s].
    pub v_n: Vector3<f64>,
    /// Corrected angular rate ω_ib^b [rad/s].
    pub w_ib_b: Vector3<f64>,
}

impl PoseClone {
    /// The pose of `nav` with the rate `w_ib_b` (the current epoch of a relative pose).
    pub fn of(nav: &NavState, w_ib_b: &Vector3<f64>) -> Self {
        Self {
            t: nav.t,
            pos: nav.pos,
            q_nb: nav.q_nb,
            v_n: nav.v_n,
            w_ib_b: *w_ib_b,
        }
    }
}

/// The installation as the filter holds it: the configured values, refined online by
/// the installation blocks the layout estimates (and held where it does not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Installation {
    /// IMU body → vehicle frame (`v_v = C_vb · v_b`).
    pub c_vb: Matrix3<f64>,
    /// The GNSS antenna: lever arm and latency.
    pub antenna: measurements::Antenna,
    /// The non-holonomic point from the IMU, body frame [m].
    pub nhc_lever_b: Vector3<f64>,
    /// The DMI wheel from the IMU, body frame [m].
    pub dmi_lever_b: Vector3<f64>,
    /// DMI latency [s].
    pub dmi_latency: f64,
}

impl Installation {
    /// Subtracts the installation blocks' error estimates (estimated − true) of `dx`:
    /// the filter's feedback and the smoother's both. Returns the mounting correction
    /// ψ (vehicle axes) when the layout has it, for the covariance's reset.
    pub fn correct(&mut self, layout: &Layout, dx: &StateVector) -> Option<Vector3<f64>> {
        let get3 = |b: Block| layout.offset(b).map(|o| dx.fixed_rows::<3>(o).into_owned());
        let get1 = |b: Block| layout.offset(b).map(|o| dx[o]);
        let psi = get3(Block::Mount);
        if let Some(psi) = psi {
            self.c_vb = quat_from_rotvec(&psi).to_rotation_matrix().into_inner() * self.c_vb;
        }
        if let Some(v) = get3(Block::NhcLever) {
            self.nhc_lever_b -= v;
        }
        if let Some(v) = get3(Block::GnssLever) {
            self.antenna.lever_b -= v;
        }
        if let Some(v) = get1(Block::GnssLatency) {
            self.antenna.latency -= v;
        }
        if let Some(v) = get3(Block::DmiLever) {
            self.dmi_lever_b -= v;
        }
        if let Some(v) = get1(Block::DmiLatency) {
            self.dmi_latency -= v;
        }
        psi
    }

    /// The configured installation.
    pub fn configured(p: &FilterParams) -> Self {
        Self {
            c_vb: p.c_vb,
            antenna: measurements::Antenna {
                lever_b: p.gnss_lever_b,
                latency: p.gnss_latency,
            },
            nhc_lever_b: p.nhc.as_ref().map_or(Vector3::zeros(), |n| n.lever_b),
            dmi_lever_b: p.dmi.as_ref().map_or(Vector3::zeros(), |d| d.lever_b),
            dmi_latency: p.dmi.as_ref().map_or(0.0, |d| d.latency),
        }
    }
}

/// The installation the filter holds, with the 1σ of each part it estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct InstallationEstimate {
    pub configured: Installation,
    pub estimated: Installation,
    /// The estimated installation blocks with their 1σ and their prior 1σ (mounting:
    /// vehicle axes [rad]; lever arms: body axes [m]; latencies [s], in `x`; DMI scale
    /// [–], in `x`).
    pub sigma: Vec<(Block, Vector3<f64>, Vector3<f64>)>,
    /// DMI scale-factor estimate k̂ [–].
    pub dmi_scale: f64,
}

impl InstallationEstimate {
    /// The blocks it estimates.
    pub fn estimates(&self, b: Block) -> bool {
        self.sigma.iter().any(|(e, _, _)| *e == b)
    }

    /// 1σ and prior 1σ of `b` (zero when not estimated).
    pub fn sigma_of(&self, b: Block) -> (Vector3<f64>, Vector3<f64>) {
        self.sigma
            .iter()
            .find(|(e, _, _)| *e == b)
            .map_or((Vector3::zeros(), Vector3::zeros()), |(_, s, p)| (*s, *p))
    }
}

/// The installation blocks, in report order.
pub const INSTALLATION_BLOCKS: [Block; 7] = [
    Block::Mount,
    Block::NhcLever,
    Block::GnssLever,
    Block::GnssLatency,
    Block::DmiScale,
    Block::DmiLever,
    Block::DmiLatency,
];

/// The INS side of a DMI span: the along-track distance of the wheel point since
/// `t0`, integrated from the nominal velocity and corrected with every feedback, so
/// that its error stays `(t − t0) · δv_x` as [`measurements::dmi_distance`] models it
/// (a velocity correction in the middle of a span would otherwise be counted twice).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmiSpan {
    pub t0: f64,
    /// [m]
    pub distance: f64,
    /// Forward speed of the wheel point when the span opened [m/s].
    pub speed0: f64,
}

/// The filter: nominal state + covariance.
#[derive(Debug)]
pub struct NavFilter {
    ins: Strapdown,
    imu_errors: ImuErrors,
    cov: Covariance,
    params: FilterParams,
    /// DMI scale-factor estimate k̂ (distance = ticks · m_per_tick · (1 + k̂)).
    dmi_scale: f64,
    /// Mounting, lever arms and latencies in use.
    installation: Installation,
    /// Estimate ĝ of the receiver's normalised correlated error (NED; see
    /// [`layout`]); stays zero when the GNSS error is modelled as white.
    gnss_bias: Vector3<f64>,
    /// Nominal pose of the clone states (`None` until the first clone).
    clone: Option<PoseClone>,
    /// The camera–IMU calibration in use (configured, refined by the `Cam*` blocks
    /// when they are estimated); `None`: no camera mount known.
    camera: Option<measurements::CameraExtrinsics>,
    /// The forward pass's log for RTS smoothing (offline replay only).
    log: Option<Box<smoother::SmootherLog>>,
    /// The open DMI span, if any.
    dmi_span: Option<DmiSpan>,
    /// Corrected mean rates of the last interval (for measurement models).
    last_w_ib_b: Vector3<f64>,
    last_f_b: Vector3<f64>,
    /// Cached decay factors for the last `dt`: (dt, gyro bias, accel bias, receiver).
    bias_decay: (f64, f64, f64, f64),
    /// Time integrated since the covariance was last propagated [s].
    pending_dt: f64,
}

/// Shortest interval over which the covariance is propagated [s]: 100 Hz, half the
/// LN-200's rate. The covariance costs three quarters of an INS step and changes on
/// the time scale of the vehicle's motion, not of the IMU's samples.
pub const COVARIANCE_STEP_S: f64 = 0.01;

/// `clone_from` reuses the covariance's matrix (the fusion loop restores snapshots
/// into existing filters without allocating).
// Every field is listed with `.clone()`, Copy or not, so a field added later cannot be
// missed.
#[allow(clippy::clone_on_copy)]
impl Clone for NavFilter {
    fn clone(&self) -> Self {
        Self {
            ins: self.ins.clone(),
            imu_errors: self.imu_errors.clone(),
            cov: self.cov.clone(),
            params: self.params.clone(),
            dmi_scale: self.dmi_scale.clone(),
            installation: self.installation.clone(),
            gnss_bias: self.gnss_bias.clone(),
            clone: self.clone.clone(),
            camera: self.camera.clone(),
            log: self.log.clone(),
            dmi_span: self.dmi_span.clone(),
            last_w_ib_b: self.last_w_ib_b.clone(),
            last_f_b: self.last_f_b.clone(),
            bias_decay: self.bias_decay.clone(),
            pending_dt: self.pending_dt.clone(),
        }
    }

    fn clone_from(&mut self, src: &Self) {
        self.ins = src.ins.clone();
        self.imu_errors = src.imu_errors.clone();
        self.cov.clone_from(&src.cov);
        self.params.clone_from(&src.params);
        self.dmi_scale = src.dmi_scale.clone();
        self.installation = src.installation.clone();
        self.gnss_bias = src.gnss_bias.clone();
        self.clone = src.clone.clone();
        self.camera = src.camera.clone();
        self.log.clone_from(&src.log);
        self.dmi_span = src.dmi_span.clone();
        self.last_w_ib_b = src.last_w_ib_b.clone();
        self.last_f_b = src.last_f_b.clone();
        self.bias_decay = src.bias_decay.clone();
        self.pending_dt = src.pending_dt.clone();
    }
}

impl NavFilter {
    /// Starts from `nav` with the given initial error estimates and covariance.
    pub fn new(
        nav: NavState,
        imu_errors: ImuErrors,
        cov: Covariance,
        params: FilterParams,
    ) -> Self {
        let camera = params.vision.as_ref().and_then(|v| v.camera());
        Self {
            camera,
            ins: Strapdown::new(nav),
            imu_errors,
            cov,
            installation: Installation::configured(&params),
            params,
            dmi_scale: 0.0,
            gnss_bias: Vector3::zeros(),
            clone: None,
            log: None,
            dmi_span: None,
            last_w_ib_b: Vector3::zeros(),
            last_f_b: Vector3::zeros(),
            bias_decay: (f64::NAN, 1.0, 1.0, 1.0),
            pending_dt: 0.0,
        }
    }

    /// Initial 1σ for the IMU error states from the configured sensor model.
    pub fn imu_error_sigmas(params: &FilterParams) -> [Vector3<f64>; 4] {
        [
            Vector3::repeat(params.gyro_bias_sigma),
            Vector3::repeat(params.accel_bias_sigma),
            Vector3::repeat(params.gyro_scale_sigma),
            Vector3::repeat(params.accel_scale_sigma),
        ]
    }

    /// Builds a diagonal covariance, in the layout `params` asks for, from navigation
    /// 1σ and the configured priors of every other block.
    pub fn initial_covariance(
        params: &FilterParams,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        att: &Vector3<f64>,
    ) -> Covariance {
        let layout = Layout::for_params(params);
        let [bg, ba, sg, sa] = Self::imu_error_sigmas(params);
        let mut s = StateVector::zeros();
        let mut set = |b: Block, v: &Vector3<f64>| {
            if let Some(o) = layout.offset(b) {
                for k in 0..b.dim() {
                    s[o + k] = v[k];
                }
            }
        };
        let one = |x: f64| Vector3::repeat(x);
        set(Block::Pos, pos);
        set(Block::Vel, vel);
        set(Block::Att, att);
        set(Block::GyroBias, &bg);
        set(Block::AccelBias, &ba);
        set(Block::GyroScale, &sg);
        set(Block::AccelScale, &sa);
        if let Some(m) = &params.mount_sigma {
            set(Block::Mount, m);
        }
        if let Some(l) = params.nhc.as_ref().and_then(|n| n.lever_sigma) {
            set(Block::NhcLever, &one(l));
        }
        if let Some(l) = params.gnss_lever_sigma {
            set(Block::GnssLever, &one(l));
        }
        if let Some(t) = params.gnss_latency_sigma {
            set(Block::GnssLatency, &one(t));
        }
        if let Some(d) = &params.dmi {
            set(Block::DmiScale, &one(d.scale_sigma));
            if let Some(l) = d.lever_sigma {
                set(Block::DmiLever, &one(l));
            }
            if let Some(t) = d.latency_sigma {
                set(Block::DmiLatency, &one(t));
            }
        }
        if let Some(v) = &params.vision {
            let (s_mount, s_lever, s_dt) = v.extrinsics_sigma;
            set(Block::CamAtt, &one(s_mount));
            set(Block::CamLever, &one(s_lever));
            set(Block::CamDt, &one(s_dt));
        }
        // The receiver's correlated error starts at its stationary prior (unit
        // variance, normalised).
        set(Block::GnssBias, &one(1.0));
        // The clone starts as a copy of the initial position and attitude (re-cloned
        // at the first camera frame).
        set(Block::ClonePos, pos);
        set(Block::CloneAtt, att);
        Covariance::from_sigmas(layout, &s)
    }

    pub fn nav(&self) -> &NavState {
        self.ins.nav()
    }

    pub fn imu_errors(&self) -> &ImuErrors {
        &self.imu_errors
    }

    pub fn covariance(&self) -> &Covariance {
        &self.cov
    }

    /// The blocks this filter estimates.
    pub fn layout(&self) -> &Layout {
        self.cov.layout()
    }

    /// The installation now, with the 1σ of what is estimated and its prior.
    pub fn installation_estimate(&self) -> InstallationEstimate {
        let prior = Self::initial_covariance(
            &self.params,
            &Vector3::repeat(1.0),
            &Vector3::repeat(1.0),
            &Vector3::repeat(1.0),
        );
        InstallationEstimate {
            configured: Installation::configured(&self.params),
            estimated: self.installation,
            sigma: INSTALLATION_BLOCKS
                .into_iter()
                .filter(|b| self.layout().has(*b))
                .map(|b| (b, self.cov.sigma3(b), prior.sigma3(b)))
                .collect(),
            dmi_scale: self.dmi_scale,
        }
    }

    /// Mounting, lever arms and latencies in use (configured, refined where the
    /// layout estimates them).
    pub fn installation(&self) -> &Installation {
        &self.installation
    }

    /// Everything the error state corrects, as it stands.
    pub fn nominal(&self) -> smoother::Nominal {
        smoother::Nominal {
            nav: *self.ins.nav(),
            imu: self.imu_errors,
            dmi_scale: self.dmi_scale,
            installation: self.installation,
            gnss_bias: self.gnss_bias,
            clone: self.clone,
            camera: self.camera,
        }
    }

    /// Starts logging the forward pass for [`smoother::SmootherLog::smooth`] (it
    /// allocates: offline use only).
    pub fn start_smoother_log(&mut self) {
        self.propagate_covariance();
        self.log = Some(Box::new(smoother::SmootherLog::new(
            *self.cov.layout(),
            &self.nominal(),
            self.cov.matrix(),
        )));
    }

    /// The log, if recording.
    pub fn smoother_log(&self) -> Option<&smoother::SmootherLog> {
        self.log.as_deref()
    }

    /// Opens a DMI span at the current time for the wheel point.
    pub fn start_dmi_span(&mut self) {
        self.dmi_span = Some(DmiSpan {
            t0: self.ins.nav().t,
            distance: 0.0,
            speed0: self.dmi_forward_speed(),
        });
    }

    /// Forward (vehicle x) speed of the DMI wheel point now [m/s].
    pub fn dmi_forward_speed(&self) -> f64 {
        let inst = &self.installation;
        measurements::dmi_forward_speed(
            self.ins.nav(),
            &self.last_w_ib_b,
            &inst.c_vb,
            &inst.dmi_lever_b,
        )
    }

    /// Closes the DMI span (a faulty count).
    pub fn end_dmi_span(&mut self) {
        self.dmi_span = None;
    }

    /// The open DMI span.
    pub fn dmi_span(&self) -> Option<&DmiSpan> {
        self.dmi_span.as_ref()
    }

    /// DMI scale-factor estimate k̂ [–].
    pub fn dmi_scale(&self) -> f64 {
        self.dmi_scale
    }

    /// Estimate ĝ of the receiver's normalised correlated error (NED; zero when not
    /// modelled). In metres it is `√c · σ_fix ∘ ĝ` for a fix of 1σ `σ_fix`.
    pub fn gnss_bias(&self) -> &Vector3<f64> {
        &self.gnss_bias
    }

    /// The receiver's correlated-error model for [`measurements::gnss_position`]
    /// (`None`: the GNSS error is white).
    pub fn gnss_error_model(&self) -> Option<measurements::GnssCorrelatedError> {
        self.params
            .gnss_error
            .map(|g| measurements::GnssCorrelatedError {
                fraction: g.correlated_fraction,
                g_hat: self.gnss_bias,
            })
    }

    /// After an alignment whose position came from GNSS fixes of 1σ `fix_sigma`
    /// averaged over `window` seconds (0: one fix): the position error then contains
    /// the receiver's correlated error, which the covariance is told (see
    /// [`Covariance::couple_to_receiver_error`]). For a unit Gauss–Markov g of time
    /// constant τ averaged over T: var(ḡ) = 2(τ/T)²(T/τ − 1 + e^{−T/τ}) and
    /// cov(ḡ, g(T)) = (τ/T)(1 − e^{−T/τ}). Nothing when the error is white.
    pub fn couple_alignment_to_receiver_error(&mut self, fix_sigma: &Vector3<f64>, window: f64) {
        self.propagate_covariance();
        let Some(g) = self.params.gnss_error else {
            return;
        };
        let x = window.max(0.0) / g.correlation_time;
        let (var_mean, cov_end) = if x < 1e-6 {
            (1.0, 1.0)
        } else {
            (
                2.0 * (x - 1.0 + (-x).exp()) / (x * x),
                (1.0 - (-x).exp()) / x,
            )
        };
        let k = fix_sigma.sup(&self.params.gnss_sigma_floor) * g.correlated_fraction.sqrt();
        self.cov.couple_to_receiver_error(&k, var_mean, cov_end);
    }

    /// The cloned pose (the last camera frame epoch), if any.
    pub fn pose_clone(&self) -> Option<&PoseClone> {
        self.clone.as_ref()
    }

    /// The camera–IMU calibration in use (see [`measurements::CameraExtrinsics`]).
    pub fn camera(&self) -> Option<&measurements::CameraExtrinsics> {
        self.camera.as_ref()
    }

    /// True when the camera–IMU calibration is refined online (`CamAtt`… blocks).
    pub fn estimates_camera(&self) -> bool {
        self.camera.is_some() && self.layout().has(Block::CamAtt)
    }

    /// The current epoch as the second frame of a relative pose.
    pub fn current_pose(&self) -> PoseClone {
        PoseClone::of(self.ins.nav(), &self.last_w_ib_b)
    }

    /// Clones the current position and attitude (nominal and covariance) for a
    /// relative-pose measurement that will refer to this epoch.
    pub fn clone_pose(&mut self) {
        self.propagate_covariance();
        self.clone = Some(self.current_pose());
        self.cov.clone_block(Block::Pos, Block::ClonePos);
        self.cov.clone_block(Block::Att, Block::CloneAtt);
        if let Some(log) = self.log.as_mut() {
            log.cloned();
        }
    }

    pub fn params(&self) -> &FilterParams {
        &self.params
    }

    /// Corrected mean angular rate ω_ib^b of the last interval [rad/s].
    pub fn last_rate_b(&self) -> &Vector3<f64> {
        &self.last_w_ib_b
    }

    /// Corrected mean specific force f^b of the last interval [m/s²].
    pub fn last_specific_force_b(&self) -> &Vector3<f64> {
        &self.last_f_b
    }

    /// 1σ of the navigation states from the covariance as last propagated: at most
    /// [`COVARIANCE_STEP_S`] behind the state (σ grows by parts per thousand in that
    /// time), and current after every update.
    pub fn sigma(&self) -> NavSigma {
        NavSigma {
            pos_ned: self.cov.sigma3(Block::Pos),
            vel_ned: self.cov.sigma3(Block::Vel),
            att_ned: self.cov.sigma3(Block::Att),
        }
    }

    /// One IMU interval: correct the raw body-frame sample, integrate, propagate P.
    ///
    /// The covariance follows over intervals of at least [`COVARIANCE_STEP_S`] (every
    /// second sample at 200 Hz) and is brought up to date before anything updates or
    /// clones it; see [`Self::sigma`].
    pub fn propagate(&mut self, raw_b: &ImuSample) {
        let imu = self.imu_errors.correct(raw_b);
        self.ins.step(&imu);
        if raw_b.dt > 0.0 {
            self.last_w_ib_b = imu.rate_b();
            self.last_f_b = imu.specific_force_b();
        }
        self.pending_dt += imu.dt;
        if self.pending_dt >= COVARIANCE_STEP_S - 1e-9 {
            self.propagate_covariance();
        }
        if self.dmi_span.is_some() {
            let ds = self.dmi_forward_speed() * imu.dt;
            if let Some(span) = self.dmi_span.as_mut() {
                span.distance += ds;
            }
        }
        self.decay_imu_errors(imu.dt);
    }

    /// Propagates the covariance over the intervals since it last was, with the error
    /// dynamics at the current state: Φ = I + F·Δt for Δt ≤ 10 ms differs from the
    /// product of the per-sample Φ by O(F²Δt²), below 1e-3 of the cross terms.
    fn propagate_covariance(&mut self) {
        let dt = std::mem::take(&mut self.pending_dt);
        if dt <= 0.0 {
            return;
        }
        let f = process::error_dynamics(
            self.ins.nav(),
            &self.last_w_ib_b,
            &self.last_f_b,
            &self.params,
        );
        self.cov.propagate(&f, dt);
        if let Some(log) = self.log.as_mut() {
            let n = self.cov.layout().n();
            let step = nalgebra::DMatrix::identity(n, n) + f.to_dense(self.cov.layout()) * dt;
            log.propagated(&step);
        }
    }

    /// The Gauss–Markov states revert to zero mean; propagating the nominal estimates the
    /// same way keeps the error state's dynamics exactly −δx/τ. The receiver's
    /// correlated error decays to its prior the same way (during an outage too).
    fn decay_imu_errors(&mut self, dt: f64) {
        if dt != self.bias_decay.0 {
            let p = &self.params;
            self.bias_decay = (
                dt,
                (-dt / p.gyro_bias_tau).exp(),
                (-dt / p.accel_bias_tau).exp(),
                p.gnss_error
                    .map_or(1.0, |g| (-dt / g.correlation_time).exp()),
            );
        }
        let s = (-dt / self.params.scale_tau).exp();
        self.imu_errors.b_g *= self.bias_decay.1;
        self.imu_errors.b_a *= self.bias_decay.2;
        self.imu_errors.s_g *= s;
        self.imu_errors.s_a *= s;
        if self.params.gnss_error.is_some() {
            self.gnss_bias *= self.bias_decay.3;
        }
    }

    /// Runs a measurement update (optionally gated) and feeds the estimate back.
    pub fn apply<const M: usize>(
        &mut self,
        m: &Measurement<M>,
        gate: Option<f64>,
    ) -> Result<UpdateResult, CovarianceFault> {
        self.propagate_covariance();
        if self.log.is_some() {
            let n = self.nominal();
            if let Some(log) = self.log.as_mut() {
                log.before_update(&n, self.cov.matrix());
            }
        }
        let res = self.cov.update(m, gate)?;
        if let Some(dx) = &res.dx {
            self.feed_back(dx);
        }
        if self.log.is_some() {
            let n = self.nominal();
            if let Some(log) = self.log.as_mut() {
                log.after_update(&n, self.cov.matrix());
            }
        }
        Ok(res)
    }

    /// The innovation covariance `H P Hᵀ + R` of `m` (`None` when it is not positive
    /// definite), for callers that estimate measurement noise from innovations.
    pub fn innovation_cov<const M: usize>(
        &mut self,
        m: &Measurement<M>,
    ) -> Option<nalgebra::SMatrix<f64, M, M>> {
        self.propagate_covariance();
        self.cov.innovation(m).map(|(s, _)| s)
    }

    /// NIS of a measurement against the current state, without updating.
    pub fn nis<const M: usize>(&mut self, m: &Measurement<M>) -> Option<f64> {
        self.propagate_covariance();
        self.cov.innovation(m).map(|(_, nis)| nis)
    }

    /// Subtracts the estimated errors (estimated − true) from the nominal state and
    /// resets the error state; the covariance gets the matching reset Jacobian.
    fn feed_back(&mut self, dx: &StateVector) {
        let layout = *self.cov.layout();
        let get3 = |b: Block| -> Option<Vector3<f64>> {
            layout.offset(b).map(|o| dx.fixed_rows::<3>(o).into_owned())
        };
        let get1 = |b: Block| layout.offset(b).map(|o| dx[o]);
        if let Some(span) = self.dmi_span.as_mut() {
            // The span's distance was integrated with the velocity this correction
            // changes: its forward-velocity error over the span so far goes too.
            let nav = self.ins.nav();
            let inst = &self.installation;
            let (_, rows) = measurements::vehicle_velocity_rows(
                nav,
                &self.last_w_ib_b,
                &inst.c_vb,
                &inst.dmi_lever_b,
            );
            let dv_x = rows.forward(1.0, Block::DmiLever).apply(&layout, dx)[0];
            span.distance -= (nav.t - span.t0) * dv_x;
        }
        let mut nav = *self.ins.nav();
        nav.pos = nav.pos.offset_ned(&(-dx.fixed_rows::<3>(layout::POS)));
        nav.v_n -= dx.fixed_rows::<3>(layout::VEL);
        let dphi: Vector3<f64> = dx.fixed_rows::<3>(layout::ATT).into_owned();
        nav.q_nb = quat_from_rotvec(&dphi) * nav.q_nb;
        self.ins.set_nav(nav);
        self.imu_errors.feed_back(&layout, dx);
        if let Some(v) = get1(Block::DmiScale) {
            self.dmi_scale -= v;
        }
        if let Some(v) = get3(Block::GnssBias) {
            self.gnss_bias -= v;
        }
        self.cov.reset_attitude_at(Block::Att, &dphi);
        if let Some(psi) = self.installation.correct(&layout, dx) {
            self.cov.reset_attitude_at(Block::Mount, &psi);
        }
        if let Some(cam) = self.camera.as_mut() {
            if let Some(psi) = get3(Block::CamAtt) {
                cam.c_bc = quat_from_rotvec(&psi).to_rotation_matrix().into_inner() * cam.c_bc;
                self.cov.reset_attitude_at(Block::CamAtt, &psi);
            }
            if let Some(v) = get3(Block::CamLever) {
                cam.lever_b -= v;
            }
            if let Some(v) = get1(Block::CamDt) {
                cam.time_offset -= v;
            }
        }
        if let (Some(c), Some(dr), Some(dphi_c)) = (
            self.clone.as_mut(),
            get3(Block::ClonePos),
            get3(Block::CloneAtt),
        ) {
            c.pos = c.pos.offset_ned(&(-dr));
            c.q_nb = quat_from_rotvec(&dphi_c) * c.q_nb;
            self.cov.reset_attitude_at(Block::CloneAtt, &dphi_c);
        }
    }

    /// Scales the position, velocity and attitude covariance by `factor` (recovery when
    /// fixes keep contradicting the state). The receiver's correlated-error block is
    /// left alone: fixes that contradict the state after an outage say the INS drifted,
    /// and the receiver's error cannot exceed its stationary prior, to which the
    /// block has been decaying meanwhile (its correlations with the navigation states
    /// are scaled with them, so the correlation coefficients are kept).
    pub fn inflate_navigation(&mut self, factor: f64) {
        self.propagate_covariance();
        self.cov.inflate_navigation(factor);
    }

    /// Extra process noise for an interval `dt` whose IMU data carry no information
    /// (interpolated or held samples): white rate and specific-force errors of the given
    /// 1σ [rad/s, m/s²], as if the sensor had that much noise over the interval.
    pub fn add_untrusted_imu_noise(&mut self, dt: f64, rate_sigma: f64, accel_sigma: f64) {
        self.propagate_covariance();
        self.cov.add_variance(Block::Att, (rate_sigma * dt).powi(2));
        self.cov
            .add_variance(Block::Vel, (accel_sigma * dt).powi(2));
    }

    /// Restores a usable covariance after a failed health check.
    pub fn repair_covariance(&mut self) {
        self.propagate_covariance();
        self.cov.repair();
    }

    /// Covariance health check (finite, symmetric, positive definite).
    pub fn check(&self) -> Result<(), CovarianceFault> {
        self.cov.check()
    }
}

#[cfg(test)]
mod tests;
