//! Decoding a capture back into what the estimator and the tools consume: IMU
//! samples from the LN-200 bytes, GNSS fixes from the NMEA bytes, DMI samples, tape
//! events, camera frame times, and (in simulated captures) the truth. Every device
//! decoder's error counters and every channel's time gaps are kept, for
//! `georef capture info` and the replay log.

use super::devices::DeviceConfig;
use super::foxglove::RawImage;
use super::reader::{CaptureItem, CaptureReader, ReadEnd};
use super::truth::TruthNav;
use super::{CaptureError, CapturedMessage};
use crate::drivers::dmi::{DmiDecoder, DmiDecoderConfig, DmiSample, DmiStats};
use crate::drivers::events::{EventDecoder, EventStats, TapeEvent};
use crate::drivers::laser::{LaserDecoder, LaserStats};
use crate::drivers::ln200::{Ln200Decoder, Ln200Stats};
use crate::drivers::nmea::{FixPolicy, NmeaDecoder, NmeaStats};
use crate::gpstime::GpsTime;
use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use prost::Message as _;
use std::collections::BTreeMap;
use std::path::Path;

/// Time statistics of one channel.
#[derive(Debug, Clone, Default)]
pub struct ChannelSummary {
    pub topic: String,
    pub message_encoding: String,
    pub schema: String,
    pub messages: u64,
    pub bytes: u64,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    /// Median spacing of receive times [ns].
    pub median_interval_ns: u64,
    /// Spacings longer than `max(3 × 90th percentile, 0.2 s)`: count and the
    /// longest, with where it started.
    pub gaps: u64,
    pub longest_gap_ns: u64,
    pub longest_gap_at_ns: u64,
    /// (start, length) of every spacing, until `finish`.
    intervals: Vec<(u64, u64)>,
}

/// A camera frame's timing and size (the pixels go to the frame callback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameInfo {
    /// Middle of the exposure [GPS s of week].
    pub t: f64,
    pub log_time_ns: u64,
    pub width: u32,
    pub height: u32,
}

/// One laser profile sample as decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserSample {
    /// Sample time: receive time less the device's latency [GPS s of week].
    pub t: f64,
    pub log_time_ns: u64,
    pub counter: u32,
    /// Range along each channel's beam (channels as in `devices.laser`) [m].
    pub ranges_m: Vec<Option<f64>>,
}

/// The simulator's road under the bumper at one laser sample (`/truth/road`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TruthRoad {
    /// Sample time [GPS s of week].
    pub t: f64,
    /// Along-track distance of the bumper footprints [m].
    pub distance_m: f64,
    /// The lane's cross-slope (Eq. 3-2: height difference over lane width, + falls
    /// to the right) [m/m].
    pub lane_slope: f64,
    /// Blend from normal crown (0) to full superelevation (1).
    pub blend: f64,
    /// The curve's signed superelevation (+ falls right) [m/m].
    pub superelevation: f64,
}

/// A decoded capture.
#[derive(Debug, Clone, Default)]
pub struct Decoded {
    /// The device configuration used (from the capture, unless overridden).
    pub devices: DeviceConfig,
    pub devices_from_capture: bool,
    /// The navigation configuration the capture carries (`georef.config`), if any.
    pub config_toml: Option<String>,
    /// `georef.simulator` entries (simulated captures).
    pub simulator: BTreeMap<String, String>,
    pub imu: Vec<ImuSample>,
    pub gnss: Vec<GnssFix>,
    pub dmi: Vec<DmiSample>,
    pub events: Vec<TapeEvent>,
    pub frames: Vec<FrameInfo>,
    pub laser: Vec<LaserSample>,
    pub laser_stats: LaserStats,
    pub truth: Vec<NavState>,
    /// Simulator: the road at each laser sample.
    pub truth_road: Vec<TruthRoad>,
    /// Simulator tape marks as recorded (JSON).
    pub truth_tapes: Vec<serde_json::Value>,
    /// GPS week of the data (from NMEA dates or the truth).
    pub week: Option<u32>,
    pub ln200: Ln200Stats,
    pub nmea: NmeaStats,
    pub dmi_stats: DmiStats,
    pub event_stats: EventStats,
    /// NMEA epochs refused as fixes, by reason.
    pub fix_rejections: BTreeMap<String, u64>,
    pub frames_undecodable: u64,
    pub truth_undecodable: u64,
    pub channels: Vec<ChannelSummary>,
    pub end: ReadEnd,
    /// IMU samples whose interval bridges lost frames.
    pub imu_bridged: u64,
    /// IMU samples refused: time not after the previous one (a repeated frame, a
    /// receive clock stepping back), never integrated with dt ≤ 0.
    pub imu_refused: u64,
    /// Fixes refused because their time is not after the previous fix's (a repeated
    /// or stale epoch); also counted in `fix_rejections` as `NotAfterPrevious`.
    pub gnss_refused_time: u64,
}

/// How to decode.
#[derive(Debug, Clone, Default)]
pub struct DecodeOptions {
    /// Use these devices instead of the capture's `georef.devices`.
    pub devices: Option<DeviceConfig>,
    /// Which NMEA epochs become fixes; its UERE (σ from HDOP when a receiver sends
    /// no GST) is replaced by the receiver's own, `devices.gps.uere_m`.
    pub fix_policy: FixPolicy,
}

/// Reads and decodes `path`; `on_frame` receives every camera frame's pixels.
pub fn decode_capture(
    path: &Path,
    opts: &DecodeOptions,
    on_frame: impl FnMut(&FrameInfo, &RawImage),
) -> Result<Decoded, CaptureError> {
    let reader = super::open(path)?;
    decode_reader(reader, &path.display().to_string(), opts, on_frame)
}

/// As [`decode_capture`], from any reader (`label` names it in log messages).
pub fn decode_reader<R: std::io::Read>(
    mut reader: CaptureReader<R>,
    label: &str,
    opts: &DecodeOptions,
    mut on_frame: impl FnMut(&FrameInfo, &RawImage),
) -> Result<Decoded, CaptureError> {
    let mut d = Decoded {
        devices: opts.devices.clone().unwrap_or_default(),
        ..Default::default()
    };
    let mut decoders: Option<Decoders> = None;
    let mut by_topic: BTreeMap<String, ChannelSummary> = BTreeMap::new();
    while let Some(item) = reader.next_item()? {
        let m = match item {
            CaptureItem::Metadata { name, entries } => {
                match name.as_str() {
                    super::META_DEVICES if opts.devices.is_none() && decoders.is_none() => {
                        if let Some(t) = entries.get("toml") {
                            match DeviceConfig::from_toml(t) {
                                Ok(dev) => {
                                    d.devices = dev;
                                    d.devices_from_capture = true;
                                }
                                Err(e) => tracing::warn!("{label}: {e}; using defaults"),
                            }
                        }
                    }
                    super::META_CONFIG => d.config_toml = entries.get("toml").cloned(),
                    super::META_SIMULATOR => d.simulator = entries,
                    _ => {}
                }
                continue;
            }
            CaptureItem::Message(m) => m,
        };
        let dec = decoders.get_or_insert_with(|| Decoders::new(&d.devices, &opts.fix_policy));
        let c = by_topic
            .entry(m.channel.topic.clone())
            .or_insert_with(|| ChannelSummary {
                topic: m.channel.topic.clone(),
                message_encoding: m.channel.message_encoding.clone(),
                schema: m.channel.schema_name.clone(),
                ..Default::default()
            });
        c.messages += 1;
        c.bytes += m.data.len() as u64;
        if let Some(last) = c.last_ns {
            c.intervals.push((last, m.log_time.saturating_sub(last)));
        }
        c.first_ns.get_or_insert(m.log_time);
        c.last_ns = Some(m.log_time);
        dec.message(&m, &mut d, &mut on_frame);
    }
    if let Some(dec) = decoders.as_mut() {
        let mut epochs = Vec::new();
        dec.nmea.flush(|e| epochs.push(e));
        for e in epochs {
            dec.take_epoch(&e, &mut d);
        }
        d.ln200 = dec.ln200.stats;
        d.nmea = dec.nmea.stats;
        d.dmi_stats = dec.dmi.stats;
        d.event_stats = dec.events.stats;
        d.laser_stats = dec.laser.stats;
    }
    d.end = reader.end.clone();
    d.channels = by_topic.into_values().map(ChannelSummary::finish).collect();
    Ok(d)
}

impl ChannelSummary {
    /// Median spacing and the gaps against it.
    fn finish(mut self) -> Self {
        let iv = std::mem::take(&mut self.intervals);
        if iv.is_empty() {
            return self;
        }
        let mut sorted: Vec<u64> = iv.iter().map(|x| x.1).collect();
        sorted.sort_unstable();
        self.median_interval_ns = sorted[sorted.len() / 2];
        // Bursty devices (a GPS epoch is several reads a few ms apart, once a second)
        // have a short median: the 90th percentile is the device's real cadence.
        let p90 = sorted[(sorted.len() * 9 / 10).min(sorted.len() - 1)];
        let limit = p90.saturating_mul(3).max(200_000_000);
        for (at, dt) in iv {
            if dt > limit {
                self.gaps += 1;
                if dt > self.longest_gap_ns {
                    self.longest_gap_ns = dt;
                    self.longest_gap_at_ns = at;
                }
            }
        }
        self
    }
}

/// The device decoders of one capture.
struct Decoders {
    policy: FixPolicy,
    ln200: Ln200Decoder,
    period: f64,
    nmea: NmeaDecoder,
    dmi: DmiDecoder,
    events: EventDecoder,
    laser: LaserDecoder,
    laser_latency_ns: i64,
    /// End of the last IMU interval handed out and time of the last fix [s of week].
    last_imu_t: f64,
    last_fix_t: f64,
}

impl Decoders {
    fn new(dev: &DeviceConfig, policy: &FixPolicy) -> Self {
        Self {
            policy: FixPolicy {
                uere_m: dev.gps.uere_m,
                ..*policy
            },
            ln200: Ln200Decoder::new(dev.ln200.clone()),
            period: dev.ln200.period_s(),
            nmea: NmeaDecoder::new(dev.nmea_decoder()),
            dmi: DmiDecoder::new(DmiDecoderConfig {
                ticks_per_m: dev.dmi.ticks_per_m,
                bus_latency_ns: (dev.dmi.bus_latency_s * 1e9).round() as i64,
            }),
            events: EventDecoder::new((dev.events.bus_latency_s * 1e9).round() as i64),
            laser: LaserDecoder::new(),
            laser_latency_ns: dev
                .laser
                .as_ref()
                .map_or(0, |l| (l.latency_s * 1e9).round() as i64),
            last_imu_t: f64::NEG_INFINITY,
            last_fix_t: f64::NEG_INFINITY,
        }
    }

    fn take_epoch(&mut self, e: &crate::drivers::nmea::NmeaEpoch, d: &mut Decoded) {
        if d.week.is_none() {
            d.week = e.gps.map(|g| g.week);
        }
        match e.fix(&self.policy) {
            // Time order is the receiver's promise; an epoch that breaks it is a
            // repeat or stale data, not a new measurement.
            Ok(f) if crate::drivers::nmea::not_after(f.t, self.last_fix_t) => {
                d.gnss_refused_time += 1;
                *d.fix_rejections
                    .entry("NotAfterPrevious".to_owned())
                    .or_default() += 1;
            }
            Ok(f) => {
                self.last_fix_t = f.t;
                d.gnss.push(f);
            }
            Err(r) => {
                let key = format!("{r:?}");
                let key = key.split('(').next().unwrap_or("other").to_owned();
                *d.fix_rejections.entry(key).or_default() += 1;
            }
        }
    }

    fn message(
        &mut self,
        m: &CapturedMessage,
        d: &mut Decoded,
        on_frame: &mut impl FnMut(&FrameInfo, &RawImage),
    ) {
        let t_ns = m.log_time as i64;
        match m.channel.topic.as_str() {
            super::TOPIC_LN200 => {
                let period = self.period;
                let imu = &mut d.imu;
                let bridged = &mut d.imu_bridged;
                let refused = &mut d.imu_refused;
                let last_t = &mut self.last_imu_t;
                self.ln200.push(&m.data, m.log_time, |s| {
                    if s.t.is_nan() || s.t <= *last_t {
                        *refused += 1;
                        return;
                    }
                    // Lost frames: the next frame's increments held over the gap (the
                    // navigator sees the long interval and distrusts it).
                    let mut n = f64::from(s.lost_before) + 1.0;
                    // A restarted frame grid does not join the previous interval:
                    // bridge to it the same way, as the daemon's fusion core does.
                    if last_t.is_finite() && (s.t - period * n - *last_t).abs() > 0.5 * period {
                        n = (s.t - *last_t) / period;
                    }
                    if n > 1.5 {
                        *bridged += 1;
                    }
                    *last_t = s.t;
                    imu.push(ImuSample {
                        t: s.t,
                        dt: period * n,
                        dtheta_b: s.dtheta_b * n,
                        dvel_b: s.dvel_b * n,
                    });
                });
            }
            super::TOPIC_NMEA => {
                let mut epochs = Vec::new();
                self.nmea.push(t_ns, &m.data, |e| epochs.push(e));
                for e in epochs {
                    self.take_epoch(&e, d);
                }
            }
            super::TOPIC_DMI => {
                let out = &mut d.dmi;
                self.dmi.push(t_ns, &m.data, |s| out.push(s));
            }
            super::TOPIC_EVENTS => {
                let out = &mut d.events;
                self.events.push(t_ns, &m.data, |e| out.push(e));
            }
            super::TOPIC_LASER => {
                let (out, leap, lat) = (
                    &mut d.laser,
                    d.devices.gps.leap_seconds,
                    self.laser_latency_ns,
                );
                self.laser.push(&m.data, m.log_time, |r| {
                    out.push(LaserSample {
                        t: GpsTime::from_unix_ns((r.log_time_ns as i64).saturating_sub(lat), leap)
                            .sow,
                        log_time_ns: r.log_time_ns,
                        counter: r.frame.counter,
                        ranges_m: r.frame.ranges_m,
                    });
                });
            }
            super::TOPIC_TRUTH_ROAD => match serde_json::from_slice::<TruthRoad>(&m.data) {
                Ok(t) => d.truth_road.push(t),
                Err(_) => d.truth_undecodable += 1,
            },
            super::TOPIC_CAMERA => match RawImage::decode(m.data.as_slice()) {
                Ok(img) => {
                    let stamp = img.timestamp.map_or(m.publish_time, |t| t.to_unix_ns());
                    let info = FrameInfo {
                        t: GpsTime::from_unix_ns(stamp as i64, d.devices.gps.leap_seconds).sow,
                        log_time_ns: m.log_time,
                        width: img.width,
                        height: img.height,
                    };
                    on_frame(&info, &img);
                    d.frames.push(info);
                }
                Err(_) => d.frames_undecodable += 1,
            },
            super::TOPIC_TRUTH_NAV => match serde_json::from_slice::<TruthNav>(&m.data) {
                Ok(t) => {
                    d.week.get_or_insert(t.week);
                    d.truth.push(t.to_state());
                }
                Err(_) => d.truth_undecodable += 1,
            },
            super::TOPIC_TRUTH_TAPES => match serde_json::from_slice(&m.data) {
                Ok(v) => d.truth_tapes.push(v),
                Err(_) => d.truth_undecodable += 1,
            },
            _ => {}
        }
    }
}
