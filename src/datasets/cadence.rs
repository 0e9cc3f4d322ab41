//! Sample times from the sensor's cadence, not the logger's clock.
//!
//! A MEMS unit read by a host and written with the host's receive stamps (a KF-GINS
//! `imu.txt` from a logger) carries the scheduler's jitter in every stamp while each
//! row still holds one sample period's increments. Integrating with those intervals
//! is harmless for the strapdown (the intervals telescope), but every rate or specific
//! force formed as increment / interval is wrong by the jitter's share: 1 ms of jitter
//! at 100 Hz makes a parked car look like it vibrates at 1 m/s², so the stationarity
//! detector never sees rest. The sensor samples at a fixed rate, so its true times lie
//! on a line in the sample count; fitting that line to the stamps removes the jitter
//! and keeps the clock's drift.

use crate::ins::ImuSample;

/// Stamps whose robust jitter is below this share of the period are left alone (a
/// device- or GPS-timed log).
pub const JITTER_SHARE_TO_RETIME: f64 = 0.02;

/// Half-width of the moving line fit [s]: long against the jitter, short against a
/// host clock's drift (50 ppm is 1.5 ms over it).
pub const FIT_HALF_WIDTH_S: f64 = 30.0;

/// What re-timing did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retimed {
    /// The sensor's period from the stamps [s].
    pub period_s: f64,
    /// Robust 1σ of the stamps' jitter about their cadence [s].
    pub jitter_s: f64,
    /// Sample periods that have no row (lost samples).
    pub missing: u64,
    /// RMS change of the stamps [s].
    pub rms_change_s: f64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Re-times `samples` from their cadence when their stamps jitter by more than
/// [`JITTER_SHARE_TO_RETIME`] of the period; returns `None` (and changes nothing) for
/// regular stamps or fewer than 20 samples. A row `k` periods after the previous one
/// (k ≥ 2: lost samples) keeps that count.
pub fn retime_from_cadence(samples: &mut [ImuSample]) -> Option<Retimed> {
    if samples.len() < 20 {
        return None;
    }
    let mut dts: Vec<f64> = samples.windows(2).map(|w| w[1].t - w[0].t).collect();
    let period = median(&mut dts.clone());
    if !(period.is_finite() && period > 0.0) {
        return None;
    }
    // Robust jitter: the median absolute deviation of the single-period steps.
    dts.retain(|d| (d - period).abs() < 0.5 * period);
    if dts.len() < 10 {
        return None;
    }
    let mut dev: Vec<f64> = dts.iter().map(|d| (d - period).abs()).collect();
    // A step is the difference of two jittered stamps: its spread is √2 the stamps'.
    let jitter = 1.4826 * median(&mut dev) / std::f64::consts::SQRT_2;
    if jitter < JITTER_SHARE_TO_RETIME * period {
        return None;
    }
    // The sample count of every row. Rounding each raw step would miscount whenever
    // two jitters add past half a period (1 in 2000 steps at 10 % jitter), so each
    // stamp is compared with a smoothed track of the cadence (an α–β tracker), which
    // carries one jitter instead of two.
    let mut n = Vec::with_capacity(samples.len());
    let (alpha, beta) = (0.02, 2e-4);
    let (mut track, mut step) = (samples[0].t, period);
    let mut count = 0u64;
    let mut missing = 0u64;
    n.push(0.0);
    for s in &samples[1..] {
        let k = ((s.t - track) / step).round().max(1.0);
        let predicted = track + k * step;
        let r = s.t - predicted;
        track = predicted + alpha * r;
        step += beta * r / k;
        missing += k as u64 - 1;
        count += k as u64;
        n.push(count as f64);
    }
    let t0 = samples[0].t;
    let times: Vec<f64> = samples.iter().map(|s| s.t - t0).collect();
    let half = (FIT_HALF_WIDTH_S / period).max(10.0);
    let mut fitted = moving_line_fit(&n, &times, half, None);
    // Once more without the stamps far off the line (a reader stalled for a while).
    let keep: Vec<bool> = times
        .iter()
        .zip(&fitted)
        .map(|(t, f)| (t - f).abs() < 5.0 * jitter)
        .collect();
    fitted = moving_line_fit(&n, &times, half, Some(&keep));
    let mut sum_sq = 0.0;
    let mut prev_t = f64::NEG_INFINITY;
    for (i, s) in samples.iter_mut().enumerate() {
        let mut t = t0 + fitted[i];
        // Strictly increasing whatever the fit does at the ends.
        if t <= prev_t {
            t = prev_t + 1e-6 * period;
        }
        sum_sq += (t - s.t).powi(2);
        if i > 0 {
            s.dt = t - prev_t;
        }
        s.t = t;
        prev_t = t;
    }
    if samples.len() > 1 {
        samples[0].dt = samples[1].dt;
    }
    Some(Retimed {
        period_s: period,
        jitter_s: jitter,
        missing,
        rms_change_s: (sum_sq / samples.len() as f64).sqrt(),
    })
}

/// Rows after lost samples (a logger that dropped rows: the device's increments for
/// the missing periods are gone, the next row holds its own period only) get their
/// rate held over the whole gap, as the navigator's gap model assumes, instead of
/// losing the gap's motion: at rest that loss is g × the gap of vertical velocity
/// (0.1 m/s per lost 100 Hz row), far outside the covariance the gap adds. A row
/// whose velocity increment is about `k` times its neighbours' already spans the
/// gap (a device that accumulates) and is left alone. Returns the rows held.
pub fn hold_lost_samples(samples: &mut [ImuSample]) -> u64 {
    if samples.len() < 5 {
        return 0;
    }
    let mut dts: Vec<f64> = samples.windows(2).map(|w| w[1].t - w[0].t).collect();
    let period = median(&mut dts);
    if !(period.is_finite() && period > 0.0) {
        return 0;
    }
    let mut held = 0;
    for i in 1..samples.len() - 1 {
        let k = (samples[i].dt / period).round();
        if k < 2.0 {
            continue;
        }
        // The neighbours' increments per period: the row before, and the row after
        // unless it follows a gap of its own.
        let next = &samples[i + 1];
        let mut per_period = samples[i - 1].dvel_b.norm();
        if (next.dt / period).round() <= 1.0 {
            per_period = 0.5 * (per_period + next.dvel_b.norm());
        }
        if per_period < 1e-9 {
            continue;
        }
        let periods_in_row = samples[i].dvel_b.norm() / per_period;
        if (periods_in_row - 1.0).abs() < (periods_in_row - k).abs() {
            samples[i].dtheta_b *= k;
            samples[i].dvel_b *= k;
            held += 1;
        }
    }
    held
}

/// For every row, the value at `x[i]` of the least-squares line through the rows whose
/// `x` is within `half` of it (and `keep`), from prefix sums: O(n).
fn moving_line_fit(x: &[f64], y: &[f64], half: f64, keep: Option<&[bool]>) -> Vec<f64> {
    let len = x.len();
    // Prefix sums of 1, x, y, x², xy (centred on the first x for conditioning).
    let mut s = vec![[0.0f64; 5]; len + 1];
    for i in 0..len {
        let w = keep.map_or(1.0, |k| if k[i] { 1.0 } else { 0.0 });
        let (xi, yi) = (x[i], y[i]);
        let p = s[i];
        s[i + 1] = [
            p[0] + w,
            p[1] + w * xi,
            p[2] + w * yi,
            p[3] + w * xi * xi,
            p[4] + w * xi * yi,
        ];
    }
    let mut out = Vec::with_capacity(len);
    let (mut lo, mut hi) = (0usize, 0usize);
    for i in 0..len {
        while x[lo] < x[i] - half {
            lo += 1;
        }
        while hi < len && x[hi] <= x[i] + half {
            hi += 1;
        }
        let d: [f64; 5] = std::array::from_fn(|k| s[hi][k] - s[lo][k]);
        let (m, sx, sy, sxx, sxy) = (d[0], d[1], d[2], d[3], d[4]);
        let den = m * sxx - sx * sx;
        out.push(if m >= 2.0 && den.abs() > 1e-12 * (m * sxx).max(1.0) {
            let b = (m * sxy - sx * sy) / den;
            let a = (sy - b * sx) / m;
            a + b * x[i]
        } else {
            y[i]
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};

    fn series(
        period: f64,
        n: usize,
        jitter: f64,
        drop_every: usize,
        drift: f64,
    ) -> Vec<(f64, f64)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        (0..n)
            .filter(|k| drop_every == 0 || k % drop_every != drop_every - 1)
            .map(|k| {
                let truth = 1000.0 + k as f64 * period * (1.0 + drift);
                let e: f64 = rng.random_range(-1.0..1.0) * jitter * 3f64.sqrt();
                (truth, truth + e)
            })
            .collect()
    }

    fn samples(rows: &[(f64, f64)]) -> Vec<ImuSample> {
        rows.iter()
            .map(|&(_, t)| ImuSample {
                t,
                dt: 0.01,
                dtheta_b: Vector3::zeros(),
                dvel_b: Vector3::new(0.0, 0.0, -0.098),
            })
            .collect()
    }

    /// Jittered host stamps with lost rows and a drifting clock come back within a
    /// tenth of their jitter of the true times, and the lost rows are counted.
    #[test]
    fn jittered_stamps_return_to_their_cadence() {
        let rows = series(0.01, 30_000, 0.001, 500, 40e-6);
        let mut s = samples(&rows);
        let r = retime_from_cadence(&mut s).expect("re-timed");
        assert!((r.jitter_s - 0.001).abs() < 0.0002, "{r:?}");
        assert_eq!(r.missing, 59, "the last lost row has no row after it");
        let rms = (rows
            .iter()
            .zip(&s)
            .map(|((truth, _), s)| (s.t - truth).powi(2))
            .sum::<f64>()
            / s.len() as f64)
            .sqrt();
        assert!(rms < 1e-4, "re-timed stamps {rms:e} s from the truth");
        assert!(s.windows(2).all(|w| w[1].t > w[0].t));
    }

    /// A lost row's period is held at its neighbour's rate; a row that already spans
    /// its gap (a device that accumulates) is left alone.
    #[test]
    fn lost_rows_hold_their_neighbours_rate() {
        let mut s: Vec<ImuSample> = (0..20)
            .map(|k| ImuSample {
                t: k as f64 * 0.01,
                dt: 0.01,
                dtheta_b: Vector3::new(0.0, 0.0, 0.002),
                dvel_b: Vector3::new(0.0, 0.0, -0.098),
            })
            .collect();
        s.remove(5); // the logger lost row 5: row 6 holds its own period
        s[5].dt = 0.02;
        s[10].dt = 0.03; // row 11 (after s.remove) spans two lost periods itself
        s[10].dvel_b *= 3.0;
        s[10].dtheta_b *= 3.0;
        assert_eq!(hold_lost_samples(&mut s), 1);
        assert!((s[5].dvel_b.z + 0.196).abs() < 1e-12 && (s[5].dtheta_b.z - 0.004).abs() < 1e-12);
        assert!((s[10].dvel_b.z + 0.294).abs() < 1e-12);
        let total: f64 = s.iter().map(|x| x.dtheta_b.z).sum();
        assert!((total - 0.002 * 22.0).abs() < 1e-12, "{total}");
    }

    /// Regular stamps (a device-timed log) are left exactly as they are.
    #[test]
    fn regular_stamps_are_untouched() {
        let rows = series(0.005, 5_000, 1e-6, 0, 0.0);
        let mut s = samples(&rows);
        let before = s.clone();
        assert!(retime_from_cadence(&mut s).is_none());
        assert_eq!(s, before);
    }
}
