use super::*;
use crate::bus::payload::unix_now_ns;
use crate::capture::foxglove::Timestamp;
use crate::capture::{CaptureOptions, CaptureWriter};
use std::collections::BTreeMap;

const T0: u64 = 1_700_000_000_000_000_000;
const PERIOD: u64 = 100_000_000;

fn image(k: u64, w: u32, h: u32, step: u32, encoding: &str) -> RawImage {
    RawImage {
        timestamp: Some(Timestamp::from_unix_ns(T0 + k * PERIOD)),
        width: w,
        height: h,
        encoding: encoding.into(),
        step,
        data: (0..step * h).map(|i| (i as u64 * 7 + k) as u8).collect(),
        frame_id: "camera".into(),
    }
}

/// A capture with six camera messages (the third with padded rows, the fifth not
/// Bayer) and DMI traffic between them. Frames arrive 3 ms after their exposure.
fn write_capture(path: &Path) -> Vec<RawImage> {
    let mut w = CaptureWriter::create(path, CaptureOptions::default()).unwrap();
    let none = BTreeMap::new();
    let cam = w
        .add_raw_image_channel(capture::TOPIC_CAMERA, &none)
        .unwrap();
    let dmi = w
        .add_raw_channel(capture::TOPIC_DMI, capture::ENC_CANDUMP, &none)
        .unwrap();
    let mut sent = Vec::new();
    for k in 0..6u64 {
        let img = match k {
            2 => image(k, 6, 4, 8, BAYER_RGGB8),
            4 => image(k, 6, 4, 18, "rgb8"),
            _ => image(k, 6, 4, 6, BAYER_RGGB8),
        };
        let t = T0 + k * PERIOD + 3_000_000;
        w.write(cam, t, t, &img.encode_to_vec()).unwrap();
        w.write(dmi, t + 1, t + 1, b"can0 310#0000000000000000\n")
            .unwrap();
        sent.push(img);
    }
    w.finish().unwrap();
    sent
}

type Frames = Vec<(FrameMeta, Vec<u8>)>;

fn replay(path: &Path, pacing: Pacing) -> (io::Result<()>, Frames, CameraCounters) {
    let counters = CameraCounters::default();
    let (_tx, rx) = watch::channel(false);
    let mut got = Vec::new();
    let r = run_camera(
        CaptureFrameSource::new(path, pacing),
        |m, px| got.push((*m, px.to_vec())),
        &counters,
        rx,
    );
    (r, got, counters)
}

#[test]
fn capture_replay_yields_the_recorded_frames() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cap.mcap");
    let sent = write_capture(&path);
    let (r, got, counters) = replay(&path, Pacing::AsFastAsPossible);
    r.unwrap();
    assert_eq!(got.len(), 5);
    assert_eq!(LinkCounters::get(&counters.rejected), 1);
    // The rejected frame's sequence counts: no drop, no reset.
    assert_eq!(LinkCounters::get(&counters.dropped), 0);
    assert_eq!(LinkCounters::get(&counters.sequence_resets), 0);
    assert_eq!(LinkCounters::get(&counters.link.reads), 5);
    assert_eq!(LinkCounters::get(&counters.link.bytes), 5 * 24);
    assert_eq!(counters.link.state(), link_state::REPLAY);
    let seqs: Vec<u32> = got.iter().map(|(m, _)| m.sequence).collect();
    assert_eq!(seqs, [0, 1, 2, 3, 5]);
    for (m, px) in &got {
        let k = u64::from(m.sequence);
        assert_eq!((m.width, m.height), (6, 4));
        assert_eq!(px.len(), 24);
        assert_eq!(m.exposure_unix_ns, (T0 + k * PERIOD) as i64);
        assert_eq!(m.arrival_ns, (T0 + k * PERIOD + 3_000_000) as i64);
        let img = &sent[k as usize];
        let rows: Vec<u8> = img
            .data
            .chunks_exact(img.step as usize)
            .flat_map(|r| r[..6].to_vec())
            .collect();
        assert_eq!(px, &rows, "frame {k}");
    }
    // The padded frame lost its padding.
    assert_ne!(sent[2].data.len(), got[2].1.len());
}

#[test]
fn capture_replay_at_real_time_takes_the_recorded_time() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cap.mcap");
    write_capture(&path);
    let t = Instant::now();
    let (r, got, _) = replay(&path, Pacing::RealTime);
    r.unwrap();
    assert_eq!(got.len(), 5);
    // First to last arrival: 5 periods.
    assert!(
        t.elapsed() >= Duration::from_nanos(5 * PERIOD),
        "{:?}",
        t.elapsed()
    );
}

#[test]
fn a_missing_capture_ends_the_replay_with_its_error() {
    let (r, got, counters) = replay(Path::new("/nonexistent.mcap"), Pacing::default());
    assert!(r.is_err());
    assert!(got.is_empty());
    assert_eq!(LinkCounters::get(&counters.link.errors), 1);
}

/// A live camera whose frames come from a script: sequence numbers, errors, and
/// failed opens.
#[derive(Debug)]
struct Scripted {
    opens: Vec<io::Result<()>>,
    reads: Vec<io::Result<FrameRead>>,
}

impl FrameSource for Scripted {
    fn name(&self) -> &str {
        "scripted"
    }
    fn is_replay(&self) -> bool {
        false
    }
    fn open(&mut self) -> io::Result<()> {
        if self.opens.is_empty() {
            Ok(())
        } else {
            self.opens.remove(0)
        }
    }
    fn close(&mut self) {}
    fn next_frame(&mut self, buf: &mut Vec<u8>) -> io::Result<FrameRead> {
        if self.reads.is_empty() {
            return Ok(FrameRead::Idle);
        }
        let r = self.reads.remove(0);
        if let Ok(FrameRead::Frame(m)) = &r {
            buf.clear();
            buf.resize((m.width * m.height) as usize, m.sequence as u8);
        }
        r
    }
}

fn frame(sequence: u32) -> io::Result<FrameRead> {
    Ok(FrameRead::Frame(FrameMeta {
        width: 4,
        height: 2,
        sequence,
        ..FrameMeta::default()
    }))
}

#[test]
fn sequence_gaps_count_drops_and_failures_reopen() {
    let src = Scripted {
        opens: vec![Err(io::Error::other("no camera yet")), Ok(())],
        reads: vec![
            frame(10),
            frame(11),
            frame(14), // 2 lost
            Ok(FrameRead::Rejected { sequence: 15 }),
            frame(16),
            frame(16), // repeated
            Err(io::Error::other("unplugged")),
            // Reopened: the stream restarts at 0, which is no gap.
            frame(0),
            frame(u32::MAX),
            frame(1), // 1 lost across the wrap
        ],
    };
    let counters = CameraCounters::default();
    let (stop, rx) = watch::channel(false);
    let mut seqs = Vec::new();
    let mut sizes = Vec::new();
    let done = {
        let seqs = &mut seqs;
        let sizes = &mut sizes;
        let counters = &counters;
        std::thread::scope(|s| {
            let h = s.spawn(move || {
                run_camera_with_retry(
                    src,
                    |m, px| {
                        seqs.push(m.sequence);
                        sizes.push(px.len());
                    },
                    counters,
                    rx,
                    Duration::from_millis(10),
                )
            });
            let t = Instant::now();
            while LinkCounters::get(&counters.link.reads) < 8 {
                assert!(t.elapsed() < Duration::from_secs(10));
                std::thread::sleep(Duration::from_millis(5));
            }
            stop.send(true).unwrap();
            h.join().unwrap()
        })
    };
    done.unwrap();
    assert_eq!(seqs, [10, 11, 14, 16, 16, 0, u32::MAX, 1]);
    assert!(sizes.iter().all(|&n| n == 8));
    assert_eq!(LinkCounters::get(&counters.dropped), 2 + 1);
    // The repeat, and the jump back to u32::MAX.
    assert_eq!(LinkCounters::get(&counters.sequence_resets), 2);
    assert_eq!(LinkCounters::get(&counters.rejected), 1);
    // One failed open, one read error.
    assert_eq!(LinkCounters::get(&counters.link.errors), 2);
    assert_eq!(LinkCounters::get(&counters.link.opens), 2);
    assert_eq!(LinkCounters::get(&counters.link.reconnects), 1);
}

#[test]
fn monotonic_stamps_convert_to_the_system_clock() {
    use rustix::time::{ClockId, clock_gettime};
    let offset = realtime_minus_monotonic_ns();
    let mono = timespec_ns(clock_gettime(ClockId::Monotonic));
    let unix = monotonic_to_unix_ns(mono, offset);
    let now = unix_now_ns();
    assert!((now - unix).abs() < 1_000_000, "{} ns apart", now - unix);
    // The monotonic clock starts near boot, the Unix epoch decades earlier.
    assert!(offset > 1_000_000_000 * 86_400 * 365 * 30);
}
