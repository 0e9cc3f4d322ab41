//! The seed's pre-filters for the vision output, kept as options for the fusion
//! work to compare against (dissertation §5.3 and §7):
//! * [`VisionLocalKf`]: the vision-only local Kalman filter on `X = [T, Ṫ, q]`
//!   (translation, its rate, orientation quaternion; 10 states), transition
//!   `T ← T + δt Ṫ`, `Ṫ ← Ṫ`, `q ← Φ_q q` with `Φ_q = exp(½ Ω(ω) δt)` (identity
//!   when no rate is given), measurement `Y = [T, q]`, `H = [I 0 0; 0 0 I₄]`. As
//!   in the seed the quaternion is treated as four linear states; after each
//!   update it is re-normalised and measurements are sign-aligned with the state.
//! * [`MedianMovingAverage`]: a causal moving median (outlier removal) followed by
//!   a moving average (smoothing) over each component.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3, Vector4};
use std::collections::VecDeque;

type Mat10 = SMatrix<f64, 10, 10>;
type Vec10 = SVector<f64, 10>;

/// Noise parameters of [`VisionLocalKf`].
#[derive(Debug, Clone, Copy)]
pub struct LocalKfParams {
    /// Random-walk density of the translation rate [(unit/s²)² · s].
    pub q_rate: f64,
    /// Random-walk density of the quaternion components [1/s].
    pub q_quat: f64,
    /// Measurement variance of each translation component [unit²].
    pub r_translation: f64,
    /// Measurement variance of each quaternion component.
    pub r_quat: f64,
}

impl Default for LocalKfParams {
    fn default() -> Self {
        Self {
            q_rate: 0.1,
            q_quat: 1e-4,
            r_translation: 0.01,
            r_quat: 1e-5,
        }
    }
}

/// The seed's vision-only local Kalman filter (module doc).
#[derive(Debug, Clone)]
pub struct VisionLocalKf {
    x: Vec10,
    p: Mat10,
    params: LocalKfParams,
}

/// `Ω(ω)` of `q̇ = ½ Ω(ω) q` for a quaternion `(w, x, y, z)` and body rate `ω`.
fn omega(w: &Vector3<f64>) -> SMatrix<f64, 4, 4> {
    SMatrix::<f64, 4, 4>::new(
        0.0, -w.x, -w.y, -w.z, //
        w.x, 0.0, w.z, -w.y, //
        w.y, -w.z, 0.0, w.x, //
        w.z, w.y, -w.x, 0.0,
    )
}

impl VisionLocalKf {
    /// Starts at translation `t0`, zero rate and orientation `q0` with the
    /// diagonal initial variances `p_t`, `p_rate`, `p_q`.
    pub fn new(
        t0: Vector3<f64>,
        q0: UnitQuaternion<f64>,
        p_t: f64,
        p_rate: f64,
        p_q: f64,
        params: LocalKfParams,
    ) -> Self {
        let mut x = Vec10::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&t0);
        let c = q0.coords; // (x, y, z, w) in nalgebra
        x.fixed_rows_mut::<4>(6)
            .copy_from(&Vector4::new(c.w, c.x, c.y, c.z));
        let mut p = Mat10::zeros();
        for k in 0..3 {
            p[(k, k)] = p_t;
            p[(3 + k, 3 + k)] = p_rate;
        }
        for k in 6..10 {
            p[(k, k)] = p_q;
        }
        Self { x, p, params }
    }

    /// Translation estimate.
    pub fn translation(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(0).into_owned()
    }

    /// Translation-rate estimate.
    pub fn rate(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(3).into_owned()
    }

    /// Orientation estimate.
    pub fn orientation(&self) -> UnitQuaternion<f64> {
        let q = self.x.fixed_rows::<4>(6);
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
    }

    /// Covariance of the 10 states.
    pub fn covariance(&self) -> &Mat10 {
        &self.p
    }

    /// The noise parameters in force; a caller may change them between steps (the
    /// measurement noise of a rate depends on the frame interval).
    pub fn params_mut(&mut self) -> &mut LocalKfParams {
        &mut self.params
    }

    /// Propagates by `dt` [s] with an optional angular rate `ω` [rad/s] of the frame
    /// the quaternion describes (`None`: constant orientation, `Φ_q = I`).
    pub fn predict(&mut self, dt: f64, rate: Option<Vector3<f64>>) {
        let mut phi = Mat10::identity();
        for k in 0..3 {
            phi[(k, 3 + k)] = dt;
        }
        if let Some(w) = rate {
            // exp(½ Ω δt) in closed form: cos(|ω|δt/2) I + sin(|ω|δt/2)/|ω| Ω.
            let n = w.norm();
            let a = 0.5 * n * dt;
            let s = if n > 1e-12 { a.sin() / n } else { 0.5 * dt };
            let m = SMatrix::<f64, 4, 4>::identity() * a.cos() + omega(&w) * s;
            phi.fixed_view_mut::<4, 4>(6, 6).copy_from(&m);
        }
        let mut q = Mat10::zeros();
        for k in 0..3 {
            q[(k, k)] = self.params.q_rate * dt.powi(3) / 3.0;
            q[(k, 3 + k)] = self.params.q_rate * dt.powi(2) / 2.0;
            q[(3 + k, k)] = self.params.q_rate * dt.powi(2) / 2.0;
            q[(3 + k, 3 + k)] = self.params.q_rate * dt;
        }
        for k in 6..10 {
            q[(k, k)] = self.params.q_quat * dt;
        }
        self.x = phi * self.x;
        self.p = phi * self.p * phi.transpose() + q;
    }

    /// Updates with a measured translation and orientation (`Y = [T, q]`).
    pub fn update(&mut self, t: &Vector3<f64>, q_meas: &UnitQuaternion<f64>) {
        let c = q_meas.coords;
        let mut qm = Vector4::new(c.w, c.x, c.y, c.z);
        if qm.dot(&self.x.fixed_rows::<4>(6)) < 0.0 {
            qm = -qm; // q and −q are the same rotation
        }
        let mut y = SVector::<f64, 7>::zeros();
        y.fixed_rows_mut::<3>(0).copy_from(t);
        y.fixed_rows_mut::<4>(3).copy_from(&qm);
        let mut h = SMatrix::<f64, 7, 10>::zeros();
        for k in 0..3 {
            h[(k, k)] = 1.0;
        }
        for k in 0..4 {
            h[(3 + k, 6 + k)] = 1.0;
        }
        let mut r = SMatrix::<f64, 7, 7>::zeros();
        for k in 0..3 {
            r[(k, k)] = self.params.r_translation;
        }
        for k in 3..7 {
            r[(k, k)] = self.params.r_quat;
        }
        let s = h * self.p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else { return };
        let k = self.p * h.transpose() * s_inv;
        self.x += k * (y - h * self.x);
        // Joseph form keeps P symmetric positive.
        let ikh = Mat10::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        let qn = self.x.fixed_rows::<4>(6).norm();
        if qn > 1e-12 {
            let q = self.x.fixed_rows::<4>(6) / qn;
            self.x.fixed_rows_mut::<4>(6).copy_from(&q);
        }
    }
}

/// Causal moving median of window `median_window` followed by a moving average
/// of window `average_window`, per component of an `N`-vector series.
#[derive(Debug, Clone)]
pub struct MedianMovingAverage<const N: usize> {
    median_window: usize,
    average_window: usize,
    raw: VecDeque<[f64; N]>,
    medians: VecDeque<[f64; N]>,
}

impl<const N: usize> MedianMovingAverage<N> {
    /// Windows of at least 1 sample.
    pub fn new(median_window: usize, average_window: usize) -> Self {
        Self {
            median_window: median_window.max(1),
            average_window: average_window.max(1),
            raw: VecDeque::new(),
            medians: VecDeque::new(),
        }
    }

    /// Adds a sample and returns the filtered value (over the samples so far while
    /// the windows fill).
    pub fn push(&mut self, v: [f64; N]) -> [f64; N] {
        self.raw.push_back(v);
        if self.raw.len() > self.median_window {
            self.raw.pop_front();
        }
        let med: [f64; N] = std::array::from_fn(|k| {
            let mut c: Vec<f64> = self.raw.iter().map(|s| s[k]).collect();
            c.sort_by(f64::total_cmp);
            let m = c.len();
            if m % 2 == 1 {
                c[m / 2]
            } else {
                0.5 * (c[m / 2 - 1] + c[m / 2])
            }
        });
        self.medians.push_back(med);
        if self.medians.len() > self.average_window {
            self.medians.pop_front();
        }
        let n = self.medians.len() as f64;
        std::array::from_fn(|k| self.medians.iter().map(|s| s[k]).sum::<f64>() / n)
    }
}

/// Batch form of [`MedianMovingAverage`] over a whole series.
pub fn median_moving_average<const N: usize>(
    series: &[[f64; N]],
    median_window: usize,
    average_window: usize,
) -> Vec<[f64; N]> {
    let mut f = MedianMovingAverage::new(median_window, average_window);
    series.iter().map(|v| f.push(*v)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn median_removes_a_spike_and_average_smooths() {
        let mut s: Vec<[f64; 1]> = (0..20).map(|_| [1.0]).collect();
        s[10] = [100.0];
        let out = median_moving_average(&s, 3, 4);
        assert!(out.iter().all(|v| (v[0] - 1.0).abs() < 1e-12), "{out:?}");
        // A ramp passes through a median with a lag and is averaged.
        let ramp: Vec<[f64; 1]> = (0..10).map(|i| [i as f64]).collect();
        let out = median_moving_average(&ramp, 3, 1);
        assert_eq!(out[5][0], 4.0);
    }

    #[test]
    fn local_kf_reduces_noise_of_a_constant_velocity_translation() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let noise = Normal::new(0.0, 0.1).expect("valid");
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3);
        let params = LocalKfParams {
            q_rate: 1e-4,
            q_quat: 1e-8,
            r_translation: 0.01,
            r_quat: 1e-4,
        };
        let mut kf = VisionLocalKf::new(Vector3::zeros(), q, 1.0, 1.0, 1e-2, params);
        let (mut raw_err, mut kf_err) = (0.0, 0.0);
        for k in 1..=200 {
            let truth = Vector3::new(1.0, 0.0, 0.5) * (k as f64 * 0.1);
            kf.predict(0.1, None);
            let meas = truth
                + Vector3::new(
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                );
            let qn = UnitQuaternion::from_scaled_axis(
                Vector3::new(noise.sample(&mut rng), 0.0, 0.0) * 0.01,
            ) * q;
            kf.update(&meas, &qn);
            if k > 50 {
                raw_err += (meas - truth).norm_squared();
                kf_err += (kf.translation() - truth).norm_squared();
            }
        }
        assert!(kf_err < 0.3 * raw_err, "kf {kf_err} raw {raw_err}");
        assert!(
            (kf.rate() - Vector3::new(1.0, 0.0, 0.5)).norm() < 0.2,
            "{}",
            kf.rate()
        );
        assert!(kf.orientation().angle_to(&q) < 0.01);
        assert!((0..10).all(|k| kf.covariance()[(k, k)] > 0.0));
    }

    #[test]
    fn local_kf_propagates_the_quaternion_with_a_rate() {
        let params = LocalKfParams::default();
        let mut kf = VisionLocalKf::new(
            Vector3::zeros(),
            UnitQuaternion::identity(),
            1.0,
            1.0,
            1e-6,
            params,
        );
        let w = Vector3::new(0.0, 0.0, 0.5);
        for _ in 0..10 {
            kf.predict(0.1, Some(w));
        }
        let expected = UnitQuaternion::from_scaled_axis(w * 1.0);
        assert!(kf.orientation().angle_to(&expected) < 1e-9);
    }
}
