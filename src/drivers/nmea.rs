//! NMEA 0183 GNSS receiver stream: GGA, RMC, GST and VTG, grouped into epochs.
//!
//! # Framing
//!
//! [`NmeaDecoder::push`] takes raw bytes in any chunking. A sentence runs from `$` to
//! the first CR or LF; it must end in `*hh`, the XOR of the bytes between `$` and `*`
//! in two hex digits. The line buffer is fixed at [`MAX_SENTENCE`] bytes (the `nmea`
//! crate's 102: NMEA's 82-character limit is broken by real receivers, e.g. 91-char
//! GGA with high-precision coordinates). Bytes outside a sentence are garbage and are
//! skipped; a `$` always starts a new sentence, so the decoder resynchronises at the
//! next `$` after garbage, binary noise, a truncated sentence (cut by a new `$` or a
//! non-printable byte) or an overlong one. Every rejected sentence is counted in
//! [`NmeaStats`]; nothing allocates after construction and nothing panics.
//!
//! Field parsing is the `nmea` crate's (its per-sentence `parse_gga`, `parse_rmc`,
//! `parse_gst`, `parse_vtg`); the checksum and address checks are done here first so
//! that each failure is counted under its own name.
//!
//! # Epochs
//!
//! Sentences with the same UTC time of day (GGA, RMC, GST carry it; VTG does not and
//! joins the epoch being assembled) form one [`NmeaEpoch`]. An epoch is emitted as soon
//! as every sentence type in [`NmeaDecoderConfig::expect`] has arrived — so the latency
//! is the receiver's own, not one period more — or, when one is missing, as soon as a
//! sentence with another time arrives (or on [`NmeaDecoder::flush`]).
//!
//! The UTC date comes from RMC; an epoch without RMC takes the last RMC date (moved
//! on by a day when the time of day jumps back by more than 12 h, i.e. at midnight),
//! else [`NmeaDecoderConfig::date`]. GPS week and seconds of week follow from
//! [`GpsTime::from_utc`] with the configured leap seconds (GPS − UTC).
//!
//! Units: the epoch holds SI values (radians, metres, m/s); knots and degrees stay in
//! this file.

use crate::earth::Geodetic;
use crate::gpstime::GpsTime;
use crate::measurement::GnssFix;
use chrono::{NaiveDate, NaiveTime, Timelike};
use nalgebra::Vector3;
use nmea::sentences::FixType;

/// Longest sentence accepted, `$` to the last checksum digit.
pub const MAX_SENTENCE: usize = nmea::SENTENCE_MAX_LEN;
/// One knot [m/s] (1852 m per hour).
pub const KNOT_MPS: f64 = 1852.0 / 3600.0;

/// A set of sentence types.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct SentenceSet(u8);

impl SentenceSet {
    pub const NONE: SentenceSet = SentenceSet(0);
    pub const GGA: SentenceSet = SentenceSet(1);
    pub const RMC: SentenceSet = SentenceSet(2);
    pub const GST: SentenceSet = SentenceSet(4);
    pub const VTG: SentenceSet = SentenceSet(8);
    pub const ALL: SentenceSet = SentenceSet(15);

    pub const fn union(self, other: SentenceSet) -> SentenceSet {
        SentenceSet(self.0 | other.0)
    }

    pub const fn contains(self, other: SentenceSet) -> bool {
        self.0 & other.0 == other.0
    }

    pub fn insert(&mut self, other: SentenceSet) {
        self.0 |= other.0;
    }
}

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmeaDecoderConfig {
    /// The sentence types the receiver is configured to send each epoch; an epoch is
    /// emitted as soon as all of them have arrived.
    pub expect: SentenceSet,
    /// GPS − UTC [s] (18 since 2017-01-01).
    pub leap_seconds: i32,
    /// UTC date to use until the first RMC gives one.
    pub date: Option<NaiveDate>,
}

impl Default for NmeaDecoderConfig {
    fn default() -> Self {
        Self {
            expect: SentenceSet::ALL,
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
            date: None,
        }
    }
}

/// GST pseudorange noise statistics [m, rad].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GstSigma {
    /// RMS of the pseudorange residuals [m].
    pub rms_m: Option<f64>,
    /// 1σ of the error ellipse's semi-major and semi-minor axes [m].
    pub semi_major_m: Option<f64>,
    pub semi_minor_m: Option<f64>,
    /// Orientation of the semi-major axis, clockwise from true north [rad].
    pub orientation_rad: Option<f64>,
    /// 1σ latitude (north), longitude (east) and altitude errors [m].
    pub lat_m: Option<f64>,
    pub lon_m: Option<f64>,
    pub alt_m: Option<f64>,
}

/// All that one receiver epoch reported, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmeaEpoch {
    /// UTC time of day of the fix.
    pub utc_time: NaiveTime,
    /// UTC date (RMC, carried, or configured).
    pub utc_date: Option<NaiveDate>,
    /// GPS time of validity, when the date is known.
    pub gps: Option<GpsTime>,
    /// Receive time of the last sentence of the epoch [ns since the Unix epoch].
    pub rx_unix_ns: i64,
    /// Sentence types that contributed.
    pub sentences: SentenceSet,
    /// Talker id of the first sentence (`GP`, `GN`, …).
    pub talker: [u8; 2],
    /// GGA fix quality 0–8 (0 invalid, 1 GPS, 2 DGPS, 3 PPS, 4 RTK fixed,
    /// 5 RTK float, 6 dead reckoning, 7 manual, 8 simulator).
    pub quality: Option<u8>,
    /// RMC status: `Some(true)` for A/D, `Some(false)` for V.
    pub rmc_valid: Option<bool>,
    /// Geodetic latitude and longitude [rad] (GGA, else RMC).
    pub lat_rad: Option<f64>,
    pub lon_rad: Option<f64>,
    /// Altitude above mean sea level and geoid separation (geoid above ellipsoid) [m].
    pub alt_msl_m: Option<f64>,
    pub geoid_sep_m: Option<f64>,
    /// Satellites used.
    pub satellites: Option<u32>,
    pub hdop: Option<f64>,
    pub gst: Option<GstSigma>,
    /// Speed over ground [m/s] and course over ground, clockwise from true north
    /// [rad] (RMC, else VTG).
    pub sog_mps: Option<f64>,
    pub cog_rad: Option<f64>,
}

impl NmeaEpoch {
    fn new(utc_time: NaiveTime, rx_unix_ns: i64, talker: [u8; 2]) -> Self {
        Self {
            utc_time,
            utc_date: None,
            gps: None,
            rx_unix_ns,
            sentences: SentenceSet::NONE,
            talker,
            quality: None,
            rmc_valid: None,
            lat_rad: None,
            lon_rad: None,
            alt_msl_m: None,
            geoid_sep_m: None,
            satellites: None,
            hdop: None,
            gst: None,
            sog_mps: None,
            cog_rad: None,
        }
    }

    /// Ellipsoidal height = MSL altitude + geoid separation [m].
    pub fn height_m(&self) -> Option<f64> {
        Some(self.alt_msl_m? + self.geoid_sep_m?)
    }

    /// Whether the receiver claims a position (quality ≥ 1 with a position, and RMC
    /// not saying V).
    pub fn has_fix(&self) -> bool {
        matches!(self.quality, Some(q) if q > 0)
            && self.lat_rad.is_some()
            && self.rmc_valid != Some(false)
    }

    /// The fix for the filter, or why there is none: see [`FixPolicy`].
    pub fn fix(&self, p: &FixPolicy) -> Result<GnssFix, FixRejection> {
        let gps = self.gps.ok_or(FixRejection::NoDate)?;
        let q = self.quality.ok_or(FixRejection::NoGga)?;
        if !p.accept_quality(q) {
            return Err(FixRejection::Quality(q));
        }
        if self.rmc_valid == Some(false) {
            return Err(FixRejection::RmcInvalid);
        }
        let (lat, lon) = match (self.lat_rad, self.lon_rad) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err(FixRejection::NoPosition),
        };
        let alt = self.alt_msl_m.ok_or(FixRejection::NoPosition)?;
        let sep = self
            .geoid_sep_m
            .or(p.default_geoid_sep_m)
            .ok_or(FixRejection::NoGeoidSeparation)?;
        let sats = self.satellites.unwrap_or(0);
        if sats < p.min_satellites {
            return Err(FixRejection::TooFewSatellites(sats));
        }
        let hdop = self.hdop.filter(|h| h.is_finite() && *h > 0.0);
        if let Some(h) = hdop
            && h > p.max_hdop
        {
            return Err(FixRejection::HdopTooHigh(h));
        }
        let from_gst = self.gst.and_then(|g| Some((g.lat_m?, g.lon_m?, g.alt_m?)));
        let sigma_ned = match (from_gst, hdop) {
            (Some((n, e, d)), _) if p.use_gst => Vector3::new(n, e, d) * p.gst_scale,
            (_, Some(h)) => {
                let s_h = h * p.uere_m / std::f64::consts::SQRT_2;
                Vector3::new(s_h, s_h, p.vdop_per_hdop * h * p.uere_m)
            }
            _ => return Err(FixRejection::NoAccuracy),
        }
        .map(|s| s.max(p.sigma_floor_m));
        let mut fix = GnssFix::position(gps.sow, Geodetic::new(lat, lon, alt + sep), sigma_ned);
        if p.use_velocity
            && let (Some(sog), Some(cog)) = (self.sog_mps, self.cog_rad)
        {
            let s_vh = (hdop.unwrap_or(1.0) * p.velocity_uere_mps / std::f64::consts::SQRT_2)
                .max(p.sigma_v_floor_mps);
            let (v_h, s_vh) = if sog >= p.min_speed_for_course_mps {
                let (s, c) = cog.sin_cos();
                (Vector3::new(sog * c, sog * s, 0.0), s_vh)
            } else {
                // Too slow for a meaningful course: |v_h| is below the threshold.
                (Vector3::zeros(), s_vh.max(p.min_speed_for_course_mps))
            };
            fix.v_n = Some(v_h);
            fix.sigma_v_ned = Vector3::new(s_vh, s_vh, p.sigma_v_down_mps);
        }
        Ok(fix)
    }

    /// [`NmeaEpoch::fix`] without the reason.
    pub fn to_gnss_fix(&self, p: &FixPolicy) -> Option<GnssFix> {
        self.fix(p).ok()
    }
}

/// Why an epoch gave no fix.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FixRejection {
    #[error("no UTC date yet (no RMC and none configured)")]
    NoDate,
    #[error("no GGA in the epoch")]
    NoGga,
    #[error("fix quality {0} not accepted")]
    Quality(u8),
    #[error("RMC status V (invalid)")]
    RmcInvalid,
    #[error("position fields empty")]
    NoPosition,
    #[error("no geoid separation and no default")]
    NoGeoidSeparation,
    #[error("{0} satellites, fewer than the minimum")]
    TooFewSatellites(u32),
    #[error("HDOP {0} above the maximum")]
    HdopTooHigh(f64),
    #[error("neither GST nor HDOP: accuracy unknown")]
    NoAccuracy,
}

/// How an [`NmeaEpoch`] becomes a [`GnssFix`].
///
/// * No fix for quality 0 (or any quality not accepted: by default 6 dead
///   reckoning, 7 manual, 8 simulator are refused), RMC status V, or empty position.
/// * Degraded fixes: refused below `min_satellites` (default 5: four satellites leave
///   no redundancy, so a single bad range goes undetected) or above `max_hdop`
///   (default 4); between nominal and those limits they are used with their honest,
///   larger σ — the receiver's GST when present, else HDOP × UERE.
/// * σ from GST: north = latitude σ, east = longitude σ, down = altitude σ, times
///   `gst_scale`. Without GST: σ_N = σ_E = HDOP·UERE/√2 (HDOP·UERE is the horizontal
///   *radial* RMS), σ_D = `vdop_per_hdop`·HDOP·UERE. Both floored at `sigma_floor_m`.
/// * Velocity (with `use_velocity`, from speed and course over ground): horizontal
///   v = SOG·(cos COG, sin COG), σ per axis = HDOP·`velocity_uere_mps`/√2 (floored at
///   `sigma_v_floor_mps`); below `min_speed_for_course_mps` the course is noise, so
///   v_h = 0 with σ ≥ that speed. NMEA has no vertical velocity: v_D is reported as 0
///   with σ `sigma_v_down_mps` (default 2 m/s, more than a van climbs or descends on a
///   steep road at speed). That keeps the filter's single 3-D velocity update and its
///   χ² gate while making the down row carry no information next to the INS; `None`
///   would throw away the good horizontal velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixPolicy {
    pub min_satellites: u32,
    pub max_hdop: f64,
    /// Accept quality 3 (PPS) and 4/5 (RTK) besides 1 and 2.
    pub accept_rtk_and_pps: bool,
    pub use_gst: bool,
    pub gst_scale: f64,
    /// User equivalent range error [m], for σ from HDOP.
    pub uere_m: f64,
    pub vdop_per_hdop: f64,
    pub sigma_floor_m: f64,
    /// Used when GGA has no geoid separation; `None` refuses such fixes.
    pub default_geoid_sep_m: Option<f64>,
    pub use_velocity: bool,
    pub velocity_uere_mps: f64,
    pub sigma_v_floor_mps: f64,
    pub min_speed_for_course_mps: f64,
    pub sigma_v_down_mps: f64,
}

impl Default for FixPolicy {
    fn default() -> Self {
        Self {
            min_satellites: 5,
            max_hdop: 4.0,
            accept_rtk_and_pps: true,
            use_gst: true,
            gst_scale: 1.0,
            uere_m: 1.0,
            vdop_per_hdop: 1.6,
            sigma_floor_m: 0.01,
            default_geoid_sep_m: None,
            use_velocity: true,
            velocity_uere_mps: 0.1,
            sigma_v_floor_mps: 0.01,
            min_speed_for_course_mps: 0.3,
            sigma_v_down_mps: 2.0,
        }
    }
}

impl FixPolicy {
    fn accept_quality(&self, q: u8) -> bool {
        match q {
            1 | 2 => true,
            3..=5 => self.accept_rtk_and_pps,
            _ => false,
        }
    }
}

/// True when a fix at `t` does not come after the previous one at `last` [s of week]:
/// a repeated or stale epoch. A step back of more than half a week is the week
/// rolling over, not a stale fix.
pub fn not_after(t: f64, last: f64) -> bool {
    t <= last && last - t < 0.5 * crate::gpstime::SECONDS_PER_WEEK
}

/// Counters of an [`NmeaDecoder`]; every byte that is not part of an accepted
/// sentence shows up in one of them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NmeaStats {
    /// GGA, RMC, GST, VTG sentences parsed and used.
    pub sentences_ok: u64,
    /// Sentences whose checksum did not match.
    pub checksum_errors: u64,
    /// Sentences with a good checksum (or none) that could not be parsed.
    pub malformed: u64,
    /// Well-formed sentences of other types (GSA, GSV, proprietary …), ignored.
    pub unknown_types: u64,
    /// Sentences longer than [`MAX_SENTENCE`], dropped up to the next `$`.
    pub overlong: u64,
    /// Sentences cut short by a new `$` or a non-printable byte.
    pub truncated: u64,
    /// Bytes outside any sentence (line ends excepted).
    pub garbage_bytes: u64,
    /// Timed sentences with an empty time field (cannot be grouped), dropped.
    pub untimed: u64,
    /// A sentence type arriving twice in one epoch (the later one wins).
    pub repeated: u64,
    /// VTG with no epoch being assembled (include VTG in `expect` if it is sent).
    pub orphan_vtg: u64,
    /// Epochs emitted.
    pub epochs: u64,
    /// Epochs emitted without a fix ([`NmeaEpoch::has_fix`] false).
    pub epochs_without_fix: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Framing {
    Idle,
    Sentence,
    /// Overlong sentence: drop everything up to the next `$` or line end.
    Skip,
}

/// The NMEA stream decoder.
#[derive(Debug, Clone)]
pub struct NmeaDecoder {
    pub cfg: NmeaDecoderConfig,
    buf: [u8; MAX_SENTENCE],
    len: usize,
    framing: Framing,
    pending: Option<NmeaEpoch>,
    /// Date and time of day of the last emitted epoch with a date.
    last_date: Option<(NaiveDate, NaiveTime)>,
    pub stats: NmeaStats,
}

enum Parsed {
    Gga(nmea::sentences::GgaData),
    Rmc(nmea::sentences::RmcData),
    Gst(nmea::sentences::GstData),
    Vtg(nmea::sentences::VtgData),
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'A'..=b'F' => Some(c - b'A' + 10),
        b'a'..=b'f' => Some(c - b'a' + 10),
        _ => None,
    }
}

fn fix_quality(f: FixType) -> u8 {
    match f {
        FixType::Invalid => 0,
        FixType::Gps => 1,
        FixType::DGps => 2,
        FixType::Pps => 3,
        FixType::Rtk => 4,
        FixType::FloatRtk => 5,
        FixType::Estimated => 6,
        FixType::Manual => 7,
        FixType::Simulation => 8,
    }
}

fn finite(x: Option<f32>) -> Option<f64> {
    x.map(f64::from).filter(|v| v.is_finite())
}

/// Latitude and longitude [deg] to radians, both or neither: the `nmea` crate accepts
/// any minutes (`9975.0,N` is 100.25°, `nan` parses), which is no position.
fn lat_lon_rad(lat: Option<f64>, lon: Option<f64>) -> (Option<f64>, Option<f64>) {
    match (lat, lon) {
        (Some(a), Some(b)) if a.abs() <= 90.0 && b.abs() <= 180.0 => {
            (Some(a.to_radians()), Some(b.to_radians()))
        }
        _ => (None, None),
    }
}

impl Default for NmeaDecoder {
    fn default() -> Self {
        Self::new(NmeaDecoderConfig::default())
    }
}

impl NmeaDecoder {
    pub fn new(cfg: NmeaDecoderConfig) -> Self {
        Self {
            cfg,
            buf: [0; MAX_SENTENCE],
            len: 0,
            framing: Framing::Idle,
            pending: None,
            last_date: None,
            stats: NmeaStats::default(),
        }
    }

    /// Feeds bytes received at `log_time_ns` [ns since the Unix epoch]; calls
    /// `on_epoch` for every epoch completed by them.
    pub fn push(&mut self, log_time_ns: i64, bytes: &[u8], mut on_epoch: impl FnMut(NmeaEpoch)) {
        for &b in bytes {
            match (b, self.framing) {
                (b'$', f) => {
                    if f == Framing::Sentence && self.len > 0 {
                        self.stats.truncated += 1;
                    }
                    self.buf[0] = b'$';
                    self.len = 1;
                    self.framing = Framing::Sentence;
                }
                (b'\r' | b'\n', Framing::Sentence) => {
                    self.framing = Framing::Idle;
                    let n = self.len;
                    self.len = 0;
                    self.sentence(n, log_time_ns, &mut on_epoch);
                }
                (b'\r' | b'\n', Framing::Skip) => self.framing = Framing::Idle,
                (b'\r' | b'\n', Framing::Idle) => {} // line ends, also the LF of CRLF
                (_, Framing::Idle) => self.stats.garbage_bytes += 1,
                (_, Framing::Skip) => {}
                (0x20..=0x7E, Framing::Sentence) => {
                    if self.len < MAX_SENTENCE {
                        self.buf[self.len] = b;
                        self.len += 1;
                    } else {
                        self.stats.overlong += 1;
                        self.len = 0;
                        self.framing = Framing::Skip;
                    }
                }
                (_, Framing::Sentence) => {
                    self.stats.truncated += 1;
                    self.stats.garbage_bytes += 1;
                    self.len = 0;
                    self.framing = Framing::Idle;
                }
            }
        }
    }

    /// Emits the epoch being assembled, if any (end of stream, or a timeout).
    pub fn flush(&mut self, mut on_epoch: impl FnMut(NmeaEpoch)) {
        if let Some(e) = self.pending.take() {
            on_epoch(self.finish(e));
        }
    }

    /// Checks and parses `buf[..n]` (`$` … `*hh`).
    fn sentence(&mut self, n: usize, rx: i64, on_epoch: &mut impl FnMut(NmeaEpoch)) {
        let s = &self.buf[..n];
        // `$`, address, `*hh` at least.
        let star = s.iter().position(|&c| c == b'*');
        let Some(star) = star.filter(|&i| i + 3 == n && i >= 6) else {
            self.stats.malformed += 1;
            return;
        };
        let (Some(h), Some(l)) = (hex_digit(s[star + 1]), hex_digit(s[star + 2])) else {
            self.stats.malformed += 1;
            return;
        };
        let sum = s[1..star].iter().fold(0u8, |a, &c| a ^ c);
        if sum != (h << 4 | l) {
            self.stats.checksum_errors += 1;
            return;
        }
        let comma = s.iter().position(|&c| c == b',').unwrap_or(star);
        let address = &s[1..comma];
        let kind = match address {
            [_, _, b'G', b'G', b'A'] => SentenceSet::GGA,
            [_, _, b'R', b'M', b'C'] => SentenceSet::RMC,
            [_, _, b'G', b'S', b'T'] => SentenceSet::GST,
            [_, _, b'V', b'T', b'G'] => SentenceSet::VTG,
            _ => {
                self.stats.unknown_types += 1;
                return;
            }
        };
        let talker = [s[1], s[2]];
        let parsed = std::str::from_utf8(s)
            .ok()
            .and_then(|text| nmea::parse_nmea_sentence(text).ok())
            .and_then(|ns| match kind {
                SentenceSet::GGA => nmea::sentences::parse_gga(ns).ok().map(Parsed::Gga),
                SentenceSet::RMC => nmea::sentences::parse_rmc(ns).ok().map(Parsed::Rmc),
                SentenceSet::GST => nmea::sentences::parse_gst(ns).ok().map(Parsed::Gst),
                _ => nmea::sentences::parse_vtg(ns).ok().map(Parsed::Vtg),
            });
        let Some(parsed) = parsed else {
            self.stats.malformed += 1;
            return;
        };
        let time = match &parsed {
            Parsed::Gga(g) => g.fix_time,
            Parsed::Rmc(r) => r.fix_time,
            Parsed::Gst(g) => g.time,
            Parsed::Vtg(_) => None,
        };
        match (time, kind) {
            (None, SentenceSet::VTG) => {
                if self
                    .pending
                    .is_none_or(|p| p.sentences.contains(SentenceSet::VTG))
                {
                    self.stats.orphan_vtg += 1;
                    return;
                }
            }
            (None, _) => {
                self.stats.untimed += 1;
                return;
            }
            (Some(t), _) => {
                if let Some(p) = self.pending
                    && p.utc_time != t
                {
                    self.pending = None;
                    let e = self.finish(p);
                    on_epoch(e);
                }
                if self.pending.is_none() {
                    self.pending = Some(NmeaEpoch::new(t, rx, talker));
                }
            }
        }
        self.stats.sentences_ok += 1;
        let Some(mut e) = self.pending.take() else {
            return;
        };
        if e.sentences.contains(kind) {
            self.stats.repeated += 1;
        }
        e.sentences.insert(kind);
        e.rx_unix_ns = rx;
        match parsed {
            Parsed::Gga(g) => {
                e.quality = g.fix_type.map(fix_quality);
                (e.lat_rad, e.lon_rad) = lat_lon_rad(g.latitude, g.longitude);
                e.alt_msl_m = finite(g.altitude);
                e.geoid_sep_m = finite(g.geoid_separation);
                e.satellites = g.fix_satellites;
                e.hdop = finite(g.hdop);
            }
            Parsed::Rmc(r) => {
                e.rmc_valid =
                    Some(r.status_of_fix != nmea::sentences::rmc::RmcStatusOfFix::Invalid);
                if r.fix_date.is_some() {
                    e.utc_date = r.fix_date;
                }
                if e.lat_rad.is_none() {
                    (e.lat_rad, e.lon_rad) = lat_lon_rad(r.lat, r.lon);
                }
                e.sog_mps = finite(r.speed_over_ground).map(|v| v * KNOT_MPS);
                e.cog_rad = finite(r.true_course).map(|c| c.to_radians());
            }
            Parsed::Gst(g) => {
                e.gst = Some(GstSigma {
                    rms_m: finite(g.rms_sd),
                    semi_major_m: finite(g.ellipse_semi_major_sd),
                    semi_minor_m: finite(g.ellipse_semi_minor_sd),
                    orientation_rad: finite(g.err_ellipse_orientation).map(f64::to_radians),
                    lat_m: finite(g.lat_sd),
                    lon_m: finite(g.long_sd),
                    alt_m: finite(g.alt_sd),
                });
            }
            Parsed::Vtg(v) => {
                if e.sog_mps.is_none() {
                    e.sog_mps = finite(v.speed_over_ground).map(|s| s * KNOT_MPS);
                    e.cog_rad = finite(v.true_course).map(|c| c.to_radians());
                }
            }
        }
        if e.sentences.contains(self.cfg.expect) {
            let e = self.finish(e);
            on_epoch(e);
        } else {
            self.pending = Some(e);
        }
    }

    /// Dates the epoch, converts to GPS time, counts it.
    fn finish(&mut self, mut e: NmeaEpoch) -> NmeaEpoch {
        let date = match (e.utc_date, self.last_date) {
            (Some(d), _) => Some(d),
            (None, Some((d, t))) => {
                let back = i64::from(t.num_seconds_from_midnight())
                    - i64::from(e.utc_time.num_seconds_from_midnight());
                Some(if back > 43_200 {
                    d.succ_opt().unwrap_or(d)
                } else {
                    d
                })
            }
            (None, None) => self.cfg.date,
        };
        if let Some(d) = date {
            self.last_date = Some((d, e.utc_time));
            e.utc_date = Some(d);
            e.gps = Some(GpsTime::from_utc(d, e.utc_time, self.cfg.leap_seconds));
        }
        self.stats.epochs += 1;
        if !e.has_fix() {
            self.stats.epochs_without_fix += 1;
        }
        e
    }
}

/// Appends `*hh\r\n` to a sentence body that starts with `$`: the NMEA checksum, XOR
/// of the bytes between `$` and `*`. The `nmea` crate only parses, so the simulator's
/// formatter is ours; this is its last step.
pub fn finish_sentence(sentence: &mut String) {
    let sum = sentence.bytes().skip(1).fold(0u8, |a, c| a ^ c);
    sentence.push_str(&format!("*{sum:02X}\r\n"));
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The checksum computed independently of the decoder (a plain loop over chars).
    fn with_checksum(body: &str) -> String {
        let mut x = 0u8;
        for ch in body.chars().skip(1) {
            x ^= ch as u8;
        }
        format!("{body}*{x:02X}\r\n")
    }

    fn decode_all(dec: &mut NmeaDecoder, bytes: &[u8]) -> Vec<NmeaEpoch> {
        let mut out = Vec::new();
        dec.push(0, bytes, |e| out.push(e));
        dec.flush(|e| out.push(e));
        out
    }

    #[test]
    fn checksums_of_published_sentences() {
        // Classic examples (gpsd's NMEA reference and NovAtel's manuals) with the
        // checksums they publish.
        for s in [
            "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47",
            "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A",
            "$GPGST,024603.00,3.2,6.6,4.7,47.3,5.8,5.6,22.0*58",
            "$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48",
        ] {
            let (body, cs) = s.split_at(s.len() - 3);
            assert_eq!(with_checksum(body).trim_end(), s, "{cs}");
        }
    }

    #[test]
    fn parses_a_hand_checked_epoch() {
        let text = [
            "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n",
            "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A\r\n",
            &with_checksum("$GPGST,123519,3.2,6.6,4.7,47.3,5.8,5.6,22.0"),
            "$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48\r\n",
        ]
        .concat();
        let mut d = NmeaDecoder::default();
        let ep = decode_all(&mut d, text.as_bytes());
        assert_eq!(ep.len(), 1);
        let e = &ep[0];
        assert_eq!(e.sentences, SentenceSet::ALL);
        assert_eq!(e.talker, *b"GP");
        assert_eq!(e.quality, Some(1));
        assert!((e.lat_rad.unwrap().to_degrees() - (48.0 + 7.038 / 60.0)).abs() < 1e-12);
        assert!((e.lon_rad.unwrap().to_degrees() - (11.0 + 31.0 / 60.0)).abs() < 1e-12);
        assert!((e.height_m().unwrap() - (545.4 + 46.9)).abs() < 1e-4);
        assert_eq!(
            (e.satellites, e.hdop.map(|h| (h * 10.0).round())),
            (Some(8), Some(9.0))
        );
        let g = e.gst.unwrap();
        assert!((g.lat_m.unwrap() - 5.8).abs() < 1e-6 && (g.alt_m.unwrap() - 22.0).abs() < 1e-6);
        // RMC's speed and course win over VTG's.
        assert!((e.sog_mps.unwrap() - 22.4 * 1852.0 / 3600.0).abs() < 1e-5);
        assert!((e.cog_rad.unwrap() - 84.4f64.to_radians()).abs() < 1e-6);
        assert_eq!(e.utc_date, NaiveDate::from_ymd_opt(1994, 3, 23));
        // 1994-03-23 12:35:19 UTC, GPS − UTC = 9 s then. Independent reference:
        // 1994-03-20 (Sunday) is 5187 days after 1980-01-06 = GPS week 741, day 0;
        // Wednesday 23rd is day 3: sow = 3·86400 + 12·3600 + 35·60 + 19 + 9.
        let mut d9 = NmeaDecoder::new(NmeaDecoderConfig {
            leap_seconds: 9,
            ..NmeaDecoderConfig::default()
        });
        let e9 = decode_all(&mut d9, text.as_bytes())[0];
        let gps = e9.gps.unwrap();
        assert_eq!(gps.week, 741);
        assert_eq!(
            gps.sow,
            3.0 * 86400.0 + 12.0 * 3600.0 + 35.0 * 60.0 + 19.0 + 9.0
        );
        let fix = e9.to_gnss_fix(&FixPolicy::default()).unwrap();
        assert_eq!(fix.t, gps.sow);
        assert!((fix.sigma_ned - Vector3::new(5.8, 5.6, 22.0)).norm() < 1e-5);
        let v = fix.v_n.unwrap();
        assert!((v.norm() - 22.4 * KNOT_MPS).abs() < 1e-5 && v.x > 0.0 && v.y > v.x);
        assert_eq!(fix.sigma_v_ned.z, 2.0);
        assert_eq!(d.stats.sentences_ok, 4);
        assert_eq!(d.stats.epochs, 1);
    }

    /// A u-blox style no-fix epoch: quality 0, empty fields.
    #[test]
    fn no_fix_epoch_gives_no_fix() {
        let text = [
            with_checksum("$GNGGA,092725.00,,,,,0,00,99.99,,,,,,"),
            with_checksum("$GNRMC,092725.00,V,,,,,,,251025,,,N"),
            with_checksum("$GNGST,092725.00,,,,,,,"),
            with_checksum("$GNVTG,,T,,M,,N,,K,N"),
        ]
        .concat();
        let mut d = NmeaDecoder::default();
        let ep = decode_all(&mut d, text.as_bytes());
        assert_eq!(ep.len(), 1, "{:?}", d.stats);
        assert_eq!(ep[0].quality, Some(0));
        assert!(!ep[0].has_fix());
        assert_eq!(
            ep[0].fix(&FixPolicy::default()),
            Err(FixRejection::Quality(0))
        );
        assert_eq!((d.stats.epochs_without_fix, d.stats.sentences_ok), (1, 4));
    }

    #[test]
    fn degraded_fixes_follow_the_policy() {
        let epoch = |sats: u32, hdop: f64, gst: bool| {
            let mut s = with_checksum(&format!(
                "$GPGGA,000001.00,4807.0380000,N,01131.0000000,E,1,{sats:02},{hdop:.1},545.400,M,46.900,M,,"
            ));
            s += &with_checksum(
                "$GPRMC,000001.00,A,4807.0380000,N,01131.0000000,E,0.000,0.00,010125,,,A",
            );
            if gst {
                s += &with_checksum("$GPGST,000001.00,1.0,1.2,1.1,0.0,1.2,1.1,2.5");
            }
            let mut expect = SentenceSet::GGA.union(SentenceSet::RMC);
            if gst {
                expect.insert(SentenceSet::GST);
            }
            let mut d = NmeaDecoder::new(NmeaDecoderConfig {
                expect,
                ..NmeaDecoderConfig::default()
            });
            let mut out = Vec::new();
            d.push(0, s.as_bytes(), |e| out.push(e));
            assert_eq!(out.len(), 1, "complete epochs come out without a flush");
            out[0]
        };
        let p = FixPolicy::default();
        assert_eq!(
            epoch(4, 1.0, false).fix(&p),
            Err(FixRejection::TooFewSatellites(4))
        );
        assert_eq!(
            epoch(9, 4.5, false).fix(&p),
            Err(FixRejection::HdopTooHigh(4.5))
        );
        let f = epoch(6, 2.0, false).fix(&p).unwrap();
        let s_h = 2.0 * p.uere_m / 2f64.sqrt();
        assert!((f.sigma_ned - Vector3::new(s_h, s_h, 1.6 * 2.0)).norm() < 1e-6);
        // Stationary: course is noise, velocity is zero with σ ≥ the threshold.
        assert_eq!(f.v_n, Some(Vector3::zeros()));
        assert!(f.sigma_v_ned.x >= p.min_speed_for_course_mps);
        // With GST, its σ is used instead of HDOP × UERE.
        let g = epoch(6, 2.0, true).fix(&p).unwrap();
        assert!((g.sigma_ned - Vector3::new(1.2, 1.1, 2.5)).norm() < 1e-6);
    }

    #[test]
    fn resynchronises_and_counts_every_error() {
        let good = with_checksum("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        let mut bad_cs = good.clone();
        bad_cs.replace_range(good.len() - 4..good.len() - 2, "00");
        let mut s = Vec::new();
        s.extend_from_slice(b"\x00\xff garbage");
        s.extend_from_slice(&good.as_bytes()[..30]); // truncated by the next `$`
        s.extend_from_slice(bad_cs.as_bytes());
        s.extend_from_slice(with_checksum("$GPGSV,1,1,01,05,40,083,46").as_bytes());
        s.extend_from_slice(with_checksum("$PUBX,00,1").as_bytes());
        s.extend_from_slice(
            with_checksum("$GPGGA,123519,48x7.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
                .as_bytes(),
        );
        s.extend_from_slice(b"$GPGGA,123519,no checksum\r\n");
        s.push(b'$');
        s.extend_from_slice(&[b'A'; 200]); // overlong
        s.extend_from_slice(&good.as_bytes()[..20]);
        s.push(0x07); // binary noise inside a sentence
        s.extend_from_slice(good.as_bytes());
        let mut d = NmeaDecoder::new(NmeaDecoderConfig {
            expect: SentenceSet::GGA,
            date: NaiveDate::from_ymd_opt(2025, 1, 1),
            ..NmeaDecoderConfig::default()
        });
        let ep = decode_all(&mut d, &s);
        assert_eq!(ep.len(), 1);
        assert_eq!(ep[0].quality, Some(1));
        let st = d.stats;
        assert_eq!(st.sentences_ok, 1);
        assert_eq!(st.checksum_errors, 1);
        assert_eq!(st.unknown_types, 2);
        assert_eq!(st.malformed, 2);
        assert_eq!(st.overlong, 1);
        assert_eq!(st.truncated, 2);
        assert_eq!(st.epochs, 1);
        assert!(st.garbage_bytes >= 10);
    }

    #[test]
    fn epoch_is_emitted_at_completion_or_at_a_newer_time() {
        let gga = |t: &str| {
            with_checksum(&format!(
                "$GPGGA,{t},4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
            ))
        };
        let rmc = |t: &str, d: &str| {
            with_checksum(&format!(
                "$GPRMC,{t},A,4807.038,N,01131.000,E,1.0,90.0,{d},,,A"
            ))
        };
        let mut d = NmeaDecoder::new(NmeaDecoderConfig {
            expect: SentenceSet::GGA.union(SentenceSet::RMC),
            ..NmeaDecoderConfig::default()
        });
        let mut out = Vec::new();
        d.push(1, gga("235959.90").as_bytes(), |e| out.push(e));
        assert!(out.is_empty());
        d.push(2, rmc("235959.90", "311225").as_bytes(), |e| out.push(e));
        assert_eq!(out.len(), 1, "complete: emitted at once");
        assert_eq!(out[0].rx_unix_ns, 2);
        // RMC missing for the next epoch: emitted when the newer GGA arrives; the date
        // is carried over midnight.
        d.push(3, gga("000000.00").as_bytes(), |e| out.push(e));
        d.push(4, gga("000000.10").as_bytes(), |e| out.push(e));
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].utc_date, NaiveDate::from_ymd_opt(2026, 1, 1));
        assert_eq!(out[1].utc_time, NaiveTime::from_hms_opt(0, 0, 0).unwrap());
        let dt = out[1].gps.unwrap().to_unix_ns(18) - out[0].gps.unwrap().to_unix_ns(18);
        assert_eq!(dt, 100_000_000);
        d.flush(|e| out.push(e));
        assert_eq!(out.len(), 3);
    }

    proptest! {
        /// Arbitrary bytes: no panic, and every epoch that comes out is plausible.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..3000)) {
            let mut d = NmeaDecoder::default();
            let mut n = 0;
            d.push(0, &bytes, |_| n += 1);
            d.flush(|_| n += 1);
            prop_assert_eq!(n as u64, d.stats.epochs);
        }

        /// Mostly-NMEA noise: fragments of real sentences mixed with junk.
        #[test]
        fn nmea_like_noise_never_panics(
            picks in prop::collection::vec((0usize..6, 0usize..90, any::<u8>()), 0..200)
        ) {
            let src = [
                "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n",
                "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A\r\n",
                "$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48\r\n",
                "$GNGGA,,,,,,0,,,,,,,,*66\r\n",
                "$GPGST,,,,,,,,*57\r\n",
                "$GPRMC,,V,,,,,,,,,,N*53\r\n",
            ];
            let mut bytes = Vec::new();
            for (i, cut, junk) in picks {
                let s = src[i].as_bytes();
                bytes.extend_from_slice(&s[..cut.min(s.len())]);
                bytes.push(junk);
            }
            let mut d = NmeaDecoder::default();
            d.push(0, &bytes, |_| {});
            d.flush(|_| {});
        }
    }
}
