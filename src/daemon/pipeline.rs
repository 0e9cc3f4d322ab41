//! Device pipelines: the bytes a driver read → the device's decoder → bus messages.
//! The live driver tasks and `georef replay` both push bytes through these, so a
//! capture is decoded by exactly the code that decoded it on the vehicle.

use super::camera::FrameMeta;
use crate::bus::{
    self, Bus, BusError, Delivery, DmiMsg, EventMsg, GnssMsg, ImuMsg, Ipc, SliceHeader, Topic,
    device,
};
use crate::capture::devices::DeviceConfig;
use crate::drivers::dmi::{DmiDecoder, DmiDecoderConfig};
use crate::drivers::events::EventDecoder;
use crate::drivers::ln200::stream::Ln200Decoder;
use crate::drivers::nmea::{FixPolicy, NmeaDecoder, NmeaEpoch};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Decode-level counters of one device (the link-level ones are the driver's).
#[derive(Debug, Default)]
pub struct DeviceCounters {
    pub bytes: AtomicU64,
    /// Frames, sentences or samples decoded.
    pub frames: AtomicU64,
    pub checksum_errors: AtomicU64,
    /// Frames lost (LN-200 clock), or epochs refused as fixes (GPS).
    pub gaps: AtomicU64,
    /// Bytes that were not part of any valid frame.
    pub garbage: AtomicU64,
    /// Monotonic time of the last decoded message [ns] (0: never).
    pub last_mono_ns: AtomicU64,
    /// Messages the bus refused (a subscriber's queue full).
    pub bus_drops: AtomicU64,
}

/// Publishes raw chunks on `georef/raw` for the recorder.
struct RawTap {
    publisher: Publisher<Ipc, [u8], SliceHeader>,
    device: u32,
    seq: u64,
}

impl RawTap {
    fn push(&mut self, bytes: &[u8], arrival_ns: i64) {
        if bytes.is_empty() {
            return;
        }
        if let Ok(mut s) = self.publisher.loan_slice_uninit(bytes.len()) {
            *s.user_header_mut() = SliceHeader {
                seq: self.seq,
                arrival_ns,
                device: self.device,
                ..Default::default()
            };
            let _ = s.write_from_slice(bytes).send();
        }
        // A failed loan is a gap in `seq` the recorder counts.
        self.seq += 1;
    }
}

/// What every pipeline shares: where it publishes and how.
pub struct PipelineBus<'a> {
    pub bus: &'a Bus,
    pub delivery: Delivery,
    /// Publish raw bytes for a recorder.
    pub raw: bool,
    /// Wake the fusion loop after every message (live: lowest latency); otherwise
    /// every `WAKE_EVERY` messages (the loop also polls).
    pub wake_each: bool,
}

impl std::fmt::Debug for PipelineBus<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PipelineBus")
            .field("prefix", &self.bus.prefix())
            .field("delivery", &self.delivery)
            .finish()
    }
}

const WAKE_EVERY: u64 = 64;

struct Waker {
    notifier: Notifier<Ipc>,
    each: bool,
    n: u64,
}

impl Waker {
    fn wake(&mut self) {
        self.n += 1;
        if self.each || self.n.is_multiple_of(WAKE_EVERY) {
            let _ = self.notifier.notify();
        }
    }
}

fn raw_tap(pb: &PipelineBus, device: u32) -> Result<Option<RawTap>, BusError> {
    Ok(if pb.raw {
        Some(RawTap {
            publisher: pb.bus.slice_publisher(Topic::Raw, Delivery::Live)?,
            device,
            seq: 0,
        })
    } else {
        None
    })
}

fn waker(pb: &PipelineBus) -> Result<Waker, BusError> {
    Ok(Waker {
        notifier: pb.bus.notifier(Topic::Wake)?,
        each: pb.wake_each,
        n: 0,
    })
}

fn count_send(r: Result<usize, impl std::fmt::Debug>, c: &DeviceCounters) {
    if r.is_err() {
        c.bus_drops.fetch_add(1, Relaxed);
    }
}

/// LN-200 link bytes → `georef/imu`.
pub struct ImuPipeline {
    decoder: Ln200Decoder,
    period: f64,
    publisher: Publisher<Ipc, ImuMsg, ()>,
    raw: Option<RawTap>,
    waker: Waker,
    seq: u64,
    pub counters: Arc<DeviceCounters>,
}

impl std::fmt::Debug for ImuPipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImuPipeline")
            .field("seq", &self.seq)
            .finish()
    }
}

impl ImuPipeline {
    pub fn new(pb: &PipelineBus, dev: &DeviceConfig) -> Result<Self, BusError> {
        Ok(Self {
            decoder: Ln200Decoder::new(dev.ln200.clone()),
            period: dev.ln200.period_s(),
            publisher: pb.bus.publisher(Topic::Imu, pb.delivery)?,
            raw: raw_tap(pb, device::LN200)?,
            waker: waker(pb)?,
            seq: 0,
            counters: Arc::default(),
        })
    }

    pub fn decoder(&self) -> &Ln200Decoder {
        &self.decoder
    }

    /// Bytes read at `arrival_ns` (host clock) / `mono_ns`.
    pub fn push(&mut self, bytes: &[u8], arrival_ns: i64, mono_ns: u64) {
        if let Some(r) = self.raw.as_mut() {
            r.push(bytes, arrival_ns);
        }
        let period = self.period;
        let (publisher, seq, waker, counters) = (
            &self.publisher,
            &mut self.seq,
            &mut self.waker,
            &self.counters,
        );
        self.decoder.push(bytes, arrival_ns.max(0) as u64, |s| {
            // Lost frames: the next frame's increments held over the gap (as the
            // capture decoder does); the navigator distrusts the long interval.
            let n = f64::from(s.lost_before) + 1.0;
            let m = ImuMsg {
                seq: *seq,
                arrival_ns,
                read_mono_ns: mono_ns,
                t: s.t,
                dt: period * n,
                dtheta: (s.dtheta_b * n).into(),
                dvel: (s.dvel_b * n).into(),
                status: s.status,
                lost_before: s.lost_before,
                ..Default::default()
            };
            *seq += 1;
            count_send(publisher.send_copy(m), counters);
            waker.wake();
        });
        let st = &self.decoder.stats;
        let c = &self.counters;
        c.bytes.fetch_add(bytes.len() as u64, Relaxed);
        c.frames.store(st.samples, Relaxed);
        c.checksum_errors
            .store(st.checksum_errors + st.link.fcs_errors, Relaxed);
        c.gaps.store(st.lost_frames, Relaxed);
        c.garbage
            .store(st.link.aborted + st.link.oversize + st.link.runts, Relaxed);
        if self.seq > 0 {
            c.last_mono_ns.store(mono_ns.max(1), Relaxed);
        }
    }
}

/// NMEA bytes → `georef/gps` (the epochs the fix policy accepts).
pub struct GpsPipeline {
    decoder: NmeaDecoder,
    policy: FixPolicy,
    publisher: Publisher<Ipc, GnssMsg, ()>,
    raw: Option<RawTap>,
    waker: Waker,
    seq: u64,
    /// Epochs refused as fixes.
    pub refused: u64,
    /// Time of the last fix published [s of week].
    last_fix_t: f64,
    pub counters: Arc<DeviceCounters>,
}

impl std::fmt::Debug for GpsPipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpsPipeline")
            .field("seq", &self.seq)
            .finish()
    }
}

impl GpsPipeline {
    pub fn new(pb: &PipelineBus, dev: &DeviceConfig) -> Result<Self, BusError> {
        Ok(Self {
            decoder: NmeaDecoder::new(dev.nmea_decoder()),
            policy: FixPolicy {
                uere_m: dev.gps.uere_m,
                ..FixPolicy::default()
            },
            publisher: pb.bus.publisher(Topic::Gps, pb.delivery)?,
            raw: raw_tap(pb, device::GPS)?,
            waker: waker(pb)?,
            seq: 0,
            refused: 0,
            last_fix_t: f64::NEG_INFINITY,
            counters: Arc::default(),
        })
    }

    pub fn decoder(&self) -> &NmeaDecoder {
        &self.decoder
    }

    pub fn push(&mut self, bytes: &[u8], arrival_ns: i64, mono_ns: u64) {
        if let Some(r) = self.raw.as_mut() {
            r.push(bytes, arrival_ns);
        }
        let mut epochs = [None; 4];
        let mut n = 0;
        self.decoder.push(arrival_ns, bytes, |e| {
            if n < epochs.len() {
                epochs[n] = Some(e);
            }
            n += 1;
        });
        for e in epochs.into_iter().flatten() {
            self.epoch(&e, arrival_ns, mono_ns);
        }
        self.update_counters(bytes.len(), mono_ns);
    }

    /// End of stream: the epoch being assembled, if complete enough.
    pub fn flush(&mut self, arrival_ns: i64, mono_ns: u64) {
        let mut last = None;
        self.decoder.flush(|e| last = Some(e));
        if let Some(e) = last {
            self.epoch(&e, arrival_ns, mono_ns);
        }
        self.update_counters(0, mono_ns);
    }

    fn epoch(&mut self, e: &NmeaEpoch, arrival_ns: i64, mono_ns: u64) {
        match e.fix(&self.policy) {
            // A repeated or stale epoch (time not after the last fix sent) is not a
            // new measurement: refused and counted, like the capture decoder does.
            Ok(fix) if crate::drivers::nmea::not_after(fix.t, self.last_fix_t) => self.refused += 1,
            Ok(fix) => {
                self.last_fix_t = fix.t;
                let mut m = GnssMsg::from_fix(&fix, e.gps.map_or(0, |g| g.week));
                m.seq = self.seq;
                m.arrival_ns = arrival_ns;
                m.read_mono_ns = mono_ns;
                m.quality = e.quality.unwrap_or(0);
                m.satellites = e.satellites.map_or(0, |s| s.min(255) as u8);
                m.hdop = e.hdop.unwrap_or(f64::NAN);
                self.seq += 1;
                count_send(self.publisher.send_copy(m), &self.counters);
                self.waker.wake();
            }
            Err(_) => self.refused += 1,
        }
    }

    fn update_counters(&self, bytes: usize, mono_ns: u64) {
        let st = &self.decoder.stats;
        let c = &self.counters;
        c.bytes.fetch_add(bytes as u64, Relaxed);
        c.frames.store(st.sentences_ok, Relaxed);
        c.checksum_errors.store(st.checksum_errors, Relaxed);
        c.gaps.store(self.refused, Relaxed);
        c.garbage
            .store(st.garbage_bytes + st.malformed + st.overlong, Relaxed);
        if st.sentences_ok > 0 {
            c.last_mono_ns.store(mono_ns.max(1), Relaxed);
        }
    }
}

/// DMI CAN frames (candump text) → `georef/dmi`.
pub struct DmiPipeline {
    decoder: DmiDecoder,
    publisher: Publisher<Ipc, DmiMsg, ()>,
    raw: Option<RawTap>,
    seq: u64,
    pub counters: Arc<DeviceCounters>,
}

impl std::fmt::Debug for DmiPipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DmiPipeline")
            .field("seq", &self.seq)
            .finish()
    }
}

impl DmiPipeline {
    pub fn new(pb: &PipelineBus, dev: &DeviceConfig) -> Result<Self, BusError> {
        Ok(Self {
            decoder: DmiDecoder::new(DmiDecoderConfig {
                ticks_per_m: dev.dmi.ticks_per_m,
                bus_latency_ns: (dev.dmi.bus_latency_s * 1e9).round() as i64,
            }),
            publisher: pb.bus.publisher(Topic::Dmi, pb.delivery)?,
            raw: raw_tap(pb, device::DMI)?,
            seq: 0,
            counters: Arc::default(),
        })
    }

    pub fn push(&mut self, bytes: &[u8], arrival_ns: i64, mono_ns: u64) {
        if let Some(r) = self.raw.as_mut() {
            r.push(bytes, arrival_ns);
        }
        let (publisher, seq, counters) = (&self.publisher, &mut self.seq, &self.counters);
        self.decoder.push(arrival_ns, bytes, |s| {
            let m = DmiMsg {
                seq: *seq,
                arrival_ns,
                read_mono_ns: mono_ns,
                t_unix_ns: s.t_unix_ns,
                ticks: s.ticks,
                reverse: u8::from(s.reverse),
                fault: u8::from(s.fault),
                ..Default::default()
            };
            *seq += 1;
            count_send(publisher.send_copy(m), counters);
        });
        let c = &self.counters;
        c.bytes.fetch_add(bytes.len() as u64, Relaxed);
        c.frames.store(self.seq, Relaxed);
        let st = &self.decoder.stats;
        c.checksum_errors.store(st.wrong_dlc, Relaxed);
        c.gaps.store(st.lost, Relaxed);
        if self.seq > 0 {
            c.last_mono_ns.store(mono_ns.max(1), Relaxed);
        }
    }
}

/// Tape-event CAN frames (candump text) → `georef/event`.
pub struct EventPipeline {
    decoder: EventDecoder,
    publisher: Publisher<Ipc, EventMsg, ()>,
    raw: Option<RawTap>,
    seq: u64,
    pub counters: Arc<DeviceCounters>,
}

impl std::fmt::Debug for EventPipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventPipeline")
            .field("seq", &self.seq)
            .finish()
    }
}

impl EventPipeline {
    pub fn new(pb: &PipelineBus, dev: &DeviceConfig) -> Result<Self, BusError> {
        Ok(Self {
            decoder: EventDecoder::new((dev.events.bus_latency_s * 1e9).round() as i64),
            publisher: pb.bus.publisher(Topic::Event, pb.delivery)?,
            raw: raw_tap(pb, device::EVENTS)?,
            seq: 0,
            counters: Arc::default(),
        })
    }

    pub fn push(&mut self, bytes: &[u8], arrival_ns: i64, mono_ns: u64) {
        if let Some(r) = self.raw.as_mut() {
            r.push(bytes, arrival_ns);
        }
        let (publisher, seq, counters) = (&self.publisher, &mut self.seq, &self.counters);
        self.decoder.push(arrival_ns, bytes, |e| {
            let m = EventMsg {
                seq: *seq,
                arrival_ns,
                read_mono_ns: mono_ns,
                t_unix_ns: e.t_unix_ns,
                id: e.id,
                channel: e.channel,
                ..Default::default()
            };
            *seq += 1;
            count_send(publisher.send_copy(m), counters);
        });
        let c = &self.counters;
        c.bytes.fetch_add(bytes.len() as u64, Relaxed);
        c.frames.store(self.seq, Relaxed);
        if self.seq > 0 {
            c.last_mono_ns.store(mono_ns.max(1), Relaxed);
        }
    }
}

/// Camera images (already encoded as the capture's foxglove.RawImage) → `georef/raw`
/// for the recorder, and their pixels → `georef/frame`.
pub struct FramePipeline {
    publisher: Publisher<Ipc, [u8], SliceHeader>,
    raw: Option<RawTap>,
    seq: u64,
    pub undecodable: u64,
    pub counters: Arc<DeviceCounters>,
}

impl std::fmt::Debug for FramePipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramePipeline")
            .field("seq", &self.seq)
            .finish()
    }
}

impl FramePipeline {
    pub fn new(pb: &PipelineBus) -> Result<Self, BusError> {
        Ok(Self {
            publisher: pb.bus.slice_publisher(Topic::Frame, pb.delivery)?,
            raw: raw_tap(pb, device::CAMERA)?,
            seq: 0,
            undecodable: 0,
            counters: Arc::default(),
        })
    }

    /// One encoded RawImage (a capture's `/camera/image` message).
    pub fn push_encoded(&mut self, bytes: &[u8], arrival_ns: i64, mono_ns: u64) {
        use prost::Message;
        if let Some(r) = self.raw.as_mut() {
            r.push(bytes, arrival_ns);
        }
        let Ok(img) = crate::capture::foxglove::RawImage::decode(bytes) else {
            self.undecodable += 1;
            self.counters.checksum_errors.fetch_add(1, Relaxed);
            return;
        };
        let stamp = img.timestamp.map_or(arrival_ns, |t| t.to_unix_ns() as i64);
        self.publish(img.width, img.height, stamp, &img.data, arrival_ns, mono_ns);
        self.counters.bytes.fetch_add(bytes.len() as u64, Relaxed);
    }

    /// One frame from a camera driver: its pixels go to `georef/frame`, and (when
    /// recording) the RawImage a capture holds to `georef/raw`.
    pub fn push_frame(&mut self, meta: &FrameMeta, pixels: &[u8], mono_ns: u64) {
        use prost::Message;
        if self.raw.is_some() {
            // The recorder's copy: encoded as the capture format stores it (3 frames/s,
            // off the fusion path).
            let img = crate::capture::foxglove::RawImage {
                timestamp: Some(crate::capture::foxglove::Timestamp::from_unix_ns(
                    meta.exposure_unix_ns.max(0) as u64,
                )),
                width: meta.width,
                height: meta.height,
                encoding: super::camera::BAYER_RGGB8.into(),
                step: meta.width,
                data: pixels.to_vec(),
                frame_id: "camera".into(),
            };
            let bytes = img.encode_to_vec();
            if let Some(r) = self.raw.as_mut() {
                r.push(&bytes, meta.arrival_ns);
            }
        }
        self.publish(
            meta.width,
            meta.height,
            meta.exposure_unix_ns,
            pixels,
            meta.arrival_ns,
            mono_ns,
        );
        self.counters.bytes.fetch_add(pixels.len() as u64, Relaxed);
    }

    fn publish(
        &mut self,
        width: u32,
        height: u32,
        stamp_ns: i64,
        pixels: &[u8],
        arrival_ns: i64,
        mono_ns: u64,
    ) {
        if let Ok(mut s) = self.publisher.loan_slice_uninit(pixels.len()) {
            *s.user_header_mut() = SliceHeader {
                seq: self.seq,
                arrival_ns,
                device: device::CAMERA,
                width,
                height,
                stamp_ns,
                ..Default::default()
            };
            count_send(s.write_from_slice(pixels).send(), &self.counters);
        } else {
            self.counters.bus_drops.fetch_add(1, Relaxed);
        }
        self.seq += 1;
        let c = &self.counters;
        c.frames.store(self.seq, Relaxed);
        c.last_mono_ns.store(mono_ns.max(1), Relaxed);
    }
}

/// The CAN bus of the DMI and the tape-event trigger: candump lines from the CAN
/// driver, routed by identifier to their pipelines (each records only its own
/// frames, as the capture's `/dmi/raw` and `/events/raw` channels hold them).
#[derive(Debug)]
pub struct CanPipeline {
    pub dmi: DmiPipeline,
    pub events: EventPipeline,
    /// Frames of other identifiers (other traffic on the bus), and lines that did
    /// not parse.
    pub other: Arc<AtomicU64>,
}

impl CanPipeline {
    pub fn new(pb: &PipelineBus, dev: &DeviceConfig) -> Result<Self, BusError> {
        Ok(Self {
            dmi: DmiPipeline::new(pb, dev)?,
            events: EventPipeline::new(pb, dev)?,
            other: Arc::default(),
        })
    }

    /// One candump line (as the CAN driver bridges every frame).
    pub fn push(&mut self, line: &[u8], arrival_ns: i64, mono_ns: u64) {
        use crate::drivers::can::{CanId, CandumpLine};
        let trimmed = line.strip_suffix(b"\n").unwrap_or(line);
        match CandumpLine::parse(trimmed).map(|l| l.frame.id) {
            Ok(CanId::Standard(crate::drivers::dmi::DMI_CAN_ID)) => {
                self.dmi.push(line, arrival_ns, mono_ns)
            }
            Ok(CanId::Standard(crate::drivers::events::EVENT_CAN_ID)) => {
                self.events.push(line, arrival_ns, mono_ns)
            }
            _ => {
                self.other.fetch_add(1, Relaxed);
            }
        }
    }
}

/// Keeps the bus module's clock helpers at hand for driver code.
pub use bus::{mono_ns, unix_now_ns};
