//! The gyro between two frame times: the rotation prior of the motion estimate
//! (LN-200 captures) and a rotation reference (EuRoC's `imu0`).

use super::{Reference, RelRow};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Angular increments of a body-fixed gyro triad, and how the camera sits on it.
#[derive(Debug, Clone)]
pub struct GyroPrior {
    /// `(start, end, Δθ_b)`: the body rotation over `[start, end]` [s, rad], in time
    /// order, body axes.
    increments: Vec<(f64, f64, Vector3<f64>)>,
    /// Rotates camera coordinates into body coordinates.
    r_body_cam: Matrix3<f64>,
    /// Gyro bias removed from the increments [rad/s, body axes].
    bias_b: Vector3<f64>,
    /// 1σ of the prior per axis: `sigma_floor_rad + sigma_per_rad · angle` (mount
    /// misalignment and timing scale with the rotation; noise and bias do not).
    pub sigma_floor_rad: f64,
    pub sigma_per_rad: f64,
}

impl GyroPrior {
    /// From increments (start, end, Δθ_b) in any order; `r_body_cam` maps camera
    /// coordinates into body coordinates.
    pub fn new(mut increments: Vec<(f64, f64, Vector3<f64>)>, r_body_cam: Matrix3<f64>) -> Self {
        increments.retain(|(a, b, d)| b > a && d.iter().all(|v| v.is_finite()));
        increments.sort_by(|x, y| x.0.total_cmp(&y.0));
        Self {
            increments,
            r_body_cam,
            bias_b: Vector3::zeros(),
            sigma_floor_rad: 0.01f64.to_radians(),
            sigma_per_rad: 0.02,
        }
    }

    /// From rate samples `(t, ω_b)` [s, rad/s], each standing for the half-way
    /// points to its neighbours.
    pub fn from_rates(rates: &[(f64, Vector3<f64>)], r_body_cam: Matrix3<f64>) -> Self {
        let mut inc = Vec::with_capacity(rates.len());
        for (k, (t, w)) in rates.iter().enumerate() {
            let a = if k > 0 {
                0.5 * (rates[k - 1].0 + t)
            } else {
                *t
            };
            let b = if k + 1 < rates.len() {
                0.5 * (t + rates[k + 1].0)
            } else {
                *t
            };
            inc.push((a, b, w * (b - a)));
        }
        Self::new(inc, r_body_cam)
    }

    /// Sets the bias to the mean rate over `[t0, t1]`: for a camera known to be at
    /// rest on average (EuRoC's first seconds), the reference is then the jitter.
    pub fn with_mean_rate_removed(mut self, t0: f64, t1: f64) -> Self {
        self.bias_b = Vector3::zeros();
        if let Some(r) = self.body_rotation(t0, t1) {
            self.bias_b = r.scaled_axis() / (t1 - t0);
        }
        self
    }

    /// `R_b0_b1` (body at t1 into body at t0), or None where the increments do not
    /// cover `[t0, t1]`.
    fn body_rotation(&self, t0: f64, t1: f64) -> Option<Rotation3<f64>> {
        // Also false for NaN times.
        if t1.partial_cmp(&t0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let first = self.increments.partition_point(|(_, end, _)| *end <= t0);
        let mut r = Rotation3::identity();
        let mut covered = 0.0;
        for (a, b, d) in &self.increments[first..] {
            if *a >= t1 {
                break;
            }
            let overlap = b.min(t1) - a.max(t0);
            if overlap <= 0.0 {
                continue;
            }
            let dt = b - a;
            // Constant rate within an increment: the overlapping share of it.
            let share = (d - self.bias_b * dt) * (overlap / dt);
            r *= Rotation3::from_scaled_axis(share);
            covered += overlap;
        }
        (covered >= 0.99 * (t1 - t0)).then_some(r)
    }

    /// `R_c0_c1` (camera-1 coordinates into camera-0 coordinates) between two frame
    /// times: `R_bcᵀ R_b0_b1 R_bc`.
    /// `None` where the samples give no finite rotation (a capture is outside
    /// input; nalgebra's rotation projection in `prior` loops on non-finite input).
    pub fn rotation(&self, t0: f64, t1: f64) -> Option<Matrix3<f64>> {
        let r = self.body_rotation(t0, t1)?;
        Some(self.r_body_cam.transpose() * r.matrix() * self.r_body_cam)
            .filter(|m| m.iter().all(|v| v.is_finite()))
    }

    /// The rotation prior for [`crate::vision::motion::MotionOptions::rotation_prior`].
    pub fn prior(&self, t0: f64, t1: f64) -> Option<(UnitQuaternion<f64>, f64)> {
        let r = self.rotation(t0, t1)?;
        let q = UnitQuaternion::from_matrix(&r);
        Some((q, self.sigma_floor_rad + self.sigma_per_rad * q.angle()))
    }
}

/// The gyro as a rotation-only reference.
#[derive(Debug)]
pub struct GyroReference {
    pub name: String,
    pub gyro: GyroPrior,
}

impl Reference for GyroReference {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn relative(&self, row: &RelRow) -> Option<(Matrix3<f64>, Option<Vector3<f64>>)> {
        Some((self.gyro.rotation(row.t0, row.t1)?, None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_rate_integrates_to_its_rotation_and_maps_through_the_mount() {
        // 0.3 rad/s about body z for 1 s, sampled at 200 Hz.
        let w = Vector3::new(0.0, 0.0, 0.3);
        let rates: Vec<_> = (0..=400).map(|k| (k as f64 * 0.005, w)).collect();
        // Camera z (forward) along body x, camera x (right) along body y, camera y
        // (down) along body z: the forward camera of a vehicle.
        let r_bc = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let g = GyroPrior::from_rates(&rates, r_bc);
        let r = g.rotation(0.25, 1.25).unwrap();
        // Body yaw about z is camera rotation about camera y (down), same sense.
        let expect = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3);
        assert!((r - expect.matrix()).amax() < 1e-12, "{r}");
        // Partial increments at both ends.
        let r = g.rotation(0.2512, 0.7537).unwrap();
        let a = Rotation3::from_matrix(&r).angle();
        assert!((a - 0.3 * 0.5025).abs() < 1e-12, "{a}");
        // Not covered: before the first sample.
        assert!(g.rotation(-1.0, 0.5).is_none());
        // Removing the mean rate leaves nothing.
        let g = g.with_mean_rate_removed(0.0, 2.0);
        assert!(Rotation3::from_matrix(&g.rotation(0.3, 1.3).unwrap()).angle() < 1e-12);
    }
}
