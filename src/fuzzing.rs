//! Fuzz harnesses: one function per `cargo fuzz` target (`fuzz/fuzz_targets/`), so the
//! fuzzer and the stable regression test (`tests/fuzz_regressions.rs`) run the very
//! same code on the very same parsers the daemon and `georef replay` use.
//!
//! Each harness takes arbitrary bytes, feeds them through the parser and panics (the
//! fuzzer's "finding") when an invariant that must hold for *any* input breaks:
//!
//! * no panic, no arithmetic overflow (the fuzz build keeps overflow checks on);
//! * bounded memory (the stream decoders own fixed buffers; the capture reader must
//!   not trust a length field for an allocation);
//! * counters consistent with what came out (every frame decoded or counted rejected);
//! * decoded values finite and within their physical range;
//! * stream decoders: the same bytes fed in pieces of random size give the same
//!   output as fed in one piece (the first two input bytes choose the split points).
//!
//! Hidden from the docs: this is test machinery, not API.

use crate::capture::decode::{DecodeOptions, Decoded, decode_reader};
use crate::capture::reader::{CaptureItem, CaptureReader};
use crate::config::Config;
use crate::daemon::can::{format_slcan, parse_slcan};
use crate::daemon::config::DaemonConfig;
use crate::drivers::can::{CanFrame, CandumpLine, CandumpReader};
use crate::drivers::dmi::{DmiDecoder, DmiDecoderConfig};
use crate::drivers::events::EventDecoder;
use crate::drivers::laser::{LaserDecoder, LaserReading, MAX_CHANNELS, RANGE_UNIT_M, frame_len};
use crate::drivers::ln200::hdlc::Deframer;
use crate::drivers::ln200::payload::{Frame, PAYLOAD_LEN};
use crate::drivers::ln200::{LinkMode, Ln200Config, Ln200Decoder, Ln200Sample, MAX_FRAME};
use crate::drivers::nmea::{FixPolicy, NmeaDecoder, NmeaEpoch};
use crate::output::gpsd::{MAX_REQUEST_BYTES, RequestSession};
use std::io::Cursor;

/// Splits a fuzz input into a split-point seed (the first two bytes) and the stream.
fn seed_and_body(data: &[u8]) -> (u32, &[u8]) {
    match data {
        [a, b, rest @ ..] => (u32::from(*a) << 8 | u32::from(*b), rest),
        _ => (0, data),
    }
}

/// `body` cut into pieces of pseudo-random length (1 to a seed-chosen maximum of
/// 1–256 bytes), from a xorshift generator seeded by `seed`.
pub fn pieces(seed: u32, body: &[u8]) -> Vec<&[u8]> {
    let max = (seed >> 8) as usize + 1;
    let mut x = seed.wrapping_mul(0x9E37_79B9) | 1;
    let mut out = Vec::new();
    let mut rest = body;
    while !rest.is_empty() {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        let n = (x as usize % max + 1).min(rest.len());
        let (a, b) = rest.split_at(n);
        out.push(a);
        rest = b;
    }
    out
}

fn finite3(v: &nalgebra::Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A receive time for each piece that a real line could produce: the read ends no
/// earlier than its bytes took on the line after the previous read, plus a
/// seed-chosen host delay (0–2.55 ms). Starts at a plausible Unix time (2024).
fn line_times(seed: u32, pieces: &[&[u8]], byte_ns: u64) -> Vec<u64> {
    let mut t: u64 = 1_700_000_000_000_000_000;
    let mut x = seed.wrapping_mul(0x85EB_CA6B) | 1;
    pieces
        .iter()
        .map(|p| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            t += p.len() as u64 * byte_ns + u64::from(x % 256) * 10_000;
            t
        })
        .collect()
}

/// LN-200 synchronous-serial stream: HDLC deframer, payload decoder and frame clock
/// through [`Ln200Decoder`], as the daemon's IMU port and the capture decoder run it.
pub fn ln200_stream(data: &[u8]) {
    let (seed, body) = seed_and_body(data);
    let parts = pieces(seed, body);

    // The deframer alone: chunking must not change frames or counters.
    let mut whole = Deframer::<MAX_FRAME>::new();
    let mut frames_whole: Vec<Vec<u8>> = Vec::new();
    whole.push(body, |p| frames_whole.push(p.to_vec()));
    let mut split = Deframer::<MAX_FRAME>::new();
    let mut frames_split: Vec<Vec<u8>> = Vec::new();
    for p in &parts {
        split.push(p, |f| frames_split.push(f.to_vec()));
    }
    assert_eq!(
        frames_whole, frames_split,
        "deframer output depends on chunking"
    );
    assert_eq!(
        whole.stats, split.stats,
        "deframer counters depend on chunking"
    );
    assert_eq!(whole.stats.frames, frames_whole.len() as u64);
    for f in &frames_whole {
        assert!(f.len() + 2 <= MAX_FRAME, "frame longer than the cap");
    }

    // The receiver with line-consistent receive times.
    let cfg = Ln200Config::default();
    let byte_ns = (8e9 / cfg.bit_rate_bps) as u64;
    let times = line_times(seed, &parts, byte_ns);
    let mut dec = Ln200Decoder::new(cfg);
    let mut out: Vec<Ln200Sample> = Vec::new();
    for (p, t) in parts.iter().zip(&times) {
        dec.push(p, *t, |s| out.push(s));
    }
    let s = dec.stats;
    assert_eq!(
        s.link, whole.stats,
        "decoder's link counters differ from the deframer's"
    );
    assert_eq!(s.samples, out.len() as u64);
    assert_eq!(
        s.samples + s.checksum_errors,
        s.link.frames,
        "every good HDLC frame is a sample or a checksum error"
    );
    let lost: u64 = out.iter().map(|x| u64::from(x.lost_before)).sum();
    assert_eq!(lost, s.lost_frames);
    assert!(s.clock_restarts <= s.samples);
    check_ln200_samples(&out);
}

fn check_ln200_samples(out: &[Ln200Sample]) {
    // |Δθ| ≤ 2¹⁵ × 2⁻¹⁹ rad, |Δv| ≤ 2¹⁵ × 2⁻¹⁴ m/s per frame.
    for s in out {
        assert!(s.t.is_finite(), "sample time {}", s.t);
        assert!(finite3(&s.dtheta_b) && finite3(&s.dvel_b));
        assert!(s.dtheta_b.amax() <= 2f64.powi(-4) && s.dvel_b.amax() <= 2.0);
    }
    for w in out.windows(2) {
        // Sample times are of week: compare only within one week.
        if (w[1].t - w[0].t).abs() < 302_400.0 {
            assert!(
                w[1].t > w[0].t,
                "sample times not increasing: {} then {}",
                w[0].t,
                w[1].t
            );
        }
    }
}

/// The LN-200 payload decoder on its own, and the `frames` link mode (one frame per
/// read, optionally with its FCS) with each piece as one read.
pub fn ln200_payload(data: &[u8]) {
    if let Ok(f) = Frame::decode(data) {
        assert_eq!(data.len(), PAYLOAD_LEN);
        assert_eq!(&f.encode()[..], data, "decode → encode is not the identity");
        let (dth, dv) = f.increments(&Ln200Config::default().scale());
        assert!(finite3(&dth) && finite3(&dv));
    }
    let (seed, body) = seed_and_body(data);
    let parts = pieces(seed, body);
    let cfg = Ln200Config {
        link: LinkMode::Frames,
        ..Ln200Config::default()
    };
    // A read of n bytes takes n × 8 µs on the 1 Mbit/s line.
    let times = line_times(seed, &parts, 8000);
    let mut dec = Ln200Decoder::new(cfg);
    let mut out: Vec<Ln200Sample> = Vec::new();
    for (p, t) in parts.iter().zip(&times) {
        let before = out.len();
        dec.push(p, *t, |s| out.push(s));
        assert!(
            out.len() - before <= 1,
            "more than one sample from one read"
        );
    }
    let s = dec.stats;
    assert_eq!(s.samples, out.len() as u64);
    assert_eq!(
        s.samples + s.checksum_errors + s.bad_reads,
        parts.len() as u64,
        "every read is a sample, a checksum error or a bad read"
    );
    check_ln200_samples(&out);
}

/// NMEA 0183: framing, checksum, GGA/RMC/GST/VTG parsing, epoch assembly, and the
/// fix the estimator would get from each epoch.
pub fn nmea(data: &[u8]) {
    let (seed, body) = seed_and_body(data);
    let run = |parts: &[&[u8]]| {
        let mut dec = NmeaDecoder::default();
        let mut out: Vec<NmeaEpoch> = Vec::new();
        for p in parts {
            dec.push(0, p, |e| out.push(e));
        }
        dec.flush(|e| out.push(e));
        (out, dec.stats)
    };
    let (whole, stats) = run(&[body]);
    let (split, stats_split) = run(&pieces(seed, body));
    assert_eq!(whole, split, "NMEA epochs depend on chunking");
    assert_eq!(stats, stats_split, "NMEA counters depend on chunking");
    assert_eq!(stats.epochs, whole.len() as u64);
    assert!(stats.epochs_without_fix <= stats.epochs);
    let policy = FixPolicy::default();
    for e in &whole {
        for v in [
            e.lat_rad,
            e.lon_rad,
            e.alt_msl_m,
            e.geoid_sep_m,
            e.hdop,
            e.sog_mps,
            e.cog_rad,
        ]
        .into_iter()
        .flatten()
        {
            assert!(v.is_finite(), "non-finite value in {e:?}");
        }
        if let Some(g) = e.gps {
            assert!(g.sow.is_finite() && (0.0..604_800.0).contains(&g.sow));
        }
        if let Ok(f) = e.fix(&policy) {
            assert!(f.t.is_finite());
            assert!(
                f.pos.lat.abs() <= std::f64::consts::FRAC_PI_2
                    && f.pos.lon.abs() <= std::f64::consts::PI
                    && f.pos.h.is_finite(),
                "fix outside the globe: {:?}",
                f.pos
            );
            assert!(f.sigma_ned.iter().all(|s| s.is_finite() && *s > 0.0));
            if let Some(v) = f.v_n {
                assert!(finite3(&v));
                assert!(f.sigma_v_ned.iter().all(|s| s.is_finite() && *s > 0.0));
            }
        }
    }
}

/// CAN: candump-log lines (the DMI and event channels, the SocketCAN path), the DMI
/// (0x310) and tape-event (0x320) decoders on them, and slcan lines (USB adapters).
pub fn can(data: &[u8]) {
    let (seed, body) = seed_and_body(data);
    let parts = pieces(seed, body);
    let run = |parts: &[&[u8]]| {
        let mut r = CandumpReader::new();
        let mut out: Vec<(i64, CanFrame)> = Vec::new();
        for p in parts {
            r.push(7, p, |t, f| out.push((t, *f)));
        }
        (out, r.stats)
    };
    let (whole, stats) = run(&[body]);
    let (split, stats_split) = run(&parts);
    assert_eq!(whole, split, "candump frames depend on chunking");
    assert_eq!(stats, stats_split, "candump counters depend on chunking");
    assert_eq!(stats.frames, whole.len() as u64);
    for (_, f) in &whole {
        assert!(f.dlc <= 8 && f.data[usize::from(f.dlc)..].iter().all(|&b| b == 0));
    }

    // Every line: parse → format → parse gives the same frame (the time to the µs
    // that the log form keeps).
    for line in body.split(|&b| b == b'\n') {
        if let Ok(l) = CandumpLine::parse(line) {
            let text = l.to_string();
            let again = CandumpLine::parse(text.as_bytes())
                .unwrap_or_else(|e| panic!("{text:?} does not parse back: {e}"));
            assert_eq!(again.frame, l.frame);
            assert_eq!(again.iface(), l.iface());
            assert_eq!(
                again.t_unix_ns,
                l.t_unix_ns.map(|t| t.div_euclid(1000) * 1000)
            );
        }
        // The same line as an slcan adapter's (which ends lines at `\r`).
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if let Ok(f) = parse_slcan(line) {
            let mut out = Vec::new();
            format_slcan(&mut out, &f, None);
            assert_eq!(out.last(), Some(&b'\r'));
            let back = parse_slcan(&out[..out.len() - 1]);
            assert_eq!(back, Ok(f), "slcan {:?} does not parse back", out);
        }
    }

    // The device decoders on the same pieces, with receive times that can be
    // anything a capture holds (the first 8 bytes as a signed offset).
    let base = body
        .get(..8)
        .map_or(0, |b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8])));
    let mut dmi = DmiDecoder::new(DmiDecoderConfig::default());
    let mut events = EventDecoder::new(50_000);
    let (mut n_dmi, mut n_ev) = (0u64, 0u64);
    for (k, p) in parts.iter().enumerate() {
        let t = base.wrapping_add(k as i64 * 1_000_000);
        dmi.push(t, p, |_| n_dmi += 1);
        events.push(t, p, |_| n_ev += 1);
    }
    let d = dmi.stats;
    assert_eq!(d.frames, n_dmi);
    assert_eq!(
        d.frames + d.duplicates + d.wrong_dlc + d.other_ids,
        stats.frames,
        "every CAN frame is a DMI sample or counted"
    );
    assert_eq!(d.malformed_lines, stats.malformed + stats.overlong);
    let e = events.stats;
    assert_eq!(e.events, n_ev);
    assert_eq!(
        e.events + e.duplicates + e.wrong_dlc + e.other_ids,
        stats.frames
    );
}

/// The laser profiler's serial protocol.
pub fn laser(data: &[u8]) {
    let (seed, body) = seed_and_body(data);
    let run = |parts: &[&[u8]]| {
        let mut dec = LaserDecoder::new();
        let mut out: Vec<LaserReading> = Vec::new();
        for p in parts {
            dec.push(p, 5, |r| out.push(r));
            assert!(
                dec.pending() < frame_len(MAX_CHANNELS),
                "buffer beyond one frame"
            );
        }
        (out, dec.stats, dec.pending())
    };
    let (whole, stats, pending) = run(&[body]);
    let (split, stats_split, _) = run(&pieces(seed, body));
    assert_eq!(whole, split, "laser frames depend on chunking");
    assert_eq!(stats, stats_split, "laser counters depend on chunking");
    assert_eq!(stats.frames, whole.len() as u64);
    // Every byte fed is in a frame, skipped while hunting, or still buffered.
    let in_frames: usize = whole
        .iter()
        .map(|r| frame_len(r.frame.ranges_m.len()))
        .sum();
    assert_eq!(
        in_frames as u64 + stats.skipped_bytes + pending as u64,
        body.len() as u64,
        "laser bytes not accounted for"
    );
    let mut no_return = 0;
    for r in &whole {
        let n = r.frame.ranges_m.len();
        assert!((1..=MAX_CHANNELS).contains(&n));
        for x in &r.frame.ranges_m {
            match x {
                Some(m) => assert!(m.is_finite() && (0.0..=65535.0 * RANGE_UNIT_M).contains(m)),
                None => no_return += 1,
            }
        }
    }
    assert_eq!(stats.no_return, no_return);
}

/// One message as compared between two reads.
type MsgKey = (String, u32, u64, Vec<u8>, u64);

fn read_messages(bytes: &[u8]) -> Option<Vec<MsgKey>> {
    let mut r = CaptureReader::new(Cursor::new(bytes)).ok()?;
    let mut out = Vec::new();
    let mut last_end = 0;
    // A reader that stops advancing shows up as a libFuzzer timeout.
    loop {
        match r.next_item() {
            Ok(Some(CaptureItem::Message(m))) => {
                assert!(
                    m.end_offset <= bytes.len() as u64,
                    "message ends past the file"
                );
                assert!(m.end_offset >= last_end, "message offsets go backwards");
                last_end = m.end_offset;
                out.push((
                    m.channel.topic.clone(),
                    m.sequence,
                    m.log_time,
                    m.data,
                    m.end_offset,
                ));
            }
            Ok(Some(CaptureItem::Metadata { .. })) => {}
            Ok(None) | Err(_) => return Some(out),
        }
        assert!(r.offset() <= bytes.len() as u64);
    }
}

/// Any bytes as an MCAP capture: the linear reader (including its power-cut
/// handling) and the decoder `georef replay`, `capture info` and the tools use.
pub fn capture(data: &[u8]) {
    let Some(full) = read_messages(data) else {
        return;
    };
    // A copy cut short (a power loss): its messages are a prefix of the whole file's,
    // and, without compression (a cut zstd chunk is dropped whole), every message
    // that ended before the cut is kept.
    if !data.is_empty() {
        let cut = data.len() - 1 - usize::from(data[data.len() - 1]) % data.len();
        let part = read_messages(&data[..cut]).unwrap_or_default();
        assert!(
            part.len() <= full.len() && part[..] == full[..part.len()],
            "cut read is not a prefix"
        );
        if !data.windows(4).any(|w| w == b"zstd") {
            let kept = full.iter().filter(|m| m.4 <= cut as u64).count();
            assert_eq!(part.len(), kept, "messages before the cut lost");
        }
    }
    let Ok(reader) = CaptureReader::new(Cursor::new(data)) else {
        return;
    };
    let mut frames = 0u64;
    let Ok(d) = decode_reader(reader, "<fuzz>", &DecodeOptions::default(), |_, _| {
        frames += 1
    }) else {
        return;
    };
    check_decoded(&d);
    assert_eq!(d.frames.len() as u64, frames);
    if let Some(t) = &d.config_toml {
        let _ = Config::from_toml(t);
    }
}

fn check_decoded(d: &Decoded) {
    for s in &d.imu {
        assert!(s.t.is_finite() && s.dt.is_finite() && s.dt > 0.0);
        assert!(finite3(&s.dtheta_b) && finite3(&s.dvel_b));
    }
    for f in &d.gnss {
        assert!(f.t.is_finite() && f.pos.lat.is_finite() && f.pos.lon.is_finite());
        assert!(f.sigma_ned.iter().all(|s| s.is_finite() && *s > 0.0));
    }
    for f in &d.frames {
        assert!(f.t.is_finite());
    }
    for l in &d.laser {
        assert!(l.t.is_finite());
    }
    // Every sample decoded is integrated or refused (time not after the previous).
    assert_eq!(d.ln200.samples, d.imu.len() as u64 + d.imu_refused);
    assert_eq!(d.dmi_stats.frames, d.dmi.len() as u64);
    assert_eq!(d.event_stats.events, d.events.len() as u64);
    for c in &d.channels {
        assert!(c.messages > 0 && c.first_ns.is_some() && c.last_ns.is_some());
        assert!(c.longest_gap_ns == 0 || c.gaps > 0);
    }
}

/// The TOML configuration files: the navigation configuration (`georef.toml`), the
/// daemon's (the same file with its device sections) and the device configuration
/// a capture carries (`georef.devices`). Whatever is accepted must write back to
/// TOML that is accepted again and means the same.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cfg) = Config::from_toml(text) {
        let back = toml::to_string(&cfg)
            .unwrap_or_else(|e| panic!("accepted config does not serialise: {e}"));
        let again = Config::from_toml(&back)
            .unwrap_or_else(|e| panic!("written config not accepted: {e}\n{back}"));
        assert_eq!(toml::to_string(&again).ok().as_deref(), Some(back.as_str()));
    }
    // Parsing and validation (`from_toml` validates) must not panic.
    let _ = DaemonConfig::from_toml(text);
    if let Ok(dev) = crate::capture::devices::DeviceConfig::from_toml(text) {
        let back = dev.to_toml();
        let again = crate::capture::devices::DeviceConfig::from_toml(&back)
            .unwrap_or_else(|e| panic!("written devices not accepted: {e}\n{back}"));
        assert_eq!(again.to_toml(), back);
    }
}

/// gpsd client requests (`?WATCH=…;`, `?POLL;`, garbage) as the gpsd JSON server reads
/// them from a TCP client, in pieces of random size: the unanswered input never
/// exceeds [`MAX_REQUEST_BYTES`], and every answer is one JSON object per line with a
/// `class`.
pub fn gpsd_requests(data: &[u8]) {
    let (seed, body) = seed_and_body(data);
    let mut session = RequestSession::default();
    let (mut input, mut out) = (Vec::new(), String::new());
    for piece in pieces(seed, body) {
        input.extend_from_slice(piece);
        let close = session.feed(&mut input, &mut out);
        assert!(
            input.len() <= MAX_REQUEST_BYTES,
            "{} bytes held unanswered",
            input.len()
        );
        if close {
            assert!(input.is_empty(), "a closed client's input is dropped");
            break;
        }
    }
    for line in out.lines() {
        let v: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(e) => panic!("answer is not JSON ({e}): {line}"),
        };
        assert!(v.get("class").is_some(), "answer without a class: {line}");
    }
}
