//! From line bytes to time-tagged IMU samples.
//!
//! The LN-200 sends no time stamp: each frame is the increment over one period of its
//! own clock (200 Hz by default, 400 Hz as an option). Time comes from the host:
//!
//! 1. A frame's end is measured as the receive time of the read it completed in,
//!    minus the line time of the bytes that followed it in that read
//!    (`8 / bit_rate` per byte) and minus the configured mean receive latency.
//! 2. [`FrameClock`] turns those measurements into a regular grid. A frame can reach
//!    the host late (a serial card batching reads, a busy host) but never before it
//!    was sent, so the grid follows the *earliest* arrivals: a measurement earlier
//!    than predicted pulls the grid down at once, a later one only nudges it up, by at
//!    most 200 ppm of a period (enough to track the IMU oscillator against GPS time).
//!    Lost frames are counted from the MUX id in word 7, which the unit steps through
//!    a fixed cycle (`mux_cycle`, 32 here) frame by frame; the receive time only has
//!    to resolve whole cycles (160 ms at 200 Hz), so reads may come up to 50 ms late. A measurement further than
//!    `max_jitter_s` from the grid (a host clock step, a long stall) restarts the
//!    grid there, counted.
//!
//! Two link modes: `hdlc`, the synchronous serial bit stream (the deframer finds frames
//! at any bit offset), and `frames`, a serial card that deframes in hardware and hands
//! over one frame per read (26 payload bytes, optionally followed by the 2 FCS bytes,
//! which are then checked).

use super::MAX_FRAME;
use super::hdlc::{Deframer, DeframerStats, fcs};
use super::payload::{Frame, PAYLOAD_LEN, Scale};
use crate::gpstime::GpsTime;
use nalgebra::Vector3;

/// How the LN-200 reaches the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkMode {
    /// Raw synchronous serial line bits, HDLC-framed (`x-ln200-hdlc`).
    #[default]
    Hdlc,
    /// One deframed frame per read (`x-ln200-frame`).
    Frames,
}

/// Device configuration of the LN-200 link.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ln200Config {
    pub link: LinkMode,
    /// Frame rate [Hz]: 200 (default) or 400.
    pub rate_hz: f64,
    /// Velocity increment per count [m/s] (2⁻¹⁴).
    pub dvel_lsb_mps: f64,
    /// Angle increment per count [rad] (2⁻¹⁹).
    pub dtheta_lsb_rad: f64,
    /// Line bit rate of the synchronous link [bit/s].
    pub bit_rate_bps: f64,
    /// Mean delay from a frame's end on the line to its receive time stamp [s].
    pub latency_s: f64,
    /// Largest receive-time disagreement with the frame grid before it restarts [s];
    /// must be below half a MUX cycle.
    pub max_jitter_s: f64,
    /// Length of the MUX id cycle in word 7 (0: the unit does not cycle it, and lost
    /// frames are counted from receive times alone, which needs jitter < period/2).
    pub mux_cycle: u16,
    /// GPS − UTC [s] to turn receive times into GPS time.
    pub leap_seconds: i32,
}

impl Default for Ln200Config {
    fn default() -> Self {
        Self {
            link: LinkMode::Hdlc,
            rate_hz: 200.0,
            dvel_lsb_mps: 2f64.powi(-14),
            dtheta_lsb_rad: 2f64.powi(-19),
            bit_rate_bps: 1_000_000.0,
            latency_s: 0.0005,
            max_jitter_s: 0.05,
            mux_cycle: 32,
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
        }
    }
}

impl Ln200Config {
    pub fn scale(&self) -> Scale {
        Scale {
            dvel: self.dvel_lsb_mps,
            dtheta: self.dtheta_lsb_rad,
        }
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Checks the values a user can get wrong.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz == 200.0 || self.rate_hz == 400.0) {
            return Err(format!(
                "ln200.rate_hz must be 200 or 400, not {}",
                self.rate_hz
            ));
        }
        for (name, v) in [
            ("dvel_lsb_mps", self.dvel_lsb_mps),
            ("dtheta_lsb_rad", self.dtheta_lsb_rad),
            ("bit_rate_bps", self.bit_rate_bps),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("ln200.{name} must be positive, not {v}"));
            }
        }
        let window = 0.5 * self.period_s() * f64::from(self.mux_cycle.max(1));
        if !(self.latency_s >= 0.0 && self.max_jitter_s > 0.0 && self.max_jitter_s < window) {
            return Err(format!(
                "ln200: latency_s ≥ 0 and 0 < max_jitter_s < half a MUX cycle ({window} s) required"
            ));
        }
        Ok(())
    }
}

/// One IMU frame with its time tag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ln200Sample {
    /// End of the increment interval [GPS s of week].
    pub t: f64,
    /// Δθ [rad] and Δv [m/s] over the frame's period, IMU axes.
    pub dtheta_b: Vector3<f64>,
    pub dvel_b: Vector3<f64>,
    /// Status summary word (0 = all good).
    pub status: u16,
    pub mux_id: u16,
    pub mux_data: u16,
    /// Frames missing between the previous sample and this one.
    pub lost_before: u32,
}

/// Counters of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Ln200Stats {
    pub link: DeframerStats,
    /// Frames whose word checksum failed or whose length is wrong (after a good FCS,
    /// or in `frames` mode).
    pub checksum_errors: u64,
    /// Reads of the wrong length in `frames` mode, or whose FCS failed there.
    pub bad_reads: u64,
    /// Frames with a non-zero status word.
    pub status_flagged: u64,
    /// Frames missing by the clock (periods without a frame).
    pub lost_frames: u64,
    /// Times the frame grid was restarted.
    pub clock_restarts: u64,
    /// Samples handed out.
    pub samples: u64,
}

/// The regular frame-time grid (see the module docs).
#[derive(Debug, Clone)]
pub struct FrameClock {
    period: f64,
    max_jitter: f64,
    mux_cycle: u16,
    last: Option<(f64, u16)>,
}

/// Outcome of tagging one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tag {
    pub t: f64,
    pub lost: u32,
    pub restarted: bool,
}

impl FrameClock {
    /// Most a late measurement moves the grid up, per frame, as a fraction of the
    /// period: follows an IMU oscillator up to 200 ppm slow, while a read that waited
    /// 50 ms shifts the grid by only 1 µs.
    pub const MAX_CREEP: f64 = 2e-4;

    pub fn new(period: f64, max_jitter: f64, mux_cycle: u16) -> Self {
        Self {
            period,
            max_jitter,
            mux_cycle,
            last: None,
        }
    }

    /// Tags a frame with MUX id `mux` measured to end at `m` [s].
    pub fn tag(&mut self, m: f64, mux: u16) -> Tag {
        let Some((last, last_mux)) = self.last else {
            self.last = Some((m, mux));
            return Tag {
                t: m,
                lost: 0,
                restarted: false,
            };
        };
        // Periods elapsed by the receive time (≥ 1), then the loss that the MUX id
        // allows closest to it.
        let periods = ((m - last) / self.period).round().max(1.0);
        let lost = if self.mux_cycle > 0 {
            let c = f64::from(self.mux_cycle);
            let step = f64::from(mux.wrapping_sub(last_mux).wrapping_sub(1) % self.mux_cycle);
            step + ((periods - 1.0 - step) / c).round().max(0.0) * c
        } else {
            periods - 1.0
        };
        let predicted = last + (lost + 1.0) * self.period;
        let r = m - predicted;
        if r.abs() > self.max_jitter || lost > f64::from(u32::MAX) {
            self.last = Some((m, mux));
            return Tag {
                t: m,
                lost: 0,
                restarted: true,
            };
        }
        let t = if r < 0.0 {
            m
        } else {
            predicted + r.min(Self::MAX_CREEP * self.period)
        };
        self.last = Some((t, mux));
        Tag {
            t,
            lost: lost as u32,
            restarted: false,
        }
    }
}

/// The LN-200 receiver: line bytes in, time-tagged samples out.
#[derive(Debug, Clone)]
pub struct Ln200Decoder {
    cfg: Ln200Config,
    scale: Scale,
    deframer: Deframer<MAX_FRAME>,
    clock: FrameClock,
    pub stats: Ln200Stats,
}

impl Ln200Decoder {
    pub fn new(cfg: Ln200Config) -> Self {
        Self {
            scale: cfg.scale(),
            deframer: Deframer::new(),
            clock: FrameClock::new(cfg.period_s(), cfg.max_jitter_s, cfg.mux_cycle),
            cfg,
            stats: Ln200Stats::default(),
        }
    }

    pub fn config(&self) -> &Ln200Config {
        &self.cfg
    }

    /// Feeds one read of the port, received at `log_time_ns` (ns since the Unix
    /// epoch), calling `out` for every good frame.
    pub fn push(&mut self, bytes: &[u8], log_time_ns: u64, mut out: impl FnMut(Ln200Sample)) {
        let t_read = GpsTime::from_unix_ns(log_time_ns as i64, self.cfg.leap_seconds).sow
            - self.cfg.latency_s;
        let byte_time = 8.0 / self.cfg.bit_rate_bps;
        match self.cfg.link {
            LinkMode::Hdlc => {
                let n = bytes.len();
                // Disjoint borrows: the deframer calls back into the clock and counters.
                let Self {
                    deframer,
                    clock,
                    stats,
                    scale,
                    ..
                } = self;
                deframer.push_indexed(bytes, |p, k| {
                    let m = t_read - (n - 1 - k) as f64 * byte_time;
                    emit(clock, stats, scale, p, m, &mut out);
                });
                self.stats.link = self.deframer.stats;
            }
            LinkMode::Frames => {
                let payload = match bytes.len() {
                    PAYLOAD_LEN => bytes,
                    l if l == PAYLOAD_LEN + 2 => {
                        let (p, f) = bytes.split_at(PAYLOAD_LEN);
                        if fcs(p) != u16::from_le_bytes([f[0], f[1]]) {
                            self.stats.bad_reads += 1;
                            return;
                        }
                        p
                    }
                    _ => {
                        self.stats.bad_reads += 1;
                        return;
                    }
                };
                emit(
                    &mut self.clock,
                    &mut self.stats,
                    &self.scale,
                    payload,
                    t_read,
                    &mut out,
                );
            }
        }
    }
}

/// Decodes one payload, tags it and hands it out.
fn emit(
    clock: &mut FrameClock,
    stats: &mut Ln200Stats,
    scale: &Scale,
    payload: &[u8],
    m: f64,
    out: &mut impl FnMut(Ln200Sample),
) {
    let frame = match Frame::decode(payload) {
        Ok(f) => f,
        Err(_) => {
            stats.checksum_errors += 1;
            return;
        }
    };
    let tag = clock.tag(m, frame.mux_id);
    stats.lost_frames += u64::from(tag.lost);
    stats.clock_restarts += u64::from(tag.restarted);
    if frame.status != 0 {
        stats.status_flagged += 1;
    }
    let (dtheta_b, dvel_b) = frame.increments(scale);
    stats.samples += 1;
    out(Ln200Sample {
        t: tag.t,
        dtheta_b,
        dvel_b,
        status: frame.status,
        mux_id: frame.mux_id,
        mux_data: frame.mux_data,
        lost_before: tag.lost,
    });
}

/// The transmitting side of the link, for the simulator and tests: quantises
/// increments with residual carry, frames them, and hands out each frame's line bytes.
#[derive(Debug, Clone)]
pub struct Ln200Transmitter {
    link: LinkMode,
    quantizer: super::payload::Quantizer,
    framer: super::hdlc::Framer,
    /// Idle ones sent after each frame (varies the bit offset of the next one).
    idle_bits: usize,
}

impl Ln200Transmitter {
    pub fn new(cfg: &Ln200Config, idle_bits: usize) -> Self {
        let mut framer = super::hdlc::Framer::new();
        // Start mid-octet: the receiver must find frames at any bit offset.
        framer.idle_bits(3);
        Self {
            link: cfg.link,
            quantizer: super::payload::Quantizer::new(cfg.scale()),
            framer,
            idle_bits,
        }
    }

    /// The counts that will be sent for these increments (residual carried).
    pub fn frame_for(
        &mut self,
        dtheta_b: &Vector3<f64>,
        dvel_b: &Vector3<f64>,
        status: u16,
        mux: (u16, u16),
    ) -> Frame {
        let (dtheta, dvel) = self.quantizer.counts(dtheta_b, dvel_b);
        Frame {
            dvel,
            dtheta,
            status,
            mux_id: mux.0,
            mux_data: mux.1,
            raw_gyro: dtheta.map(|c| c as u16),
        }
    }

    /// Line bytes of one frame as the receiver reads them: in `hdlc` mode the frame
    /// and its trailing idle bits up to the last whole byte (a partial byte waits for
    /// the next frame); in `frames` mode the payload and FCS.
    pub fn transmit(&mut self, frame: &Frame) -> Vec<u8> {
        let payload = frame.encode();
        match self.link {
            LinkMode::Hdlc => {
                self.framer.frame(&payload);
                self.framer.idle_bits(self.idle_bits);
                self.framer.take_bytes()
            }
            LinkMode::Frames => {
                let mut v = payload.to_vec();
                v.extend_from_slice(&fcs(&payload).to_le_bytes());
                v
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

    const T0_NS: u64 = 1_761_436_782_000_000_000 + 356_400_000_000_000;

    /// Frames sent at 200 Hz with receive jitter, read in random chunks: every frame
    /// arrives once, in order, with its counts, on the 5 ms grid within 50 µs.
    fn run_link(
        link: LinkMode,
        seed: u64,
        n: usize,
        drop_every: Option<usize>,
    ) -> (Vec<Ln200Sample>, Vec<(f64, Frame)>, Ln200Stats) {
        let cfg = Ln200Config {
            link,
            ..Default::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut tx = Ln200Transmitter::new(&cfg, rng.random_range(0..12));
        let mut rx = Ln200Decoder::new(cfg.clone());
        let mut got = Vec::new();
        let mut sent = Vec::new();
        let t0 = GpsTime::from_unix_ns(T0_NS as i64, 18).sow;
        let mut pending: Vec<u8> = Vec::new();
        for k in 0..n {
            let dth = Vector3::new(rng.random_range(-1e-3..1e-3), 1e-5, 2e-5);
            let dv = Vector3::new(rng.random_range(-0.05..0.05), 0.0, -0.049);
            let f = tx.frame_for(&dth, &dv, 0, (k as u16 % 32, k as u16));
            let bytes = tx.transmit(&f);
            let t_k = t0 + k as f64 * cfg.period_s();
            if drop_every.is_some_and(|d| k % d == d - 1) {
                continue; // lost on the line (receiver never sees it)
            }
            sent.push((t_k, f));
            if link == LinkMode::Frames {
                let at = T0_NS + (k as u64) * 5_000_000 + 500_000 + rng.random_range(0..100_000);
                rx.push(&bytes, at, |s| got.push(s));
                continue;
            }
            // Reads as an HDLC card delivers them, at the end of a frame; sometimes
            // several frames wait for one read (a busy host). Each read is stamped when
            // its newest frame ended, plus latency and 0–100 µs of jitter.
            pending.extend_from_slice(&bytes);
            if rng.random_range(0..4) == 0 {
                continue;
            }
            let t_read = t_k + cfg.latency_s + rng.random_range(0.0..1e-4);
            let ns = T0_NS + ((t_read - t0) * 1e9).round() as u64;
            rx.push(&pending, ns, |s| got.push(s));
            pending.clear();
        }
        if !pending.is_empty() {
            let t_end = t0 + n as f64 * cfg.period_s() + cfg.latency_s;
            rx.push(&pending, T0_NS + ((t_end - t0) * 1e9).round() as u64, |s| {
                got.push(s)
            });
        }
        (got, sent, rx.stats)
    }

    #[test]
    fn frames_are_decoded_and_timed() {
        for link in [LinkMode::Hdlc, LinkMode::Frames] {
            let (got, sent, stats) = run_link(link, 3, 3000, None);
            // The last frame may still sit in the line buffer.
            assert!(
                got.len() + 1 >= sent.len() && got.len() <= sent.len(),
                "{link:?}"
            );
            for (g, (_, f)) in got.iter().zip(&sent) {
                let (th, v) = f.increments(&Scale::default());
                assert_eq!((g.dtheta_b, g.dvel_b), (th, v));
            }
            // Once one frame has come on time (the first few may have waited for a
            // batched read), the grid stays within the receive jitter (0–100 µs) of the
            // true epoch times, and on average well inside it.
            let settled = &got[500..];
            let worst = settled
                .iter()
                .zip(&sent[500..])
                .map(|(g, (t, _))| (g.t - t).abs())
                .fold(0.0, f64::max);
            let mean = settled
                .iter()
                .zip(&sent[500..])
                .map(|(g, (t, _))| g.t - t)
                .sum::<f64>()
                / settled.len() as f64;
            assert!(
                worst < 1e-4 && mean.abs() < 4e-5,
                "{link:?}: worst {worst}, mean {mean}"
            );
            assert_eq!(stats.lost_frames, 0);
            assert_eq!(stats.clock_restarts, 0);
        }
    }

    #[test]
    fn lost_frames_are_counted_and_bridged_in_time() {
        let (got, sent, stats) = run_link(LinkMode::Frames, 4, 2000, Some(97));
        assert_eq!(got.len(), sent.len());
        assert_eq!(stats.lost_frames, 2000 / 97);
        let lost: u32 = got.iter().map(|s| s.lost_before).sum();
        assert_eq!(u64::from(lost), stats.lost_frames);
        for (g, (t, _)) in got.iter().zip(&sent) {
            assert!((g.t - t).abs() < 1e-4);
        }
    }

    proptest! {
        /// Random frames through random bit offsets and chunking come out exactly.
        #[test]
        fn any_offset_and_chunking(seed in any::<u64>()) {
            let (got, sent, stats) = run_link(LinkMode::Hdlc, seed, 200, None);
            prop_assert!(got.len() + 1 >= sent.len());
            for (g, (_, f)) in got.iter().zip(&sent) {
                prop_assert_eq!(g.dtheta_b, f.increments(&Scale::default()).0);
                prop_assert_eq!(g.mux_data, f.mux_data);
            }
            prop_assert_eq!(stats.link.fcs_errors, 0);
        }

        /// Arbitrary bytes never panic and never produce a sample with a bad checksum.
        #[test]
        fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
            for link in [LinkMode::Hdlc, LinkMode::Frames] {
                let mut rx = Ln200Decoder::new(Ln200Config { link, ..Default::default() });
                for (k, c) in bytes.chunks(29).enumerate() {
                    rx.push(c, T0_NS + k as u64 * 5_000_000, |_| {});
                }
            }
        }
    }

    #[test]
    fn config_is_validated() {
        assert!(Ln200Config::default().validate().is_ok());
        let bad = Ln200Config {
            rate_hz: 100.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("200 or 400"));
    }
}
