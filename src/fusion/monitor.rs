//! Consistency monitors: each aiding stream's normalised innovations against the χ²
//! band they keep when the stream's model is right (Bar-Shalom, Li & Kirubarajan
//! §5.4, applied online per stream).
//!
//! Every update (applied or gated) records its NIS and degrees of freedom. Over each
//! window of `window` updates:
//! * the **band test** compares the window's mean NIS per degree of freedom, each NIS
//!   capped at its gate (one skid cannot flag a stream), with the two-sided band
//!   `[χ²_lo(D), χ²_hi(D)] / D` of a consistent stream, D the window's degrees of
//!   freedom;
//! * the **noise scale** the window shows is the median of `NIS / m(dof)`, m the median
//!   of χ²(dof): robust to a minority of outliers, and 1 for a consistent stream.
//!
//! A stream whose mean stays above the band for `persistence` windows in a row is
//! *flagged* with its named cause, and from then on its measurement noise is scaled by
//! λ (the product of the windows' noise scales, at most `max_deweight`), so a wrong
//! model (a mounting the NHC does not know about, a receiver that reports too small a
//! σ) is down-weighted instead of dragging the state. λ keeps adapting while it is
//! above 1, so it falls back as the cause goes (the mounting converges) and the flag
//! clears once λ is back near 1 with the stream inside its band. A mean below the band
//! (a pessimistic model) is counted and reported, never acted on.
//!
//! All storage is fixed-size (`Copy`): the fusion loop's snapshots stay heap-free.

use crate::config::ConsistencyParams;
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// Largest window the monitors hold.
pub const MAX_WINDOW: usize = 128;

/// The aiding streams that are monitored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Gnss,
    Nhc,
    Dmi,
    Zupt,
    Vision,
}

impl Stream {
    pub const ALL: [Stream; 5] = [
        Stream::Gnss,
        Stream::Nhc,
        Stream::Dmi,
        Stream::Zupt,
        Stream::Vision,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stream::Gnss => "GNSS",
            Stream::Nhc => "NHC",
            Stream::Dmi => "DMI",
            Stream::Zupt => "ZUPT",
            Stream::Vision => "vision",
        }
    }

    /// The likely causes of innovations `ratio` × their expected size, and the remedy.
    pub fn cause(self, ratio: f64) -> String {
        let what = match self {
            Stream::Gnss => {
                "the receiver reports too small a σ (multipath, a float solution reported \
                 as fixed) or gnss.lever_arm_m is wrong: raise gnss.sigma_floor_m or set \
                 gnss.correlated_fraction, and check the antenna lever arm"
            }
            Stream::Nhc => {
                "check the IMU-to-vehicle mounting angles ([installation] \
                 imu_to_vehicle_rpy_deg, or estimate_imu_to_vehicle = true) and \
                 nhc.lever_arm_m (the rear-axle centre from the IMU)"
            }
            Stream::Dmi => {
                "check dmi.m_per_tick, dmi.lever_arm_m (the wheel) and dmi.latency_s, or the \
                 wheel slips"
            }
            Stream::Zupt => {
                "the vehicle moves while the detector calls it at rest: tighten \
                 zupt.accel_std_mps2 and zupt.gyro_std_deg_s"
            }
            Stream::Vision => {
                "check the camera mounting and time offset (vision_aiding.mount_rpy_deg, \
                 time_offset_s, or estimate_extrinsics = true), or the visual odometry is \
                 noisier than vision_aiding says"
            }
        };
        format!(
            "{} innovations {ratio:.1}× their expected size: {what}",
            self.name()
        )
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// What one window's end changed, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transition {
    /// The stream left its band for `persistence` windows: flagged, noise scaled by λ.
    Flagged { ratio: f64, scale: f64 },
    /// Back in its band with λ near 1.
    Cleared,
}

/// A stream's figures so far (the summary and the health line).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamSummary {
    pub updates: u64,
    /// Sum of NIS and of degrees of freedom over every update (mean NIS/dof =
    /// `nis_sum / dof_sum`).
    pub nis_sum: f64,
    pub dof_sum: u64,
    pub windows: u64,
    /// Windows whose capped mean fell above / below the band.
    pub windows_high: u64,
    pub windows_low: u64,
    /// The last window's mean NIS per dof and its band.
    pub last_mean: f64,
    pub last_band: (f64, f64),
    /// Noise scale λ in force, and the largest applied.
    pub scale: f64,
    pub max_scale: f64,
    /// When the current flag was raised (`None`: not flagged) and how often it was.
    pub flagged_since: Option<f64>,
    pub times_flagged: u64,
}

impl StreamSummary {
    /// Mean NIS per degree of freedom over the run (1 for a consistent stream).
    pub fn mean_nis_per_dof(&self) -> f64 {
        if self.dof_sum == 0 {
            f64::NAN
        } else {
            self.nis_sum / self.dof_sum as f64
        }
    }
}

/// One stream's monitor.
#[derive(Debug, Clone, Copy)]
struct Monitor {
    /// The current window: NIS and dof of each update.
    nis: [f32; MAX_WINDOW],
    capped: [f32; MAX_WINDOW],
    dof: [u8; MAX_WINDOW],
    len: usize,
    /// Windows in a row above the band / inside it.
    high_run: usize,
    ok_run: usize,
    summary: StreamSummary,
}

impl Monitor {
    fn new() -> Self {
        Self {
            nis: [0.0; MAX_WINDOW],
            capped: [0.0; MAX_WINDOW],
            dof: [0; MAX_WINDOW],
            len: 0,
            high_run: 0,
            ok_run: 0,
            summary: StreamSummary {
                scale: 1.0,
                max_scale: 1.0,
                ..Default::default()
            },
        }
    }
}

/// χ² medians for 1…6 degrees of freedom (normalising a NIS to median 1).
const CHI2_MEDIAN: [f64; 6] = [
    0.454_936, 1.386_294, 2.365_974, 3.356_694, 4.351_460, 5.348_121,
];

/// The monitors of every stream.
#[derive(Debug, Clone, Copy)]
pub struct Consistency {
    params: ConsistencyParams,
    monitors: [Monitor; 5],
    /// The band of a full window of 1…6 dof per update (computed once: inverting the
    /// χ² CDF costs microseconds).
    bands: [(f64, f64); 6],
}

impl Consistency {
    pub fn new(params: ConsistencyParams) -> Self {
        let window = params.window.clamp(5, MAX_WINDOW);
        let params = ConsistencyParams { window, ..params };
        let lo = 0.5 * (1.0 - params.band_probability);
        let bands = std::array::from_fn(|k| {
            let d = (window * (k + 1)) as f64;
            ChiSquared::new(d).map_or((0.0, f64::INFINITY), |c| {
                (c.inverse_cdf(lo) / d, c.inverse_cdf(1.0 - lo) / d)
            })
        });
        Self {
            params,
            monitors: [Monitor::new(); 5],
            bands,
        }
    }

    /// The noise scale λ in force for `s` (multiply R by it).
    pub fn scale(&self, s: Stream) -> f64 {
        self.monitors[s.index()].summary.scale
    }

    pub fn summary(&self, s: Stream) -> &StreamSummary {
        &self.monitors[s.index()].summary
    }

    /// Records one update of `s` at time `t` (applied or gated: a refused update is
    /// evidence too) with its NIS, degrees of freedom and gate. Returns what the end
    /// of a window changed.
    pub fn record(
        &mut self,
        s: Stream,
        t: f64,
        nis: f64,
        dof: usize,
        gate: f64,
    ) -> Option<Transition> {
        if !nis.is_finite() || dof == 0 {
            return None;
        }
        let window = self.params.window;
        let m = &mut self.monitors[s.index()];
        m.summary.updates += 1;
        m.summary.nis_sum += nis;
        m.summary.dof_sum += dof as u64;
        m.nis[m.len] = nis as f32;
        m.capped[m.len] = nis.min(gate) as f32;
        m.dof[m.len] = dof.min(6) as u8;
        m.len += 1;
        if m.len < window {
            return None;
        }
        m.len = 0;
        // The band test on the capped mean.
        let dof_sum: f64 = m.dof[..window].iter().map(|d| f64::from(*d)).sum();
        let mean = m.capped[..window]
            .iter()
            .map(|v| f64::from(*v))
            .sum::<f64>()
            / dof_sum;
        let typical = (dof_sum / window as f64).round().clamp(1.0, 6.0) as usize;
        let band = self.bands[typical - 1];
        // The noise scale: median of NIS over the χ² median of its dof.
        let mut r = [0.0f64; MAX_WINDOW];
        for (k, v) in r[..window].iter_mut().enumerate() {
            *v = f64::from(m.nis[k]) / CHI2_MEDIAN[usize::from(m.dof[k]) - 1];
        }
        let (_, med, _) = r[..window].select_nth_unstable_by(window / 2, f64::total_cmp);
        let ratio = *med;
        let sm = &mut m.summary;
        sm.windows += 1;
        sm.last_mean = mean;
        sm.last_band = band;
        let high = mean > band.1;
        if high {
            sm.windows_high += 1;
            m.high_run += 1;
            m.ok_run = 0;
        } else {
            if mean < band.0 {
                sm.windows_low += 1;
            }
            m.high_run = 0;
            m.ok_run += 1;
        }
        let max = self.params.max_deweight.unwrap_or(1.0);
        let mut out = None;
        if sm.flagged_since.is_none() && m.high_run >= self.params.persistence {
            sm.flagged_since = Some(t);
            sm.times_flagged += 1;
            sm.scale = (sm.scale * ratio.max(1.0)).min(max);
            out = Some(Transition::Flagged {
                ratio: ratio.sqrt(),
                scale: sm.scale,
            });
        } else if sm.scale > 1.0 || sm.flagged_since.is_some() {
            // Keep adapting while de-weighted: λ falls back as the cause goes.
            sm.scale = (sm.scale * ratio).clamp(1.0, max);
            if sm.flagged_since.is_some() && sm.scale < 1.25 && m.ok_run >= self.params.persistence
            {
                sm.flagged_since = None;
                sm.scale = 1.0;
                out = Some(Transition::Cleared);
            }
        }
        sm.max_scale = sm.max_scale.max(sm.scale);
        out
    }

    /// The streams flagged now, with their noise scale.
    pub fn flagged(&self) -> impl Iterator<Item = (Stream, &StreamSummary)> {
        Stream::ALL
            .into_iter()
            .map(|s| (s, self.summary(s)))
            .filter(|(_, m)| m.flagged_since.is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{ChiSquared as Chi2, Distribution};

    fn params() -> ConsistencyParams {
        ConsistencyParams {
            window: 50,
            band_probability: 0.999,
            persistence: 2,
            max_deweight: Some(1000.0),
        }
    }

    #[test]
    fn chi2_medians_are_right() {
        for (k, m) in CHI2_MEDIAN.iter().enumerate() {
            let c = ChiSquared::new((k + 1) as f64).expect("dof");
            assert!((c.cdf(*m) - 0.5).abs() < 1e-6, "dof {}", k + 1);
        }
    }

    /// A consistent stream (NIS ~ χ²(2)) is never flagged over a long run, and its
    /// noise is never scaled.
    #[test]
    fn a_consistent_stream_stays_unflagged() {
        let mut c = Consistency::new(params());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let chi = Chi2::new(2.0).expect("dof");
        for k in 0..50_000 {
            let nis = chi.sample(&mut rng);
            let t = c.record(Stream::Nhc, k as f64 * 0.1, nis, 2, 18.4);
            assert!(!matches!(t, Some(Transition::Flagged { .. })), "at {k}");
        }
        let s = c.summary(Stream::Nhc);
        assert_eq!(s.times_flagged, 0, "{s:?}");
        assert_eq!(s.scale, 1.0);
        assert!((s.mean_nis_per_dof() - 1.0).abs() < 0.03, "{s:?}");
        // 1000 windows at 0.999 two-sided: about one outside either way.
        assert!(s.windows_high + s.windows_low <= 6, "{s:?}");
    }

    /// Innovations 3× too large (NIS 9× χ²): flagged after `persistence` windows, the
    /// noise scale converges to ≈ 9, and the flag clears once the cause goes.
    #[test]
    fn an_inconsistent_stream_is_flagged_deweighted_and_cleared() {
        let mut c = Consistency::new(params());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let chi = Chi2::new(2.0).expect("dof");
        let mut flagged_at = None;
        for k in 0..2000 {
            let t = k as f64 * 0.1;
            // The monitor sees the NIS under the noise it scaled: 9 / λ times χ².
            let nis = chi.sample(&mut rng) * 9.0 / c.scale(Stream::Nhc);
            if let Some(Transition::Flagged { ratio, .. }) = c.record(Stream::Nhc, t, nis, 2, 18.4)
            {
                flagged_at = Some(t);
                assert!(ratio > 2.0, "{ratio}");
            }
        }
        let flagged_at = flagged_at.expect("flagged");
        assert!(
            flagged_at <= 10.0 + 1e-9,
            "two windows of 5 s: {flagged_at}"
        );
        let s = *c.summary(Stream::Nhc);
        assert!(s.flagged_since.is_some());
        assert!((s.scale / 9.0 - 1.0).abs() < 0.3, "{s:?}");
        assert!(Stream::Nhc.cause(3.0).contains("imu_to_vehicle_rpy_deg"));
        // The cause goes: the NIS under the scaled noise drops, λ falls, the flag clears.
        let mut cleared = false;
        for k in 2000..6000 {
            let nis = chi.sample(&mut rng) / c.scale(Stream::Nhc);
            cleared |=
                c.record(Stream::Nhc, k as f64 * 0.1, nis, 2, 18.4) == Some(Transition::Cleared);
        }
        assert!(cleared);
        assert_eq!(c.scale(Stream::Nhc), 1.0);
        assert_eq!(c.flagged().count(), 0);
    }

    /// A few outliers (a skid) among consistent updates do not flag the stream.
    #[test]
    fn isolated_outliers_do_not_flag() {
        let mut c = Consistency::new(params());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let chi = Chi2::new(1.0).expect("dof");
        for k in 0..5000 {
            let nis = if k % 97 == 0 {
                400.0
            } else {
                chi.sample(&mut rng)
            };
            c.record(Stream::Dmi, k as f64 * 0.2, nis, 1, 15.1);
        }
        assert_eq!(c.summary(Stream::Dmi).times_flagged, 0);
    }
}
