use super::*;
use crate::app::capture_sim::{CaptureSimOptions, simulate_capture};
use crate::bus::{Delivery, unique_prefix};
use crate::capture::decode::{DecodeOptions, Decoded, decode_capture};
use crate::capture::{CaptureItem, CaptureReader, ReadEnd};
use crate::sim::scenario::Scenario;
use iceoryx2::port::publisher::Publisher;
use rand::{Rng, SeedableRng};
use std::io::Cursor;
use std::path::PathBuf;
use std::sync::Mutex;

/// The raw messages of a capture: (device, log time, bytes) in file order, and its
/// device and navigation configuration.
struct Source {
    raw: Vec<(u32, u64, Vec<u8>)>,
    devices_toml: String,
    config_toml: Option<String>,
}

fn device_of(topic: &str) -> Option<u32> {
    match topic {
        capture::TOPIC_LN200 => Some(device::LN200),
        capture::TOPIC_NMEA => Some(device::GPS),
        capture::TOPIC_DMI => Some(device::DMI),
        capture::TOPIC_EVENTS => Some(device::EVENTS),
        capture::TOPIC_CAMERA => Some(device::CAMERA),
        _ => None,
    }
}

/// A 90 s simulated demo capture without camera, and its raw messages.
fn demo_source(dir: &Path) -> (PathBuf, Source) {
    let path = dir.join("sim.mcap");
    let sc = Scenario::shipped("demo").unwrap().unwrap();
    let opts = CaptureSimOptions {
        duration_s: Some(90.0),
        no_camera: true,
        ..Default::default()
    };
    simulate_capture(&sc, &opts, &path).unwrap();
    let mut src = Source {
        raw: Vec::new(),
        devices_toml: String::new(),
        config_toml: None,
    };
    for item in capture::open(&path).unwrap() {
        match item.unwrap() {
            CaptureItem::Metadata { name, entries } => match name.as_str() {
                capture::META_DEVICES => src.devices_toml = entries["toml"].clone(),
                capture::META_CONFIG => src.config_toml = entries.get("toml").cloned(),
                _ => {}
            },
            CaptureItem::Message(m) => {
                if let Some(d) = device_of(&m.channel.topic) {
                    src.raw.push((d, m.log_time, m.data));
                }
            }
        }
    }
    assert!(!src.devices_toml.is_empty());
    (path, src)
}

type RawPublisher = Publisher<Ipc, [u8], SliceHeader>;

/// One publisher per device, each numbering its own messages from 0 (as the
/// drivers do).
struct RawPublishers {
    by_device: BTreeMap<u32, (RawPublisher, u64)>,
}

impl RawPublishers {
    fn new(bus: &Bus, devices: &[u32], delivery: Delivery) -> Self {
        let by_device = devices
            .iter()
            .map(|d| (*d, (bus.slice_publisher(Topic::Raw, delivery).unwrap(), 0)))
            .collect();
        Self { by_device }
    }

    fn send(&mut self, dev: u32, log_ns: u64, data: &[u8]) {
        let (p, seq) = self.by_device.get_mut(&dev).unwrap();
        let mut s = p.loan_slice_uninit(data.len()).unwrap();
        *s.user_header_mut() = SliceHeader {
            seq: *seq,
            arrival_ns: log_ns as i64,
            device: dev,
            ..Default::default()
        };
        s.write_from_slice(data).send().unwrap();
        *seq += 1;
    }
}

fn nav_msg(seq: u64, log_ns: u64) -> NavMsg {
    let mut m = NavMsg {
        seq,
        imu_arrival_ns: log_ns as i64,
        t: 1000.0 + seq as f64 * 0.005,
        week: 2380,
        mode: bus::mode::GNSS_AIDED,
        lat: 0.8 + seq as f64 * 1e-9,
        lon: 0.2,
        h: 300.0,
        v_n: [10.0, 1.0, 0.0],
        q_nb: [1.0, 0.0, 0.0, 0.0],
        sigma_pos_ned: [0.5, 0.6, 0.9],
        sigma_vel_ned: [0.02; 3],
        sigma_att: [1e-4; 3],
        ..Default::default()
    };
    m.pos_cov_ned[0] = 0.25;
    m.pos_cov_ned[4] = 0.36;
    m.pos_cov_ned[8] = 0.81;
    m
}

fn decode(path: &Path) -> Decoded {
    decode_capture(path, &DecodeOptions::default(), |_, _| {}).unwrap()
}

/// Every message of a capture in memory, and how the read ended.
fn read_bytes(bytes: &[u8]) -> (Vec<(String, u64, Vec<u8>)>, ReadEnd) {
    let mut r = CaptureReader::new(Cursor::new(bytes)).unwrap();
    let mut got = Vec::new();
    while let Some(item) = r.next_item().unwrap() {
        if let CaptureItem::Message(m) = item {
            got.push((m.channel.topic.clone(), m.log_time, m.data));
        }
    }
    (got, r.end.clone())
}

/// Drains until both queues are empty; returns the messages taken.
fn drain_all<W: Write + Seek>(
    rec: &mut Recorder<W>,
    bus: &Bus,
    raw: &Subscriber<Ipc, [u8], SliceHeader>,
    nav: &Subscriber<Ipc, NavMsg, ()>,
) -> usize {
    let mut n = 0;
    loop {
        match drain(rec, bus, raw, nav).unwrap() {
            0 => return n,
            k => n += k,
        }
    }
}

fn waits_for(what: &str, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Records `src` straight into `out` (no bus); returns the messages written.
fn write_direct<W: Write + Seek>(out: Fuse<W>, src: &Source) -> u64 {
    let mut rec = Recorder::new(
        out,
        "direct".into(),
        &src.devices_toml,
        src.config_toml.clone(),
        &RecorderOptions::default(),
        Arc::new(RecorderCounters::default()),
    )
    .unwrap();
    let mut seq: BTreeMap<u32, u64> = BTreeMap::new();
    for (dev, log_ns, data) in &src.raw {
        let s = seq.entry(*dev).or_default();
        let h = SliceHeader {
            seq: *s,
            arrival_ns: *log_ns as i64,
            device: *dev,
            ..Default::default()
        };
        *s += 1;
        rec.raw(&h, data).unwrap();
    }
    rec.finish().unwrap().messages
}

/// A simulated capture's raw chunks, published on the bus as the drivers would and
/// recorded, decode to exactly the same IMU samples, GNSS fixes, DMI samples and
/// tape events, with the same device and navigation configuration; each channel
/// holds the same bytes at the same log times; the solutions are all there; and
/// `georef replay` gives the same solutions on both files.
#[test]
fn a_recording_decodes_like_the_capture_it_was_fed() {
    let dir = tempfile::tempdir().unwrap();
    let (sim_path, src) = demo_source(dir.path());
    let rec_path = dir.path().join("recorded.mcap");
    let prefix = unique_prefix("georef-test-rec");
    let counters = Arc::new(RecorderCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let bus = Bus::new(&prefix).unwrap();
    let devices: Vec<u32> = src
        .raw
        .iter()
        .map(|r| r.0)
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut pubs = RawPublishers::new(&bus, &devices, Delivery::Lossless);
    let nav_pub = bus
        .publisher::<NavMsg>(Topic::Nav, Delivery::Lossless)
        .unwrap();
    let handle = spawn_recorder(
        &prefix,
        &rec_path,
        src.devices_toml.clone(),
        src.config_toml.clone(),
        &RecorderOptions::default(),
        counters.clone(),
        stop.clone(),
    )
    .unwrap();
    assert!(counters.recording.load(Ordering::Acquire));
    // The recorder connects to publishers on its first receive after they exist.
    std::thread::sleep(Duration::from_millis(200));
    let started = Instant::now();
    let mut navs = 0u64;
    let mut raw_bytes = 0u64;
    for (k, (dev, t, data)) in src.raw.iter().enumerate() {
        pubs.send(*dev, *t, data);
        raw_bytes += data.len() as u64;
        if *dev == device::LN200 && k % 2 == 0 {
            nav_pub.send_copy(nav_msg(navs, *t)).unwrap();
            navs += 1;
        }
    }
    stop.store(true, Ordering::Release);
    let summary = handle.join().unwrap().unwrap();
    let secs = started.elapsed().as_secs_f64();
    let file_bytes = std::fs::metadata(&rec_path).unwrap().len();
    eprintln!(
        "recorded {} messages, {:.1} MB payload, {:.1} MB file in {secs:.2} s: {:.0} MB/s",
        summary.messages,
        summary.bytes as f64 / 1e6,
        file_bytes as f64 / 1e6,
        file_bytes as f64 / 1e6 / secs
    );
    assert_eq!(summary.dropped, 0);
    assert_eq!(summary.messages, src.raw.len() as u64 + navs);
    assert_eq!(summary.sources["nav"].messages, navs);
    assert_eq!(
        summary.bytes,
        raw_bytes + navs * std::mem::size_of::<NavMsg>() as u64
    );
    assert_eq!(counters.messages.load(Ordering::Relaxed), summary.messages);
    assert!(!counters.recording.load(Ordering::Acquire));

    let a = decode(&sim_path);
    let b = decode(&rec_path);
    assert_eq!(b.end, ReadEnd::Complete);
    assert!(b.devices_from_capture);
    assert_eq!(b.devices, a.devices);
    assert_eq!(b.config_toml, a.config_toml);
    assert!(
        a.imu.len() > 5000 && a.gnss.len() > 20,
        "{} {}",
        a.imu.len(),
        a.gnss.len()
    );
    assert_eq!(b.imu, a.imu);
    assert_eq!(b.gnss, a.gnss);
    assert_eq!(b.dmi, a.dmi);
    assert_eq!(b.events, a.events);
    assert_eq!(b.ln200, a.ln200);

    // Per channel: the same bytes at the same log times, in the same order.
    let per_topic = |msgs: Vec<(String, u64, Vec<u8>)>| {
        let mut m: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
        for (topic, t, d) in msgs {
            m.entry(topic).or_default().push((t, d));
        }
        m
    };
    let sim = per_topic(read_bytes(&std::fs::read(&sim_path).unwrap()).0);
    let rec = per_topic(read_bytes(&std::fs::read(&rec_path).unwrap()).0);
    for topic in [
        capture::TOPIC_LN200,
        capture::TOPIC_NMEA,
        capture::TOPIC_DMI,
        capture::TOPIC_EVENTS,
    ] {
        assert_eq!(rec.get(topic), sim.get(topic), "{topic}");
    }
    assert_eq!(
        rec[capture::TOPIC_GPS_FIX].len(),
        sim[capture::TOPIC_GPS_FIX].len()
    );
    let fixes = &rec[crate::output::mcap::TOPIC_NAV_FIX];
    assert_eq!(fixes.len() as u64, navs);
    let last = foxglove::LocationFix::decode(fixes[fixes.len() - 1].1.as_slice()).unwrap();
    assert!((last.latitude - nav_msg(navs - 1, 0).lat.to_degrees()).abs() < 1e-12);
    assert!(
        !rec.contains_key(capture::TOPIC_RECORDER_GAPS),
        "no gaps, no gap records"
    );

    // The write path alone (no bus), with and without the sync per chunk (one per
    // second of log time): the recorder's own throughput to a file.
    for sync in [true, false] {
        let direct_path = dir.path().join("direct.mcap");
        let file = BufWriter::with_capacity(1 << 20, File::create(&direct_path).unwrap());
        let t = Instant::now();
        let messages = if sync {
            write_direct(Fuse::new(SyncedFile(file)), &src)
        } else {
            write_direct(Fuse::new(file), &src)
        };
        let secs = t.elapsed().as_secs_f64();
        let mb = std::fs::metadata(&direct_path).unwrap().len() as f64 / 1e6;
        let span_s = (src.raw[src.raw.len() - 1].1 - src.raw[0].1) as f64 * 1e-9;
        eprintln!(
            "write path alone (sync {sync}): {messages} messages, {mb:.1} MB in {secs:.3} s: {:.0} MB/s, {:.0}x real time",
            mb / secs,
            span_s / secs
        );
        assert_eq!(decode(&direct_path).imu, b.imu);
    }

    // `georef replay` on both files.
    use crate::app::capture_replay::replay_capture;
    use crate::app::replay::ReplayOptions;
    let ra = replay_capture(a, None, &ReplayOptions::default(), |_| Ok(())).unwrap();
    let rb = replay_capture(b, None, &ReplayOptions::default(), |_| Ok(())).unwrap();
    assert!(!ra.solutions.is_empty());
    assert_eq!(rb.solutions.len(), ra.solutions.len());
    assert_eq!(
        rb.solutions.last().map(|s| s.nav),
        ra.solutions.last().map(|s| s.nav)
    );
}

/// Messages the bus drops while the recorder is not draining (its queue full) are
/// counted exactly, per device and for nav, and written to `/recorder/gaps`; a
/// device that lost nothing shows no loss.
#[test]
fn forced_drops_are_counted_exactly() {
    let prefix = unique_prefix("georef-test-rec");
    let bus = Bus::new(&prefix).unwrap();
    let raw = bus.slice_subscriber(Topic::Raw).unwrap();
    let nav = bus.subscriber::<NavMsg>(Topic::Nav).unwrap();
    let counters = Arc::new(RecorderCounters::default());
    let devices = DeviceConfig::default().to_toml();
    let mut rec = Recorder::new(
        Fuse::new(Cursor::new(Vec::new())),
        "memory".into(),
        &devices,
        None,
        &RecorderOptions::default(),
        counters.clone(),
    )
    .unwrap();
    let mut pubs = RawPublishers::new(&bus, &[device::LN200, device::GPS], Delivery::Live);
    let nav_pub = bus.publisher::<NavMsg>(Topic::Nav, Delivery::Live).unwrap();
    let t0 = 1_761_436_782_000_000_000u64;
    let over_raw = 123u64;
    let over_nav = 37u64;
    // The recorder is stalled: the queues fill, the rest is dropped.
    for k in 0..bus::RAW_QUEUE_DEPTH as u64 + over_raw {
        pubs.send(device::LN200, t0 + k * 2_500_000, &[0x7e, k as u8]);
    }
    for k in 0..bus::QUEUE_DEPTH as u64 + over_nav {
        nav_pub.send_copy(nav_msg(k, t0 + k * 5_000_000)).unwrap();
    }
    for k in 0..10u64 {
        pubs.send(device::GPS, t0 + k * 100_000_000, b"$GPGGA\r\n");
    }
    let first = drain_all(&mut rec, &bus, &raw, &nav);
    assert_eq!(first, bus::RAW_QUEUE_DEPTH + bus::QUEUE_DEPTH + 10);
    assert_eq!(
        counters.dropped.load(Ordering::Relaxed),
        0,
        "not seen until the next message"
    );
    // The recorder catches up; the next message of each publisher shows the gap.
    pubs.send(device::LN200, t0 + 20_000_000_000, &[0x7e]);
    nav_pub
        .send_copy(nav_msg(
            bus::QUEUE_DEPTH as u64 + over_nav,
            t0 + 20_000_000_000,
        ))
        .unwrap();
    pubs.send(device::GPS, t0 + 20_000_000_000, b"$GPGGA\r\n");
    assert_eq!(drain_all(&mut rec, &bus, &raw, &nav), 3);
    assert_eq!(
        counters.dropped.load(Ordering::Relaxed),
        over_raw + over_nav
    );
    let summary = rec.finish().unwrap();
    assert_eq!(summary.dropped, over_raw + over_nav);
    let ln = &summary.sources["ln200"];
    assert_eq!(
        (ln.dropped, ln.gaps, ln.messages),
        (over_raw, 1, bus::RAW_QUEUE_DEPTH as u64 + 1)
    );
    assert_eq!(
        (summary.sources["nav"].dropped, summary.sources["nav"].gaps),
        (over_nav, 1)
    );
    assert_eq!(summary.sources["gps"].dropped, 0);
}

/// The gap records in the file say what was lost, per source.
#[test]
fn gap_records_are_written_to_the_file() {
    let prefix = unique_prefix("georef-test-rec");
    let bus = Bus::new(&prefix).unwrap();
    let raw = bus.slice_subscriber(Topic::Raw).unwrap();
    let nav = bus.subscriber::<NavMsg>(Topic::Nav).unwrap();
    let counters = Arc::new(RecorderCounters::default());
    let mut rec = Recorder::new(
        Fuse::new(Cursor::new(Vec::new())),
        "memory".into(),
        &DeviceConfig::default().to_toml(),
        None,
        &RecorderOptions::default(),
        counters.clone(),
    )
    .unwrap();
    let mut pubs = RawPublishers::new(&bus, &[device::DMI], Delivery::Live);
    let t0 = 1_761_436_782_000_000_000u64;
    // A publisher that skips seq 3..=7 (as a full queue does) and then restarts.
    for (k, seq) in [0u64, 1, 2, 8, 9, 0, 1].into_iter().enumerate() {
        pubs.by_device.get_mut(&device::DMI).unwrap().1 = seq;
        pubs.send(device::DMI, t0 + k as u64 * 1_000_000, b"can0 310#00\n");
    }
    drain_all(&mut rec, &bus, &raw, &nav);
    let s = rec.summary.sources["dmi"].clone();
    assert_eq!((s.messages, s.dropped, s.gaps, s.restarts), (7, 5, 1, 1));
    let w = rec.w.take().unwrap();
    let bytes = w.finish().unwrap().inner.into_inner();
    let (msgs, end) = read_bytes(&bytes);
    assert_eq!(end, ReadEnd::Complete);
    let gaps: Vec<serde_json::Value> = msgs
        .iter()
        .filter(|m| m.0 == capture::TOPIC_RECORDER_GAPS)
        .map(|m| serde_json::from_slice(&m.2).unwrap())
        .collect();
    assert_eq!(gaps.len(), 2);
    assert_eq!(gaps[0]["source"], "dmi");
    assert_eq!(gaps[0]["lost"], 5);
    assert_eq!(gaps[0]["seq"], 8);
    assert_eq!(gaps[0]["log_time_ns"], t0 + 3_000_000);
    assert_eq!(gaps[1]["restart"], true);
    assert_eq!(gaps[1]["lost"], 0);
}

/// A writer that takes `limit` bytes and then fails as a full disk does.
#[derive(Debug, Clone)]
struct FullDisk {
    data: Arc<Mutex<Vec<u8>>>,
    limit: usize,
}

impl Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut d = self.data.lock().unwrap();
        let room = self.limit.saturating_sub(d.len());
        if room == 0 {
            return Err(io::Error::from_raw_os_error(28)); // ENOSPC
        }
        let n = room.min(buf.len());
        d.extend_from_slice(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Seek for FullDisk {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        match pos {
            SeekFrom::Current(0) => Ok(self.data.lock().unwrap().len() as u64),
            _ => Err(io::Error::other("not seekable")),
        }
    }
}

/// A full disk stops the recording: an error, `recording` false, `errors` 1, no
/// panic, the publishers unaffected; what reached the disk reads back as a prefix
/// of what was sent. A file that cannot be written at all fails at the start.
#[test]
fn a_full_disk_stops_the_recording_cleanly() {
    let prefix = unique_prefix("georef-test-rec");
    let bus = Bus::new(&prefix).unwrap();
    let mut pubs = RawPublishers::new(&bus, &[device::LN200], Delivery::Live);
    let counters = Arc::new(RecorderCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let disk = FullDisk {
        data: Arc::new(Mutex::new(Vec::new())),
        limit: 256 * 1024,
    };
    let opts = RecorderOptions {
        flush_period: Duration::from_millis(20),
        ..Default::default()
    };
    let handle = spawn_recorder_to(
        &prefix,
        disk.clone(),
        "full disk".into(),
        DeviceConfig::default().to_toml(),
        None,
        &opts,
        counters.clone(),
        stop.clone(),
    )
    .unwrap();
    let t0 = 1_761_436_782_000_000_000u64;
    let mut sent = Vec::new();
    let mut k = 0u64;
    while counters.recording.load(Ordering::Acquire) {
        let data: Vec<u8> = (0..200).map(|i| (i as u64 + k) as u8).collect();
        pubs.send(device::LN200, t0 + k * 2_500_000, &data);
        sent.push(data);
        k += 1;
        if k.is_multiple_of(200) {
            // Paced, so the bus drops nothing and the file is a prefix of `sent`.
            waits_for("the recorder", || {
                counters.messages.load(Ordering::Relaxed) == k
                    || !counters.recording.load(Ordering::Acquire)
            });
        }
        assert!(k < 1_000_000, "the recorder never hit the full disk");
    }
    // The publisher goes on regardless.
    for _ in 0..10 {
        pubs.send(device::LN200, t0 + k * 2_500_000, &[1, 2, 3]);
        k += 1;
    }
    let err = handle.join().unwrap().unwrap_err();
    assert!(matches!(err, RecorderError::Write { .. }), "{err}");
    assert!(err.to_string().contains("full disk"), "{err}");
    assert_eq!(counters.errors.load(Ordering::Relaxed), 1);
    assert!(!counters.recording.load(Ordering::Acquire));
    let bytes = disk.data.lock().unwrap().clone();
    assert_eq!(bytes.len(), disk.limit);
    let (got, end) = read_bytes(&bytes);
    assert!(matches!(end, ReadEnd::Truncated { .. }), "{end:?}");
    let got: Vec<Vec<u8>> = got
        .into_iter()
        .filter(|m| m.0 == capture::TOPIC_LN200)
        .map(|m| m.2)
        .collect();
    assert!(got.len() > 100, "{}", got.len());
    assert_eq!(&got[..], &sent[..got.len()]);

    let none = Arc::new(RecorderCounters::default());
    let r = spawn_recorder(
        &prefix,
        Path::new("/dev/full"),
        DeviceConfig::default().to_toml(),
        None,
        &RecorderOptions::default(),
        none.clone(),
        stop,
    );
    assert!(
        matches!(r, Err(RecorderError::Write { .. })),
        "{:?}",
        r.map(|_| ())
    );
    assert!(!none.recording.load(Ordering::Acquire));
}

/// Within the flush period of wall time, what was recorded is on disk and readable
/// while the recorder still runs (a power cut loses at most that much); and a
/// finished recording cut at any byte still opens and yields a prefix of its
/// messages, and decodes to a prefix of its IMU samples.
#[test]
fn recordings_survive_cuts() {
    let dir = tempfile::tempdir().unwrap();
    let (_, src) = demo_source(dir.path());
    let rec_path = dir.path().join("recorded.mcap");
    let prefix = unique_prefix("georef-test-rec");
    let bus = Bus::new(&prefix).unwrap();
    let mut pubs = RawPublishers::new(
        &bus,
        &[device::LN200, device::GPS, device::DMI, device::EVENTS],
        Delivery::Live,
    );
    let counters = Arc::new(RecorderCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let opts = RecorderOptions {
        flush_period: Duration::from_millis(100),
        ..Default::default()
    };
    let handle = spawn_recorder(
        &prefix,
        &rec_path,
        src.devices_toml.clone(),
        src.config_toml.clone(),
        &opts,
        counters.clone(),
        stop.clone(),
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(100));
    // 0.3 s of log time: less than a chunk's span, so only the wall-clock flush
    // puts it on disk.
    let first: Vec<_> = src
        .raw
        .iter()
        .take_while(|r| r.1 < src.raw[0].1 + 300_000_000)
        .collect();
    for (dev, t, data) in &first {
        pubs.send(*dev, *t, data);
    }
    waits_for("the recorder", || {
        counters.messages.load(Ordering::Relaxed) == first.len() as u64
    });
    std::thread::sleep(Duration::from_millis(300));
    // No summary yet: the reader sees the data section end at a record boundary.
    let (on_disk, end) = read_bytes(&std::fs::read(&rec_path).unwrap());
    assert!(
        matches!(end, ReadEnd::Truncated { .. } | ReadEnd::Complete),
        "{end:?}"
    );
    let raw_on_disk = on_disk.iter().filter(|m| device_of(&m.0).is_some()).count();
    assert_eq!(
        raw_on_disk,
        first.len(),
        "everything is on disk after the flush period"
    );
    for (k, (dev, t, data)) in src.raw.iter().enumerate().skip(first.len()) {
        pubs.send(*dev, *t, data);
        if k.is_multiple_of(1000) {
            waits_for("the recorder", || {
                counters.messages.load(Ordering::Relaxed) == k as u64 + 1
            });
        }
    }
    waits_for("the recorder", || {
        counters.messages.load(Ordering::Relaxed) == src.raw.len() as u64
    });
    stop.store(true, Ordering::Release);
    handle.join().unwrap().unwrap();

    let bytes = std::fs::read(&rec_path).unwrap();
    let (all, end) = read_bytes(&bytes);
    assert_eq!(end, ReadEnd::Complete);
    let full_imu = decode(&rec_path).imu;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let cut_path = dir.path().join("cut.mcap");
    for n in 0..100 {
        let cut = rng.random_range(8..bytes.len());
        let (got, end) = read_bytes(&bytes[..cut]);
        assert!(
            matches!(end, ReadEnd::Truncated { .. } | ReadEnd::Complete),
            "cut at {cut}: {end:?}"
        );
        assert_eq!(&got[..], &all[..got.len()], "cut at {cut}");
        if n < 5 {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            let imu = decode(&cut_path).imu;
            assert_eq!(&imu[..], &full_imu[..imu.len()], "cut at {cut}");
        }
    }
}
