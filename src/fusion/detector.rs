//! Stationarity detector: the vehicle is at rest when, over a sliding window, the
//! standard deviations of specific force and angular rate stay below thresholds, and
//! the mean specific force has not moved from its value when the rest began.
//!
//! The second test matters on a quiet navigation-grade IMU: a vehicle that pulls away
//! or rolls to a stop gently (jerk-limited, no vibration) keeps the window variance
//! near the noise floor while it still moves, and ZUPTs applied then would teach the
//! filter a false accelerometer bias. So the mean is armed at the first quiet window,
//! re-armed whenever it drifts, and rest is declared only after it has held for a
//! further full window.
//!
//! The window is a ring buffer allocated once; each sample updates running sums in
//! O(1), and the sums are recomputed from the buffer once per window to stop
//! floating-point drift.

use crate::config::DetectorParams;
use crate::ins::ImuSample;
use nalgebra::Vector3;

#[derive(Debug)]
pub struct StationarityDetector {
    params: DetectorParams,
    /// (f_b, ω_b) per sample.
    ring: Vec<(Vector3<f64>, Vector3<f64>)>,
    head: usize,
    filled: usize,
    since_resum: usize,
    sum_f: Vector3<f64>,
    sum_f2: Vector3<f64>,
    sum_w: Vector3<f64>,
    sum_w2: Vector3<f64>,
    /// Mean specific force when the current quiet spell was (re-)armed, and the
    /// number of samples it has held since.
    rest_mean_f: Option<(Vector3<f64>, usize)>,
    stationary: bool,
}

/// `clone_from` copies the window into the existing ring (no allocation when the
/// lengths match, as for snapshots of one navigator).
// Every field is listed with `.clone()`, Copy or not, so a field added or changed
// later cannot be missed or copied wrongly.
#[allow(clippy::clone_on_copy)]
impl Clone for StationarityDetector {
    fn clone(&self) -> Self {
        Self {
            ring: self.ring.clone(),
            params: self.params.clone(),
            head: self.head.clone(),
            filled: self.filled.clone(),
            since_resum: self.since_resum.clone(),
            sum_f: self.sum_f.clone(),
            sum_f2: self.sum_f2.clone(),
            sum_w: self.sum_w.clone(),
            sum_w2: self.sum_w2.clone(),
            rest_mean_f: self.rest_mean_f.clone(),
            stationary: self.stationary.clone(),
        }
    }

    fn clone_from(&mut self, src: &Self) {
        self.ring.clone_from(&src.ring);
        self.params = src.params.clone();
        self.head = src.head.clone();
        self.filled = src.filled.clone();
        self.since_resum = src.since_resum.clone();
        self.sum_f = src.sum_f.clone();
        self.sum_f2 = src.sum_f2.clone();
        self.sum_w = src.sum_w.clone();
        self.sum_w2 = src.sum_w2.clone();
        self.rest_mean_f = src.rest_mean_f.clone();
        self.stationary = src.stationary.clone();
    }
}

impl StationarityDetector {
    pub fn new(params: DetectorParams, imu_dt: f64) -> Self {
        let len = ((params.window_s / imu_dt).round() as usize).max(2);
        Self {
            params,
            ring: vec![(Vector3::zeros(), Vector3::zeros()); len],
            head: 0,
            filled: 0,
            since_resum: 0,
            sum_f: Vector3::zeros(),
            sum_f2: Vector3::zeros(),
            sum_w: Vector3::zeros(),
            sum_w2: Vector3::zeros(),
            rest_mean_f: None,
            stationary: false,
        }
    }

    /// Adds a sample; returns whether the window now says "at rest".
    pub fn push(&mut self, s: &ImuSample) -> bool {
        if s.dt <= 0.0 {
            return self.is_stationary();
        }
        let f = s.specific_force_b();
        let w = s.rate_b();
        let len = self.ring.len();
        if self.filled == len {
            let (of, ow) = self.ring[self.head];
            self.sum_f -= of;
            self.sum_f2 -= of.component_mul(&of);
            self.sum_w -= ow;
            self.sum_w2 -= ow.component_mul(&ow);
        } else {
            self.filled += 1;
        }
        self.ring[self.head] = (f, w);
        self.head = (self.head + 1) % len;
        self.sum_f += f;
        self.sum_f2 += f.component_mul(&f);
        self.sum_w += w;
        self.sum_w2 += w.component_mul(&w);
        self.since_resum += 1;
        if self.since_resum >= len {
            self.resum();
        }
        self.stationary = false;
        if !self.quiet() {
            self.rest_mean_f = None;
            return false;
        }
        let mean = self.sum_f / self.filled as f64;
        match &mut self.rest_mean_f {
            Some((rest, held)) if (mean - *rest).norm() < self.params.accel_mean_change => {
                *held += 1;
                self.stationary = *held >= len;
            }
            slot => *slot = Some((mean, 0)),
        }
        self.stationary
    }

    fn resum(&mut self) {
        self.since_resum = 0;
        let (mut a, mut b, mut c, mut d) = (
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let len = self.ring.len();
        for i in 0..self.filled {
            let (f, w) = self.ring[(self.head + len - 1 - i) % len];
            a += f;
            b += f.component_mul(&f);
            c += w;
            d += w.component_mul(&w);
        }
        (self.sum_f, self.sum_f2, self.sum_w, self.sum_w2) = (a, b, c, d);
    }

    /// The verdict after the last sample.
    pub fn is_stationary(&self) -> bool {
        self.stationary
    }

    /// True once the window is full and its variances are below the thresholds.
    fn quiet(&self) -> bool {
        if self.filled < self.ring.len() {
            return false;
        }
        let n = self.filled as f64;
        let std = |s: &Vector3<f64>, s2: &Vector3<f64>| {
            let mean = s / n;
            (s2 / n - mean.component_mul(&mean))
                .map(|v| v.max(0.0).sqrt())
                .max()
        };
        std(&self.sum_f, &self.sum_f2) < self.params.accel_std
            && std(&self.sum_w, &self.sum_w2) < self.params.gyro_std
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, f: Vector3<f64>, w: Vector3<f64>) -> ImuSample {
        ImuSample {
            t,
            dt: 0.005,
            dtheta_b: w * 0.005,
            dvel_b: f * 0.005,
        }
    }

    #[test]
    fn rest_then_motion_then_rest() {
        let p = DetectorParams {
            window_s: 0.5,
            accel_std: 0.05,
            gyro_std: 0.2f64.to_radians(),
            accel_mean_change: 0.02,
        };
        let mut d = StationarityDetector::new(p, 0.005);
        let g = Vector3::new(0.0, 0.0, -9.8);
        let mut t = 0.0_f64;
        let mut states = Vec::new();
        for k in 0..1000 {
            t += 0.005;
            let phase = k / 250;
            // Rest, then a 2 Hz vibration of ±0.5 m/s² (moving), then rest.
            let f = if phase == 1 || phase == 2 {
                g + Vector3::new(0.5 * (12.566 * t).sin(), 0.0, 0.0)
            } else {
                g
            };
            states.push(d.push(&sample(t, f, Vector3::zeros())));
        }
        assert!(!states[50], "window not full yet");
        assert!(states[240]);
        assert!(!states[300] && !states[700]);
        assert!(states[999]);
    }

    /// A jerk-limited start (sin² acceleration pulse, peak 2 m/s² over 27 s) is too
    /// smooth for the variance test; the mean test catches it within 2.5 s (0.07 m/s).
    #[test]
    fn gentle_start_is_motion() {
        let p = DetectorParams {
            window_s: 1.0,
            accel_std: 0.05,
            gyro_std: 0.2f64.to_radians(),
            accel_mean_change: 0.02,
        };
        let mut d = StationarityDetector::new(p, 0.005);
        let g = Vector3::new(0.0, 0.0, -9.8);
        let mut first_motion = None;
        for k in 0..2000 {
            let t = k as f64 * 0.005;
            let tau = (t - 5.0).max(0.0);
            let a = 2.0 * (std::f64::consts::PI * tau / 26.8).sin().powi(2);
            let moving = d.push(&sample(t, g + Vector3::new(a, 0.0, 0.0), Vector3::zeros()));
            if t > 2.1 && t < 5.0 {
                assert!(moving, "at rest at {t}");
            }
            if !moving && t > 5.0 && first_motion.is_none() {
                first_motion = Some(t - 5.0);
            }
        }
        let after = first_motion.expect("motion detected");
        assert!(after < 2.5, "detected {after} s after the start");
    }

    /// Rolling to a stop along the mirror image of that pulse: in the last phase, where
    /// the navigator's speed guard (< 0.3 m/s) no longer protects, rest is declared only
    /// below 1 cm/s. (Mid-pulse, constant deceleration looks like rest to any IMU-only
    /// test: that is what the guard is for.)
    #[test]
    fn gentle_stop_is_declared_late_enough() {
        let p = DetectorParams {
            window_s: 1.0,
            accel_std: 0.05,
            gyro_std: 0.2f64.to_radians(),
            accel_mean_change: 0.02,
        };
        let mut d = StationarityDetector::new(p, 0.005);
        let g = Vector3::new(0.0, 0.0, -9.8);
        let (big_t, stop) = (26.8, 30.0);
        for k in 0..8000 {
            let t = k as f64 * 0.005;
            let tau = (stop - t).max(0.0); // time left before standstill
            let a = if tau < big_t {
                -2.0 * (std::f64::consts::PI * tau / big_t).sin().powi(2)
            } else {
                0.0
            };
            // Speed left: ∫ of the pulse from standstill backwards.
            let x = std::f64::consts::TAU * tau / big_t;
            let v = 26.8 * (tau / big_t - x.sin() / std::f64::consts::TAU);
            if d.push(&sample(t, g + Vector3::new(a, 0.0, 0.0), Vector3::zeros())) && v < 0.3 {
                assert!(v < 0.01, "rest declared at {t} s with {v} m/s left");
            }
        }
        assert!(d.is_stationary());
    }
}
