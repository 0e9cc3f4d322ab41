//! Online estimate of the relative-pose noise from the innovations.
//!
//! `rel.csv` carries no covariance, and another visual odometry than ours may be several
//! times noisier than the configured σ. Gated against a σ that is too small, most of its
//! rows would be refused and the rest over-weighted. Over a frame pair the INS predicts
//! the relative rotation to ≈ 0.001° (gyro noise over 0.3 s) and the direction to a few
//! hundredths of a degree, so the innovations are mostly the camera's own error: their
//! robust spread, less the predicted part `H P Hᵀ`, estimates the noise.
//!
//! The scale is the median absolute innovation over the last [`WINDOW`] pairs × 1.4826
//! (σ of a Gaussian), which ignores up to half the rows being outliers; every innovation
//! counts, refused ones too, or a σ far too small would never grow. The configured σ is
//! a floor: the estimate never makes the filter trust a camera more than configured.
//! Fixed-size buffers: nothing is allocated per pair.

/// Frame pairs in the window (≈ 20 s at 3 frames/s).
pub const WINDOW: usize = 64;
/// Pairs seen before the estimate replaces the configured σ.
pub const MIN_PAIRS: usize = 20;
/// σ of a zero-mean Gaussian per median absolute value.
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// The last `WINDOW × K` innovation components of one kind (rotation: K = 3 axes;
/// direction: K = 2 tangent axes) with their predicted variance.
#[derive(Debug, Clone, Copy)]
struct Window<const K: usize> {
    abs_dz: [[f64; K]; WINDOW],
    pred_var: [[f64; K]; WINDOW],
    len: usize,
    next: usize,
}

impl<const K: usize> Window<K> {
    fn new() -> Self {
        Self {
            abs_dz: [[0.0; K]; WINDOW],
            pred_var: [[0.0; K]; WINDOW],
            len: 0,
            next: 0,
        }
    }

    fn push(&mut self, dz: [f64; K], pred_var: [f64; K]) {
        if dz.iter().chain(&pred_var).any(|v| !v.is_finite()) {
            return;
        }
        self.abs_dz[self.next] = dz.map(f64::abs);
        self.pred_var[self.next] = pred_var.map(|v| v.max(0.0));
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
    }

    /// The noise σ the window shows, at least `floor`; `floor` until `MIN_PAIRS`.
    fn sigma(&self, floor: f64) -> f64 {
        if self.len < MIN_PAIRS {
            return floor;
        }
        // Every component of every pair, copied so that the window keeps its order.
        let mut all = [0.0; WINDOW * 3];
        let n = self.len * K;
        for (k, v) in self.abs_dz[..self.len].iter().flatten().enumerate() {
            all[k] = *v;
        }
        let (_, median, _) = all[..n].select_nth_unstable_by(n / 2, f64::total_cmp);
        let spread = MAD_TO_SIGMA * *median;
        let pred = self.pred_var[..self.len].iter().flatten().sum::<f64>() / n as f64;
        (spread * spread - pred).max(0.0).sqrt().max(floor)
    }
}

/// The relative-pose noise in force: the configured σ until the innovations show more.
/// `Copy` (fixed arrays), so the fusion loop's snapshots of the navigator stay heap-free.
#[derive(Debug, Clone, Copy)]
pub struct VisionNoiseTracker {
    rotation: Window<3>,
    direction: Window<2>,
    /// Configured 1σ [rad]: the floors.
    rotation_floor: f64,
    direction_floor: f64,
    /// The σ last reported by [`Self::changed`].
    reported: (f64, f64),
}

impl VisionNoiseTracker {
    pub fn new(rotation_sigma: f64, direction_sigma: f64) -> Self {
        Self {
            rotation: Window::new(),
            direction: Window::new(),
            rotation_floor: rotation_sigma,
            direction_floor: direction_sigma,
            reported: (rotation_sigma, direction_sigma),
        }
    }

    /// The σ in force (rotation, direction) [rad], and whether either moved by more
    /// than a quarter since the last time this said so: what is worth a log line.
    pub fn in_force(&mut self) -> ((f64, f64), bool) {
        let now = (self.rotation_sigma(), self.direction_sigma());
        let moved = |a: f64, b: f64| (a / b - 1.0).abs() > 0.25;
        let changed = moved(now.0, self.reported.0) || moved(now.1, self.reported.1);
        if changed {
            self.reported = now;
        }
        (now, changed)
    }

    /// The innovation of a relative-pose measurement (rows 0–2 the rotation, rows 3–4,
    /// when present, the direction) with its covariance `s` = H P Hᵀ + R; nothing
    /// without `s` (not positive definite).
    pub fn record<const M: usize>(
        &mut self,
        m: &crate::filter::covariance::Measurement<M>,
        s: Option<&nalgebra::SMatrix<f64, M, M>>,
    ) {
        let Some(s) = s else { return };
        let pred = |i: usize| s[(i, i)] - m.r[(i, i)];
        if M >= 3 {
            self.rotation
                .push([m.dz[0], m.dz[1], m.dz[2]], [pred(0), pred(1), pred(2)]);
        }
        if M >= 5 {
            self.direction.push([m.dz[3], m.dz[4]], [pred(3), pred(4)]);
        }
    }

    /// A rotation innovation (rad, per axis) and its predicted variance `(H P Hᵀ)_ii`.
    pub fn record_rotation(&mut self, dz: [f64; 3], pred_var: [f64; 3]) {
        self.rotation.push(dz, pred_var);
    }

    /// A direction innovation (rad, the two tangent axes) and its predicted variance.
    pub fn record_direction(&mut self, dz: [f64; 2], pred_var: [f64; 2]) {
        self.direction.push(dz, pred_var);
    }

    /// 1σ per axis of the rotation [rad] to use now.
    pub fn rotation_sigma(&self) -> f64 {
        self.rotation.sigma(self.rotation_floor)
    }

    /// 1σ per axis of the translation direction [rad] to use now.
    pub fn direction_sigma(&self) -> f64 {
        self.direction.sigma(self.direction_floor)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// Gaussian innovations of σ `s` with a share `outliers` of gross errors (50 σ).
    fn feed(t: &mut VisionNoiseTracker, rng: &mut ChaCha8Rng, s: f64, pred: f64, outliers: f64) {
        for _ in 0..200 {
            let mut g = || {
                let x: f64 = rng.sample(StandardNormal);
                if rng.random::<f64>() < outliers {
                    50.0 * s
                } else {
                    s * x
                }
            };
            let total = (s * s + pred).sqrt() / s;
            let r = [g() * total, g() * total, g() * total];
            let d = [g() * total, g() * total];
            t.record_rotation(r, [pred; 3]);
            t.record_direction(d, [pred; 2]);
        }
    }

    #[test]
    fn a_noisier_camera_is_measured_despite_outliers_and_prediction_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut t = VisionNoiseTracker::new(1e-4, 1e-3);
        // Five times the configured σ, 10 % gross outliers (they lift the median of
        // |ν| to the 0.5/0.9 quantile: +13 %), a prediction variance of half the noise
        // variance that must not be counted as noise. The spread of a median over 192
        // (rotation) or 128 (direction) values is 8–10 %.
        feed(&mut t, &mut rng, 5e-4, 0.5 * 25e-8, 0.1);
        let r = t.rotation_sigma() / 5e-4;
        assert!((0.9..1.4).contains(&r), "rotation σ ratio {r}");
        let mut t = VisionNoiseTracker::new(1e-4, 1e-3);
        feed(&mut t, &mut rng, 5e-3, 0.0, 0.0);
        let d = t.direction_sigma() / 5e-3;
        assert!((0.75..1.25).contains(&d), "direction σ ratio {d}");
    }

    #[test]
    fn a_quieter_camera_keeps_the_configured_floor_and_few_pairs_change_nothing() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut t = VisionNoiseTracker::new(1e-4, 1e-3);
        for _ in 0..MIN_PAIRS - 1 {
            t.record_rotation([1.0; 3], [0.0; 3]);
        }
        assert_eq!(t.rotation_sigma(), 1e-4, "too few pairs");
        t.record_direction([f64::NAN, 0.0], [0.0; 2]);
        assert_eq!(t.direction_sigma(), 1e-3, "non-finite input is ignored");
        feed(&mut t, &mut rng, 2e-5, 0.0, 0.0);
        assert_eq!(t.rotation_sigma(), 1e-4);
        assert_eq!(t.direction_sigma(), 1e-3);
    }
}
