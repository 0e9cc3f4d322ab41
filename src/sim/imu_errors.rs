//! IMU error model: constant bias, first-order Gauss–Markov bias instability, white
//! angle/velocity random walk, scale factor and optional output quantization.
//!
//! Measurement model per sample k covering (t_k − dt, t_k], per body axis i
//! (all vectors resolved in the IMU body frame):
//!
//! ```text
//! Δθ̃_i = (1 + s_g,i)·Δθ_i + b_g,i(k)·dt + N_g·√dt·w_i        w_i ~ N(0, 1)
//! Δṽ_i = (1 + s_a,i)·Δv_i + b_a,i(k)·dt + N_a·√dt·w'_i
//! b(k) = b_const + b_GM(k),  b_GM(k+1) = e^{−dt/τ}·b_GM(k) + σ_GM·√(1 − e^{−2dt/τ})·w''
//! ```
//!
//! with b_const ~ N(0, σ_b²) and s ~ N(0, σ_s²) drawn once per axis per seed and
//! b_GM(0) drawn from its stationary distribution N(0, σ_GM²). `b(k)` is the bias
//! *at the start* of sample k, held over the sample. With `quantize` the outputs are
//! rounded to whole counts and the sub-count residual is carried into the next
//! sample (so quantization adds no bias, only a bounded error).
//!
//! Randomness: `ChaCha8Rng::seed_from_u64(seed)` with a separate ChaCha stream for
//! each of gyro constants, gyro Gauss–Markov, gyro white noise, and the same three for
//! the accelerometers, so changing one part of the model (e.g. the accelerometer
//! noise level) leaves every other part's draws unchanged.

use crate::ins::ImuSample;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Standard gravity g0 [m/s²], the unit behind µg and ppm-of-g specifications.
pub const G0: f64 = 9.806_65;

const DEG: f64 = std::f64::consts::PI / 180.0;

/// An IMU error specification in datasheet units (the form for config files).
/// Every σ is a 1σ value per axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuErrorSpec {
    /// Gyro constant (turn-on) bias σ [°/h].
    pub gyro_bias_deg_per_h: f64,
    /// Gyro Gauss–Markov bias instability σ [°/h].
    pub gyro_bias_instability_deg_per_h: f64,
    /// Gyro Gauss–Markov correlation time [s].
    pub gyro_bias_tau_s: f64,
    /// Gyro angle random walk [°/√h].
    pub gyro_arw_deg_per_sqrt_h: f64,
    /// Gyro scale-factor error σ [ppm].
    pub gyro_scale_factor_ppm: f64,
    /// Accelerometer constant bias σ [µg], g0 = 9.80665 m/s².
    pub accel_bias_ug: f64,
    /// Accelerometer Gauss–Markov bias instability σ [µg].
    pub accel_bias_instability_ug: f64,
    /// Accelerometer Gauss–Markov correlation time [s].
    pub accel_bias_tau_s: f64,
    /// Accelerometer velocity random walk [m/s/√h].
    pub accel_vrw_mps_per_sqrt_h: f64,
    /// Accelerometer scale-factor error σ [ppm].
    pub accel_scale_factor_ppm: f64,
    /// Quantize outputs to LN-200 counts (2⁻¹⁹ rad, 2⁻¹⁴ m/s).
    #[serde(default)]
    pub quantize: bool,
}

impl ImuErrorSpec {
    /// Northrop Grumman LN-200-class figures: gyro bias 1 °/h, bias instability
    /// 0.3 °/h (τ 3600 s), ARW 0.07 °/√h, scale factor 100 ppm; accelerometer bias
    /// 300 µg, bias instability 50 µg (τ 3600 s), VRW 0.03 m/s/√h, scale factor 300 ppm;
    /// no quantization.
    pub fn ln200() -> Self {
        Self {
            gyro_bias_deg_per_h: 1.0,
            gyro_bias_instability_deg_per_h: 0.3,
            gyro_bias_tau_s: 3600.0,
            gyro_arw_deg_per_sqrt_h: 0.07,
            gyro_scale_factor_ppm: 100.0,
            accel_bias_ug: 300.0,
            accel_bias_instability_ug: 50.0,
            accel_bias_tau_s: 3600.0,
            accel_vrw_mps_per_sqrt_h: 0.03,
            accel_scale_factor_ppm: 300.0,
            quantize: false,
        }
    }

    /// An automotive / industrial MEMS IMU, datasheet-class figures (the class of
    /// Bosch SMI230, ST ASM330LHH, Murata SCHA63T, Analog Devices ADIS16465-1 at its
    /// cheaper end; 1σ per axis): gyro turn-on bias (bias repeatability) 0.2 °/s
    /// (720 °/h), in-run bias instability 5 °/h (Gauss–Markov, τ 500 s), ARW
    /// 0.3 °/√h, scale factor 0.2 % (2000 ppm); accelerometer turn-on bias 3 mg
    /// (3000 µg), instability 40 µg (τ 500 s), VRW 0.06 m/s/√h, scale factor 0.15 %
    /// (1500 ppm); no quantisation (16-bit rate samples integrated by the host are
    /// finer than the noise). Runs at about 100 Hz (`SimOptions::imu_rate_hz`).
    pub fn mems() -> Self {
        Self {
            gyro_bias_deg_per_h: 720.0,
            gyro_bias_instability_deg_per_h: 5.0,
            gyro_bias_tau_s: 500.0,
            gyro_arw_deg_per_sqrt_h: 0.3,
            gyro_scale_factor_ppm: 2000.0,
            accel_bias_ug: 3000.0,
            accel_bias_instability_ug: 40.0,
            accel_bias_tau_s: 500.0,
            accel_vrw_mps_per_sqrt_h: 0.06,
            accel_scale_factor_ppm: 1500.0,
            quantize: false,
        }
    }

    /// A named profile: `ln200` or `mems`.
    pub fn profile(name: &str) -> Option<Self> {
        match name {
            "ln200" => Some(Self::ln200()),
            "mems" => Some(Self::mems()),
            _ => None,
        }
    }

    /// The navigation config's `[imu]` section with these datasheet figures at
    /// `rate_hz` (the estimator's model of the unit, not tuned).
    pub fn to_imu_config(&self, rate_hz: f64) -> crate::config::ImuConfig {
        crate::config::ImuConfig {
            rate_hz,
            gyro_bias_deg_h: self.gyro_bias_deg_per_h,
            gyro_bias_instability_deg_h: self.gyro_bias_instability_deg_per_h,
            gyro_bias_tau_s: self.gyro_bias_tau_s,
            arw_deg_sqrt_h: self.gyro_arw_deg_per_sqrt_h,
            accel_bias_ug: self.accel_bias_ug,
            accel_bias_instability_ug: self.accel_bias_instability_ug,
            accel_bias_tau_s: self.accel_bias_tau_s,
            vrw_mps_sqrt_h: self.accel_vrw_mps_per_sqrt_h,
            gyro_scale_ppm: self.gyro_scale_factor_ppm,
            accel_scale_ppm: self.accel_scale_factor_ppm,
            ..crate::config::ImuConfig::default()
        }
    }

    /// Converts to the SI model.
    pub fn to_model(&self) -> ImuErrorModel {
        ImuErrorModel {
            gyro_bias_sigma_radps: self.gyro_bias_deg_per_h * DEG / 3600.0,
            gyro_gm_sigma_radps: self.gyro_bias_instability_deg_per_h * DEG / 3600.0,
            gyro_gm_tau_s: self.gyro_bias_tau_s,
            gyro_arw_rad_per_sqrt_s: self.gyro_arw_deg_per_sqrt_h * DEG / 60.0,
            gyro_scale_sigma: self.gyro_scale_factor_ppm * 1e-6,
            accel_bias_sigma_mps2: self.accel_bias_ug * 1e-6 * G0,
            accel_gm_sigma_mps2: self.accel_bias_instability_ug * 1e-6 * G0,
            accel_gm_tau_s: self.accel_bias_tau_s,
            accel_vrw_mps_per_sqrt_s: self.accel_vrw_mps_per_sqrt_h / 60.0,
            accel_scale_sigma: self.accel_scale_factor_ppm * 1e-6,
            quantize: self.quantize,
            gyro_quantum_rad: LN200_GYRO_QUANTUM_RAD,
            accel_quantum_mps: LN200_ACCEL_QUANTUM_MPS,
        }
    }
}

/// LN-200 angle count, 2⁻¹⁹ rad.
pub const LN200_GYRO_QUANTUM_RAD: f64 = 1.0 / 524_288.0;
/// LN-200 velocity count, 2⁻¹⁴ m/s.
pub const LN200_ACCEL_QUANTUM_MPS: f64 = 1.0 / 16_384.0;

/// IMU error model in SI units (see the module docs for the equations). Build it
/// from datasheet units with [`ImuErrorSpec::to_model`] or use [`ImuErrorModel::ln200`]
/// / [`ImuErrorModel::perfect`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuErrorModel {
    /// Gyro constant bias σ [rad/s].
    pub gyro_bias_sigma_radps: f64,
    /// Gyro Gauss–Markov bias σ [rad/s] (stationary standard deviation).
    pub gyro_gm_sigma_radps: f64,
    /// Gyro Gauss–Markov correlation time τ [s] (> 0).
    pub gyro_gm_tau_s: f64,
    /// Gyro angle random walk N_g [rad/√s]: angle noise σ = N_g·√dt per sample.
    pub gyro_arw_rad_per_sqrt_s: f64,
    /// Gyro scale-factor σ [dimensionless, 1e-6 = 1 ppm].
    pub gyro_scale_sigma: f64,
    /// Accelerometer constant bias σ [m/s²].
    pub accel_bias_sigma_mps2: f64,
    /// Accelerometer Gauss–Markov bias σ [m/s²].
    pub accel_gm_sigma_mps2: f64,
    /// Accelerometer Gauss–Markov correlation time τ [s] (> 0).
    pub accel_gm_tau_s: f64,
    /// Velocity random walk N_a [m/s/√s]: velocity noise σ = N_a·√dt per sample.
    pub accel_vrw_mps_per_sqrt_s: f64,
    /// Accelerometer scale-factor σ [dimensionless].
    pub accel_scale_sigma: f64,
    /// Round outputs to whole counts, carrying the residual forward.
    #[serde(default)]
    pub quantize: bool,
    /// Angle count [rad] used with `quantize`.
    #[serde(default = "default_gyro_quantum")]
    pub gyro_quantum_rad: f64,
    /// Velocity count [m/s] used with `quantize`.
    #[serde(default = "default_accel_quantum")]
    pub accel_quantum_mps: f64,
}

fn default_gyro_quantum() -> f64 {
    LN200_GYRO_QUANTUM_RAD
}
fn default_accel_quantum() -> f64 {
    LN200_ACCEL_QUANTUM_MPS
}

impl Default for ImuErrorModel {
    /// The LN-200 figures.
    fn default() -> Self {
        Self::ln200()
    }
}

/// The errors actually drawn by [`ImuErrorModel::corrupt`], for checking estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuErrorTruth {
    /// Constant gyro bias per body axis [rad/s].
    pub gyro_bias_const_b: Vector3<f64>,
    /// Gyro scale-factor error per axis [dimensionless].
    pub gyro_scale: Vector3<f64>,
    /// Constant accelerometer bias per body axis [m/s²].
    pub accel_bias_const_b: Vector3<f64>,
    /// Accelerometer scale-factor error per axis [dimensionless].
    pub accel_scale: Vector3<f64>,
    /// End time of each sample [s] (`perfect[k].t`).
    pub t: Vec<f64>,
    /// Total gyro bias (constant + Gauss–Markov) held over sample k [rad/s], body.
    pub gyro_bias_b: Vec<Vector3<f64>>,
    /// Total accelerometer bias held over sample k [m/s²], body.
    pub accel_bias_b: Vec<Vector3<f64>>,
}

impl ImuErrorTruth {
    /// Index of the sample whose interval (t_k − dt, t_k] contains `t`.
    fn index_at(&self, t: f64) -> Option<usize> {
        let k = self.t.partition_point(|&tk| tk < t);
        (k < self.t.len()).then_some(k)
    }

    /// Total gyro bias [rad/s] (body) in effect at time `t`, if inside the record.
    pub fn gyro_bias_at(&self, t: f64) -> Option<Vector3<f64>> {
        self.index_at(t).map(|k| self.gyro_bias_b[k])
    }

    /// Total accelerometer bias [m/s²] (body) in effect at time `t`.
    pub fn accel_bias_at(&self, t: f64) -> Option<Vector3<f64>> {
        self.index_at(t).map(|k| self.accel_bias_b[k])
    }
}

/// ChaCha stream numbers of the independent random parts.
mod stream {
    pub const GYRO_CONST: u64 = 1;
    pub const GYRO_GM: u64 = 2;
    pub const GYRO_WHITE: u64 = 3;
    pub const ACCEL_CONST: u64 = 4;
    pub const ACCEL_GM: u64 = 5;
    pub const ACCEL_WHITE: u64 = 6;
}

fn rng_for(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// One sensor triad's error process (gyro or accelerometer).
struct Triad {
    bias_const: Vector3<f64>,
    scale: Vector3<f64>,
    gm: Vector3<f64>,
    gm_sigma: f64,
    gm_tau: f64,
    white: f64,
    gm_rng: ChaCha8Rng,
    white_rng: ChaCha8Rng,
    quantum: Option<f64>,
    residual: Vector3<f64>,
}

impl Triad {
    #[allow(clippy::too_many_arguments)]
    fn new(
        seed: u64,
        streams: (u64, u64, u64),
        bias_sigma: f64,
        scale_sigma: f64,
        gm_sigma: f64,
        gm_tau: f64,
        white: f64,
        quantum: Option<f64>,
    ) -> Self {
        let mut c = rng_for(seed, streams.0);
        let bias_const = normal3(&mut c) * bias_sigma;
        let scale = normal3(&mut c) * scale_sigma;
        let mut gm_rng = rng_for(seed, streams.1);
        let gm = normal3(&mut gm_rng) * gm_sigma;
        Self {
            bias_const,
            scale,
            gm,
            gm_sigma,
            gm_tau,
            white,
            gm_rng,
            white_rng: rng_for(seed, streams.2),
            quantum,
            residual: Vector3::zeros(),
        }
    }

    /// Corrupts one increment over `dt`; returns (measured increment, bias used).
    fn apply(&mut self, x: &Vector3<f64>, dt: f64) -> (Vector3<f64>, Vector3<f64>) {
        let bias = self.bias_const + self.gm;
        let noise = normal3(&mut self.white_rng) * (self.white * dt.sqrt());
        let mut y = x + self.scale.component_mul(x) + bias * dt + noise;
        if let Some(q) = self.quantum {
            let total = y + self.residual;
            let counts = total.map(|v| (v / q).round() * q);
            self.residual = total - counts;
            y = counts;
        }
        // Advance the Gauss–Markov state to the next sample start.
        let w = normal3(&mut self.gm_rng);
        if self.gm_sigma > 0.0 && self.gm_tau > 0.0 {
            let phi = (-dt / self.gm_tau).exp();
            self.gm = self.gm * phi + w * (self.gm_sigma * (1.0 - phi * phi).sqrt());
        }
        (y, bias)
    }
}

impl ImuErrorModel {
    /// LN-200 defaults ([`ImuErrorSpec::ln200`]).
    pub fn ln200() -> Self {
        ImuErrorSpec::ln200().to_model()
    }

    /// No errors at all (and no quantization): `corrupt` returns its input.
    pub fn perfect() -> Self {
        Self {
            gyro_bias_sigma_radps: 0.0,
            gyro_gm_sigma_radps: 0.0,
            gyro_gm_tau_s: 3600.0,
            gyro_arw_rad_per_sqrt_s: 0.0,
            gyro_scale_sigma: 0.0,
            accel_bias_sigma_mps2: 0.0,
            accel_gm_sigma_mps2: 0.0,
            accel_gm_tau_s: 3600.0,
            accel_vrw_mps_per_sqrt_s: 0.0,
            accel_scale_sigma: 0.0,
            quantize: false,
            gyro_quantum_rad: LN200_GYRO_QUANTUM_RAD,
            accel_quantum_mps: LN200_ACCEL_QUANTUM_MPS,
        }
    }

    /// Applies the error model to perfect increments (e.g. `Trajectory::imu`).
    /// Deterministic in `seed`. Times and interval lengths are passed through.
    pub fn corrupt(&self, perfect: &[ImuSample], seed: u64) -> (Vec<ImuSample>, ImuErrorTruth) {
        let quantum = |q: f64| (self.quantize && q > 0.0).then_some(q);
        let mut gyro = Triad::new(
            seed,
            (stream::GYRO_CONST, stream::GYRO_GM, stream::GYRO_WHITE),
            self.gyro_bias_sigma_radps,
            self.gyro_scale_sigma,
            self.gyro_gm_sigma_radps,
            self.gyro_gm_tau_s,
            self.gyro_arw_rad_per_sqrt_s,
            quantum(self.gyro_quantum_rad),
        );
        let mut accel = Triad::new(
            seed,
            (stream::ACCEL_CONST, stream::ACCEL_GM, stream::ACCEL_WHITE),
            self.accel_bias_sigma_mps2,
            self.accel_scale_sigma,
            self.accel_gm_sigma_mps2,
            self.accel_gm_tau_s,
            self.accel_vrw_mps_per_sqrt_s,
            quantum(self.accel_quantum_mps),
        );
        let mut out = Vec::with_capacity(perfect.len());
        let mut truth = ImuErrorTruth {
            gyro_bias_const_b: gyro.bias_const,
            gyro_scale: gyro.scale,
            accel_bias_const_b: accel.bias_const,
            accel_scale: accel.scale,
            t: Vec::with_capacity(perfect.len()),
            gyro_bias_b: Vec::with_capacity(perfect.len()),
            accel_bias_b: Vec::with_capacity(perfect.len()),
        };
        for s in perfect {
            let (dtheta_b, bg) = gyro.apply(&s.dtheta_b, s.dt);
            let (dvel_b, ba) = accel.apply(&s.dvel_b, s.dt);
            out.push(ImuSample {
                t: s.t,
                dt: s.dt,
                dtheta_b,
                dvel_b,
            });
            truth.t.push(s.t);
            truth.gyro_bias_b.push(bg);
            truth.accel_bias_b.push(ba);
        }
        (out, truth)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// `n` stationary-looking samples with fixed increments at `rate` Hz.
    fn samples(n: usize, rate: f64, dtheta: Vector3<f64>, dvel: Vector3<f64>) -> Vec<ImuSample> {
        let dt = 1.0 / rate;
        (0..n)
            .map(|k| ImuSample {
                t: 1000.0 + (k + 1) as f64 * dt,
                dt,
                dtheta_b: dtheta,
                dvel_b: dvel,
            })
            .collect()
    }

    fn typical() -> Vec<ImuSample> {
        samples(
            2000,
            200.0,
            Vector3::new(1e-6, -2e-6, 3.6e-4),
            Vector3::new(0.01, -0.02, -0.049),
        )
    }

    #[test]
    fn ln200_units() {
        let m = ImuErrorModel::ln200();
        assert!((m.gyro_bias_sigma_radps - 4.848_136_811e-6).abs() < 1e-14);
        assert!((m.gyro_arw_rad_per_sqrt_s - 0.07 * DEG / 60.0).abs() < 1e-18);
        assert!((m.accel_bias_sigma_mps2 - 300e-6 * 9.806_65).abs() < 1e-15);
        assert!((m.accel_vrw_mps_per_sqrt_s - 0.0005).abs() < 1e-15);
        assert!((m.gyro_scale_sigma - 1e-4).abs() < 1e-18);
        assert_eq!(m.gyro_quantum_rad, 2f64.powi(-19));
        assert_eq!(m.accel_quantum_mps, 2f64.powi(-14));
        // Round trips through TOML in both unit systems.
        let spec = ImuErrorSpec::ln200();
        let back: ImuErrorSpec = toml::from_str(&toml::to_string(&spec).unwrap()).unwrap();
        assert_eq!(back, spec);
        let back: ImuErrorModel = toml::from_str(&toml::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn perfect_model_is_identity() {
        let input = typical();
        let (out, truth) = ImuErrorModel::perfect().corrupt(&input, 7);
        assert_eq!(out, input);
        assert!(truth.gyro_bias_b.iter().all(|b| *b == Vector3::zeros()));
        assert_eq!(truth.t.len(), input.len());
    }

    #[test]
    fn deterministic_and_seed_dependent() {
        let input = typical();
        let m = ImuErrorModel::ln200();
        let (a, ta) = m.corrupt(&input, 42);
        let (b, tb) = m.corrupt(&input, 42);
        assert_eq!(a, b);
        assert_eq!(ta, tb);
        let (c, tc) = m.corrupt(&input, 43);
        assert_ne!(ta.gyro_bias_const_b, tc.gyro_bias_const_b);
        assert!(
            a.iter()
                .zip(&c)
                .all(|(x, y)| x.dtheta_b != y.dtheta_b && x.dvel_b != y.dvel_b)
        );
    }

    #[test]
    fn gyro_and_accel_streams_are_independent() {
        let input = typical();
        let m = ImuErrorModel::ln200();
        let mut m2 = m.clone();
        m2.accel_vrw_mps_per_sqrt_s *= 3.0;
        m2.accel_bias_sigma_mps2 = 0.0;
        m2.accel_gm_sigma_mps2 *= 2.0;
        let (a, ta) = m.corrupt(&input, 5);
        let (b, tb) = m2.corrupt(&input, 5);
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| x.dtheta_b == y.dtheta_b && x.dvel_b != y.dvel_b)
        );
        assert_eq!(ta.gyro_bias_b, tb.gyro_bias_b);
        // And the other way round; switching the gyro noise off keeps its biases.
        let mut m3 = m.clone();
        m3.gyro_arw_rad_per_sqrt_s = 0.0;
        let (c, tc) = m3.corrupt(&input, 5);
        assert!(a.iter().zip(&c).all(|(x, y)| x.dvel_b == y.dvel_b));
        assert_eq!(ta.gyro_bias_b, tc.gyro_bias_b);
        assert_eq!(ta.gyro_scale, tc.gyro_scale);
    }

    /// Sample standard deviation of each component over a sequence.
    fn std3(v: &[Vector3<f64>]) -> Vector3<f64> {
        let n = v.len() as f64;
        let mean = v.iter().sum::<Vector3<f64>>() / n;
        (v.iter()
            .map(|x| (x - mean).component_mul(&(x - mean)))
            .sum::<Vector3<f64>>()
            / (n - 1.0))
            .map(f64::sqrt)
    }

    #[test]
    fn random_walk_statistics_match_configuration() {
        let rate = 200.0;
        let dt = 1.0 / rate;
        let input = samples(
            100_000,
            rate,
            Vector3::new(0.0, 0.0, 3.6e-7),
            Vector3::new(0.0, 0.0, -0.049),
        );
        let m = ImuErrorModel::ln200();
        let (out, truth) = m.corrupt(&input, 11);
        let (mut eg, mut ea) = (Vec::new(), Vec::new());
        for ((y, x), (bg, ba)) in out
            .iter()
            .zip(&input)
            .zip(truth.gyro_bias_b.iter().zip(&truth.accel_bias_b))
        {
            eg.push(
                y.dtheta_b - x.dtheta_b - truth.gyro_scale.component_mul(&x.dtheta_b) - bg * dt,
            );
            ea.push(y.dvel_b - x.dvel_b - truth.accel_scale.component_mul(&x.dvel_b) - ba * dt);
        }
        let arw = std3(&eg) / dt.sqrt();
        let vrw = std3(&ea) / dt.sqrt();
        for i in 0..3 {
            let rg = arw[i] / m.gyro_arw_rad_per_sqrt_s;
            let ra = vrw[i] / m.accel_vrw_mps_per_sqrt_s;
            assert!((rg - 1.0).abs() < 0.05, "ARW axis {i}: ratio {rg}");
            assert!((ra - 1.0).abs() < 0.05, "VRW axis {i}: ratio {ra}");
        }
        // In datasheet units: 0.07 °/√h and 0.03 m/s/√h.
        assert!((arw.mean() / DEG * 60.0 - 0.07).abs() < 0.0035);
        assert!((vrw.mean() * 60.0 - 0.03).abs() < 0.0015);
    }

    #[test]
    fn gauss_markov_statistics() {
        // Short correlation time so that a modest record holds thousands of τ.
        let mut m = ImuErrorModel::perfect();
        m.gyro_gm_sigma_radps = 2e-5;
        m.gyro_gm_tau_s = 1.0;
        m.accel_gm_sigma_mps2 = 5e-4;
        m.accel_gm_tau_s = 1.0;
        let dt = 0.1;
        let input = samples(50_000, 1.0 / dt, Vector3::zeros(), Vector3::zeros());
        let (out, truth) = m.corrupt(&input, 3);
        let sg = std3(&truth.gyro_bias_b);
        let sa = std3(&truth.accel_bias_b);
        for i in 0..3 {
            assert!(
                (sg[i] / 2e-5 - 1.0).abs() < 0.05,
                "gyro GM σ axis {i}: {}",
                sg[i]
            );
            assert!(
                (sa[i] / 5e-4 - 1.0).abs() < 0.05,
                "accel GM σ axis {i}: {}",
                sa[i]
            );
        }
        // Lag-1 autocorrelation e^{−dt/τ}.
        let b = &truth.gyro_bias_b;
        let num: f64 = b.windows(2).map(|w| w[0].x * w[1].x).sum();
        let den: f64 = b.iter().map(|x| x.x * x.x).sum();
        assert!((num / den - (-dt).exp()).abs() < 0.01, "rho {}", num / den);
        // With no white noise the output is exactly the bias times dt.
        assert!((out[100].dtheta_b - truth.gyro_bias_b[100] * dt).norm() < 1e-20);
        assert_eq!(
            truth.gyro_bias_at(input[100].t),
            Some(truth.gyro_bias_b[100])
        );
        assert_eq!(
            truth.gyro_bias_at(input[100].t - 0.05),
            Some(truth.gyro_bias_b[100])
        );
        assert_eq!(
            truth.accel_bias_at(input[0].t - 0.01),
            Some(truth.accel_bias_b[0])
        );
        assert_eq!(truth.gyro_bias_at(input[49_999].t + 0.01), None);
    }

    #[test]
    fn constant_errors_are_drawn_with_configured_sigma() {
        let m = ImuErrorModel::ln200();
        let one = samples(1, 200.0, Vector3::zeros(), Vector3::zeros());
        let (mut bg, mut ba, mut sg, mut sa) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for seed in 0..2000 {
            let (_, t) = m.corrupt(&one, seed);
            bg.push(t.gyro_bias_const_b);
            ba.push(t.accel_bias_const_b);
            sg.push(t.gyro_scale);
            sa.push(t.accel_scale);
        }
        let checks = [
            (std3(&bg), m.gyro_bias_sigma_radps),
            (std3(&ba), m.accel_bias_sigma_mps2),
            (std3(&sg), m.gyro_scale_sigma),
            (std3(&sa), m.accel_scale_sigma),
        ];
        for (s, sigma) in checks {
            for i in 0..3 {
                assert!((s[i] / sigma - 1.0).abs() < 0.05, "{s:?} vs {sigma}");
            }
        }
    }

    #[test]
    fn scale_factor_scales_the_increments() {
        let mut m = ImuErrorModel::perfect();
        m.gyro_scale_sigma = ImuErrorModel::ln200().gyro_scale_sigma;
        m.accel_scale_sigma = ImuErrorModel::ln200().accel_scale_sigma;
        let x = Vector3::new(0.01, -0.02, 0.03);
        let v = Vector3::new(0.5, -0.25, -0.05);
        let input = samples(10, 200.0, x, v);
        let (out, t) = m.corrupt(&input, 9);
        assert!(t.gyro_scale.iter().all(|s| s.abs() > 0.0 && s.abs() < 6e-4));
        for y in &out {
            let expect_g = x.component_mul(&(Vector3::repeat(1.0) + t.gyro_scale));
            let expect_a = v.component_mul(&(Vector3::repeat(1.0) + t.accel_scale));
            assert!((y.dtheta_b - expect_g).norm() < 1e-17);
            assert!((y.dvel_b - expect_a).norm() < 1e-15);
            // The effect is visible: relative change equals the drawn scale factor.
            assert!(((y.dtheta_b.x - x.x) / x.x - t.gyro_scale.x).abs() < 1e-12);
        }
    }

    /// Allan deviation of the rate (or specific force) at cluster time `tau` from a
    /// record of increments over `dt`, one axis.
    fn allan_dev(x: &[f64], dt: f64, tau: f64) -> f64 {
        let m = (tau / dt).round() as usize;
        let means: Vec<f64> = x
            .chunks_exact(m)
            .map(|c| c.iter().sum::<f64>() / (m as f64 * dt))
            .collect();
        let d: Vec<f64> = means.windows(2).map(|w| w[1] - w[0]).collect();
        (0.5 * d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt()
    }

    /// The MEMS profile's noise as an Allan analysis of a stationary record shows it:
    /// at τ = 1 s the deviation is the white noise's, ARW/√τ and VRW/√τ (the turn-on
    /// bias cancels in the differences, the 5 °/h Gauss–Markov instability adds
    /// < 0.1 %); the turn-on biases and scale factors are drawn with their datasheet σ.
    #[test]
    fn mems_profile_noise_levels() {
        let spec = ImuErrorSpec::mems();
        let m = spec.to_model();
        let rate = 100.0;
        let dt = 1.0 / rate;
        let input = samples(
            200_000,
            rate,
            Vector3::zeros(),
            Vector3::new(0.0, 0.0, -G0 * dt),
        );
        let (out, truth) = m.corrupt(&input, 17);
        for axis in 0..3 {
            let g: Vec<f64> = out.iter().map(|s| s.dtheta_b[axis]).collect();
            let a: Vec<f64> = out
                .iter()
                .zip(&input)
                .map(|(s, x)| s.dvel_b[axis] - (1.0 + truth.accel_scale[axis]) * x.dvel_b[axis])
                .collect();
            let arw = allan_dev(&g, dt, 1.0) / DEG * 60.0; // °/√h
            let vrw = allan_dev(&a, dt, 1.0) * 60.0; // m/s/√h
            eprintln!("MEMS axis {axis}: ARW {arw:.3} °/√h, VRW {vrw:.4} m/s/√h");
            // 2000 clusters: the estimate's own spread is ~1.6 %.
            assert!((arw / 0.3 - 1.0).abs() < 0.06, "ARW {arw}");
            assert!((vrw / 0.06 - 1.0).abs() < 0.06, "VRW {vrw}");
        }
        // Turn-on bias and scale factor σ over seeds.
        let one = samples(1, rate, Vector3::zeros(), Vector3::zeros());
        let (mut bg, mut ba, mut sg) = (Vec::new(), Vec::new(), Vec::new());
        for seed in 0..1000 {
            let (_, t) = m.corrupt(&one, seed);
            bg.push(t.gyro_bias_const_b);
            ba.push(t.accel_bias_const_b);
            sg.push(t.gyro_scale);
        }
        let (sbg, sba, ssg) = (std3(&bg), std3(&ba), std3(&sg));
        for i in 0..3 {
            assert!(
                (sbg[i] / DEG / 0.2 - 1.0).abs() < 0.08,
                "gyro bias σ {} °/s",
                sbg[i] / DEG
            );
            assert!(
                (sba[i] / (3e-3 * G0) - 1.0).abs() < 0.08,
                "accel bias σ {}",
                sba[i]
            );
            assert!(
                (ssg[i] / 2e-3 - 1.0).abs() < 0.08,
                "gyro scale σ {}",
                ssg[i]
            );
        }
        // A few hundred times the LN-200's turn-on gyro bias, ~4× its ARW.
        let ln = ImuErrorSpec::ln200();
        assert!(spec.gyro_bias_deg_per_h / ln.gyro_bias_deg_per_h > 500.0);
        assert_eq!(ImuErrorSpec::profile("mems"), Some(spec));
        assert!(ImuErrorSpec::profile("hg1700").is_none());
    }

    /// `config/mems.toml` describes the same unit: its `[imu]` section is the
    /// profile's datasheet figures.
    #[test]
    fn mems_config_matches_the_profile() {
        let cfg = crate::config::Config::from_toml(include_str!("../../config/mems.toml")).unwrap();
        assert_eq!(cfg.imu, ImuErrorSpec::mems().to_imu_config(100.0));
        let g = crate::sim::GnssSimConfig::consumer();
        assert_eq!(cfg.gnss.correlated_fraction, g.correlated_fraction);
        assert_eq!(cfg.gnss.correlation_time_s, g.correlation_time_s);
    }

    #[test]
    fn quantization_counts_without_bias() {
        let mut m = ImuErrorModel::ln200();
        m.quantize = true;
        let input = samples(
            20_000,
            200.0,
            Vector3::new(1.3e-6, -7.7e-7, 3.6e-4),
            Vector3::new(0.01, -0.02, -0.049),
        );
        let mut unq = m.clone();
        unq.quantize = false;
        let (q, tq) = m.corrupt(&input, 21);
        let (u, tu) = unq.corrupt(&input, 21);
        assert_eq!(tq, tu, "quantization does not change the drawn errors");
        let (gq, aq) = (m.gyro_quantum_rad, m.accel_quantum_mps);
        let (mut sum_q, mut sum_u) = (
            (Vector3::zeros(), Vector3::zeros()),
            (Vector3::zeros(), Vector3::zeros()),
        );
        for (a, b) in q.iter().zip(&u) {
            for i in 0..3 {
                let cg = a.dtheta_b[i] / gq;
                let ca = a.dvel_b[i] / aq;
                assert!((cg - cg.round()).abs() < 1e-6 && (ca - ca.round()).abs() < 1e-6);
            }
            sum_q.0 += a.dtheta_b;
            sum_q.1 += a.dvel_b;
            sum_u.0 += b.dtheta_b;
            sum_u.1 += b.dvel_b;
            // Running sums stay within half a count (plus rounding) of the unquantized.
            for i in 0..3 {
                assert!((sum_q.0[i] - sum_u.0[i]).abs() <= 0.5 * gq * (1.0 + 1e-6));
                assert!((sum_q.1[i] - sum_u.1[i]).abs() <= 0.5 * aq * (1.0 + 1e-6));
            }
        }
    }
}
