use super::*;
use crate::drivers::dmi::{DmiDecoder, DmiDecoderConfig, DmiFrame, DmiSample};
use crate::drivers::events::{EventDecoder, EventFrame, TapeEvent};
use proptest::prelude::*;
use std::sync::{Arc, Mutex};

const T0: i64 = 1_700_000_000_000_000_000;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// A `candump -L` log: 40 DMI frames at 100 Hz (seq 5 missing), an event frame every
/// 10th, and garbage: a bad line, an FD frame, an overlong line, a last line without
/// its newline.
fn write_log(path: &Path) {
    let mut s = String::new();
    for k in 0..40i64 {
        let t = T0 + k * 10_000_000;
        if k == 5 {
            continue;
        }
        let dmi = DmiFrame {
            count: 1000 * k as i32,
            latch_age_10us: 100,
            seq: k as u8,
            status: 0,
        };
        s += &format!("{}\n", CandumpLine::new(Some(t), "can0", dmi.to_can()));
        if k % 10 == 3 {
            let ev = EventFrame {
                counter: 7 + (k / 10) as u16,
                age_10us: 50,
                channel: 1,
            };
            s += &format!(
                "{}\n",
                CandumpLine::new(Some(t + 1_000), "can0", ev.to_can())
            );
        }
        if k == 20 {
            s += "this is not a frame\n(1700000000.2) can0 310##0112233\n";
            s += &"A".repeat(200);
            s += "\n";
        }
    }
    s += "(1700000001.000000) can0 123#42";
    std::fs::write(path, s).unwrap();
}

type Got = Vec<(Vec<u8>, i64)>;

fn replay(path: &Path, pacing: Pacing) -> (io::Result<()>, Got, CanCounters) {
    let counters = CanCounters::default();
    let mut got = Vec::new();
    let (_tx, rx) = watch::channel(false);
    let r = rt().block_on(run_can(
        CandumpLogSource::new(path, pacing),
        |b, t, _| got.push((b.to_vec(), t)),
        &counters,
        rx,
    ));
    (r, got, counters)
}

#[test]
fn candump_log_feeds_the_dmi_and_event_decoders() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bus.log");
    write_log(&path);
    let (r, got, counters) = replay(&path, Pacing::AsFastAsPossible);
    r.unwrap();
    // 39 DMI + 4 events + the last line; 3 garbage lines counted, not fatal.
    assert_eq!(got.len(), 44);
    assert_eq!(LinkCounters::get(&counters.rejected), 3);
    assert_eq!(LinkCounters::get(&counters.link.reads), 44);
    assert_eq!(LinkCounters::get(&counters.link.opens), 1);
    assert_eq!(LinkCounters::get(&counters.link.errors), 0);
    assert_eq!(counters.link.state(), link_state::REPLAY);
    let bytes: u64 = got.iter().map(|(b, _)| b.len() as u64).sum();
    assert_eq!(LinkCounters::get(&counters.link.bytes), bytes);
    // Compact lines, the time beside them: what the simulator's captures hold.
    assert_eq!(got[0].0, b"can0 310#0000000064000000\n");
    assert_eq!(got[0].1, T0);
    assert_eq!(
        got[43],
        (b"can0 123#42\n".to_vec(), 1_700_000_001_000_000_000)
    );

    let cfg = DmiDecoderConfig::default();
    let mut dmi = DmiDecoder::new(cfg);
    let mut events = EventDecoder::new(cfg.bus_latency_ns);
    let (mut samples, mut evs): (Vec<DmiSample>, Vec<TapeEvent>) = (Vec::new(), Vec::new());
    for (b, t) in &got {
        dmi.push(*t, b, |s| samples.push(s));
        events.push(*t, b, |e| evs.push(e));
    }
    assert_eq!(samples.len(), 39);
    assert_eq!((dmi.stats.lost, dmi.stats.malformed_lines), (1, 0));
    assert_eq!(dmi.stats.other_ids, 5);
    let s6 = samples[5];
    assert_eq!(s6.ticks, 6000);
    assert_eq!(
        s6.t_unix_ns,
        T0 + 60_000_000 - 1_000_000 - cfg.bus_latency_ns
    );
    assert_eq!(evs.iter().map(|e| e.id).collect::<Vec<_>>(), [7, 8, 9, 10]);
    assert_eq!(
        evs[0].t_unix_ns,
        T0 + 30_000_000 + 1_000 - 500_000 - cfg.bus_latency_ns
    );
    assert_eq!(events.stats.malformed_lines, 0);
}

#[test]
fn real_time_pacing_follows_the_log_timestamps() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bus.log");
    let f = CanFrame::new(CanId::Standard(0x310), &[0; 8]);
    let log: String = [0i64, 100, 250]
        .iter()
        .map(|ms| {
            format!(
                "{}\n",
                CandumpLine::new(Some(T0 + ms * 1_000_000), "can0", f)
            )
        })
        .collect();
    std::fs::write(&path, log).unwrap();
    let t = std::time::Instant::now();
    let (r, got, _) = replay(&path, Pacing::RealTime);
    r.unwrap();
    let paced = t.elapsed();
    assert_eq!(got.len(), 3);
    assert!(paced >= Duration::from_millis(250), "{paced:?}");
    let t = std::time::Instant::now();
    let (_, got, _) = replay(&path, Pacing::AsFastAsPossible);
    assert_eq!(got.len(), 3);
    assert!(
        t.elapsed() < Duration::from_millis(125),
        "{:?}",
        t.elapsed()
    );
}

#[test]
fn a_missing_log_ends_the_replay_with_its_error() {
    let (r, got, counters) = replay(Path::new("/nonexistent/bus.log"), Pacing::default());
    assert_eq!(r.unwrap_err().kind(), io::ErrorKind::NotFound);
    assert!(got.is_empty());
    assert_eq!(LinkCounters::get(&counters.link.errors), 1);
    assert_eq!(counters.link.state(), link_state::ERROR);
}

#[test]
fn slcan_lines_parse_and_bad_ones_are_rejected() {
    let f = parse_slcan(b"t3108E8030000F4010700").unwrap();
    assert_eq!(f.id, CanId::Standard(0x310));
    assert_eq!(f.payload(), &[0xE8, 3, 0, 0, 0xF4, 1, 7, 0]);
    let e = parse_slcan(b"T1ABCDEF02dead1234").unwrap();
    assert_eq!(
        (e.id, e.payload()),
        (CanId::Extended(0x1ABC_DEF0), &[0xDE, 0xAD][..])
    );
    assert_eq!(parse_slcan(b"t7FF0").unwrap().dlc, 0);
    use SlcanError::*;
    let cases: &[(&[u8], SlcanError)] = &[
        (b"", Kind),
        (b"V1013", Kind),
        (b"r3100", Remote),
        (b"t31", Short),
        (b"t3G08", IdHex),
        (b"t8000", IdRange),
        (b"T200000000", IdRange),
        (b"t3109", Dlc),
        (b"t310", Short),
        (b"t3102001", Short),
        (b"t3102zz00", DataHex),
        (b"t3101001", Trailing),
        (b"t3101001234x", Trailing),
    ];
    for (line, err) in cases {
        assert_eq!(
            parse_slcan(line),
            Err(*err),
            "{}",
            String::from_utf8_lossy(line)
        );
    }
}

#[test]
fn slcan_splitter_skips_replies_and_rejects_overlong_lines() {
    let mut sp = SlcanSplitter::default();
    let mut items = Vec::new();
    let mut bytes = b"\r\x07z\rt1231AB\rt12".to_vec();
    bytes.extend_from_slice(&[b'0'; 40]);
    bytes.extend_from_slice(b"\rt3210\r");
    sp.push(&bytes, |i| items.push(i));
    let f = |id, d: &[u8]| SlcanItem::Frame(CanFrame::new(CanId::Standard(id), d));
    assert_eq!(
        items,
        [
            SlcanItem::Reply,
            SlcanItem::Reply,
            SlcanItem::Reply,
            f(0x123, &[0xAB]),
            SlcanItem::Rejected,
            f(0x321, &[]),
        ]
    );
}

fn frame_strategy() -> impl Strategy<Value = CanFrame> {
    (
        any::<bool>(),
        any::<u32>(),
        prop::collection::vec(any::<u8>(), 0..=8),
    )
        .prop_map(|(ext, id, data)| {
            let id = if ext {
                CanId::Extended(id & 0x1FFF_FFFF)
            } else {
                CanId::Standard((id & 0x7FF) as u16)
            };
            CanFrame::new(id, &data)
        })
}

proptest! {
    #[test]
    fn slcan_format_parse_round_trip(f in frame_strategy(), stamp in prop::option::of(0u16..60000)) {
        let mut line = Vec::new();
        format_slcan(&mut line, &f, stamp);
        prop_assert_eq!(line.pop(), Some(b'\r'));
        prop_assert!(line.len() <= SLCAN_MAX_LINE);
        prop_assert_eq!(parse_slcan(&line), Ok(f));
    }

    /// Frames and replies in random chunks: every frame comes back in order.
    #[test]
    fn slcan_stream_in_chunks(
        frames in prop::collection::vec(frame_strategy(), 1..20),
        chunks in prop::collection::vec(1usize..16, 1..20),
    ) {
        let mut bytes = b"\r\r".to_vec();
        for f in &frames {
            format_slcan(&mut bytes, f, None);
        }
        let mut sp = SlcanSplitter::default();
        let mut got = Vec::new();
        let (mut rest, mut i) = (&bytes[..], 0);
        while !rest.is_empty() {
            let n = chunks[i % chunks.len()].min(rest.len());
            sp.push(&rest[..n], |item| if let SlcanItem::Frame(f) = item { got.push(f) });
            rest = &rest[n..];
            i += 1;
        }
        prop_assert_eq!(got, frames);
    }
}

/// The adapter's end of a pseudo-terminal: the driver opens `link`, which points at
/// the pty's device node.
struct Adapter {
    master: std::fs::File,
}

impl Adapter {
    fn new(link: &Path) -> Self {
        use rustix::pty::OpenptFlags;
        let master = rustix::pty::openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY).unwrap();
        rustix::pty::grantpt(&master).unwrap();
        rustix::pty::unlockpt(&master).unwrap();
        let name = rustix::pty::ptsname(&master, Vec::new()).unwrap();
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(name.to_str().unwrap(), link).unwrap();
        Self {
            master: master.into(),
        }
    }

    /// Reads what the driver sent until the channel-open command.
    fn read_init(&mut self) -> Vec<u8> {
        use std::io::Read as _;
        let mut got = Vec::new();
        let mut b = [0u8; 64];
        while !got.ends_with(b"O\r") {
            let n = self.master.read(&mut b).unwrap();
            assert!(n > 0);
            got.extend_from_slice(&b[..n]);
        }
        got
    }

    fn send(&mut self, bytes: &[u8]) {
        use std::io::Write as _;
        self.master.write_all(bytes).unwrap();
    }
}

fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let t = std::time::Instant::now();
    while !cond() {
        assert!(t.elapsed() < Duration::from_secs(10), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// An slcan adapter that is missing at start, appears, sends frames, is unplugged
/// (pty closed) and comes back: the driver retries, initialises the adapter each
/// time, bridges its frames, counts the reconnect and stops on shutdown.
#[test]
fn slcan_adapter_is_opened_when_it_appears_and_reopened_after_unplugging() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyCAN");
    let counters = Arc::new(CanCounters::default());
    let got: Arc<Mutex<Got>> = Arc::default();
    let (stop, rx) = watch::channel(false);
    let driver = {
        let (link, counters, got) = (link.clone(), counters.clone(), got.clone());
        std::thread::spawn(move || {
            let src = SlcanSource::new(&link, 500_000, "slcan0").unwrap();
            rt().block_on(run_can_with_retry(
                src,
                |b, t, _| got.lock().unwrap().push((b.to_vec(), t)),
                &counters,
                rx,
                Duration::from_millis(20),
            ))
        })
    };
    wait_until("a failed open", || {
        LinkCounters::get(&counters.link.errors) >= 1
    });
    assert_eq!(counters.link.state(), link_state::ERROR);

    let dmi = |seq: u8| DmiFrame {
        count: i32::from(seq) * 10,
        latch_age_10us: 0,
        seq,
        status: 0,
    };
    let mut line = Vec::new();
    let mut adapter = Adapter::new(&link);
    assert_eq!(adapter.read_init(), b"C\rS6\rO\r");
    let before = crate::bus::payload::unix_now_ns();
    format_slcan(&mut line, &dmi(1).to_can(), Some(1234));
    line.extend_from_slice(b"\r\x07garbage\r");
    format_slcan(&mut line, &dmi(2).to_can(), None);
    adapter.send(&line);
    wait_until("two frames", || got.lock().unwrap().len() == 2);
    assert_eq!(LinkCounters::get(&counters.rejected), 1);
    assert_eq!(counters.link.state(), link_state::STREAMING);
    {
        let g = got.lock().unwrap();
        assert_eq!(g[0].0, b"slcan0 310#0A00000000000100\n");
        assert!(g[0].1 >= before && g[0].1 <= crate::bus::payload::unix_now_ns());
    }

    let errors = LinkCounters::get(&counters.link.errors);
    drop(adapter);
    wait_until("the hang-up", || {
        LinkCounters::get(&counters.link.errors) > errors
    });
    let mut adapter = Adapter::new(&link);
    assert_eq!(adapter.read_init(), b"C\rS6\rO\r");
    line.clear();
    format_slcan(&mut line, &dmi(3).to_can(), None);
    adapter.send(&line);
    wait_until("the third frame", || got.lock().unwrap().len() == 3);
    assert_eq!(LinkCounters::get(&counters.link.reconnects), 1);
    assert_eq!(LinkCounters::get(&counters.link.opens), 2);

    stop.send(true).unwrap();
    driver.join().unwrap().unwrap();
    let mut dec = DmiDecoder::new(DmiDecoderConfig::default());
    let mut ticks = Vec::new();
    for (b, t) in got.lock().unwrap().iter() {
        dec.push(*t, b, |s| ticks.push(s.ticks));
    }
    assert_eq!(ticks, [10, 20, 30]);
}

#[test]
fn shutdown_stops_a_live_source_that_never_opens() {
    let counters = CanCounters::default();
    let (stop, rx) = watch::channel(false);
    let src = SlcanSource::new(Path::new("/nonexistent/tty"), 250_000, "slcan0").unwrap();
    let t = std::time::Instant::now();
    rt().block_on(async {
        let run = run_can(src, |_, _, _| {}, &counters, rx);
        let stop_later = async {
            tokio::time::sleep(Duration::from_millis(50)).await;
            let _ = stop.send(true);
        };
        let (r, ()) = tokio::join!(run, stop_later);
        r.unwrap();
    });
    // Stopped inside the 2 s retry wait, after one failed open.
    assert!(t.elapsed() < Duration::from_secs(1));
    assert_eq!(LinkCounters::get(&counters.link.errors), 1);
    assert!(SlcanSource::new(Path::new("x"), 123, "slcan0").is_err());
}
