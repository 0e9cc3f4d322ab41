//! Writes the seed corpus of the fuzz targets (`fuzz/corpus/TARGET/`) from a short
//! simulated capture and the shipped configuration files:
//!
//! ```text
//! cargo run --release --example fuzz_seeds -- fuzz/seeds
//! ```
//!
//! then minimise into the committed corpus (`cargo fuzz cmin TARGET fuzz/seeds/TARGET`,
//! see `fuzz/README.md`). Stream seeds start with the two bytes the harnesses read as
//! their split-point seed (`georef::fuzzing`).

use anyhow::{Context, Result};
use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::capture::devices::DeviceConfig;
use georef::capture::foxglove::{RawImage, Timestamp};
use georef::capture::writer::{CaptureOptions, CaptureWriter, ChunkCompression};
use georef::capture::{self, CaptureItem};
use georef::daemon::can::format_slcan;
use georef::drivers::can::CandumpLine;
use georef::drivers::ln200::MAX_FRAME;
use georef::drivers::ln200::hdlc::{Deframer, fcs};
use georef::sim::scenario::Scenario;
use prost::Message as _;
use std::collections::BTreeMap;
use std::path::Path;

fn write(dir: &Path, target: &str, name: &str, bytes: &[u8]) -> Result<()> {
    let d = dir.join(target);
    std::fs::create_dir_all(&d)?;
    std::fs::write(d.join(name), bytes)?;
    Ok(())
}

/// Two split-seed bytes, then the stream.
fn stream(prefix: [u8; 2], parts: &[Vec<u8>]) -> Vec<u8> {
    let mut v = prefix.to_vec();
    for p in parts {
        v.extend_from_slice(p);
    }
    v
}

fn main() -> Result<()> {
    let out = std::env::args()
        .nth(1)
        .context("usage: fuzz_seeds OUT_DIR")?;
    let out = Path::new(&out);
    let tmp = std::env::temp_dir().join(format!("georef-fuzz-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let cap = tmp.join("seed.mcap");
    let sc = Scenario::shipped("cross-slope").context("no cross-slope scenario")??;
    simulate_capture(
        &sc,
        &CaptureSimOptions {
            duration_s: Some(3.0),
            no_camera: true,
            ..Default::default()
        },
        &cap,
    )?;

    // Every message's bytes, by topic, and the metadata records.
    let mut by_topic: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    let mut metadata = Vec::new();
    for item in capture::open(&cap)? {
        match item? {
            CaptureItem::Message(m) => by_topic
                .entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, m.data)),
            CaptureItem::Metadata { name, entries } => metadata.push((name, entries)),
        }
    }
    let topic = |t: &str| -> Vec<Vec<u8>> {
        by_topic
            .get(t)
            .map(|v| v.iter().map(|m| m.1.clone()).collect())
            .unwrap_or_default()
    };

    let imu = topic(capture::TOPIC_LN200);
    for (k, w) in imu.chunks(3).take(6).enumerate() {
        write(
            out,
            "ln200_stream",
            &format!("hdlc-{k}"),
            &stream([k as u8 * 37, 9], w),
        )?;
    }
    let mut deframer = Deframer::<MAX_FRAME>::new();
    let mut payloads = Vec::new();
    for m in imu.iter().take(40) {
        deframer.push(m, |p| payloads.push(p.to_vec()));
    }
    for (k, p) in payloads.iter().step_by(8).enumerate() {
        write(out, "ln200_payload", &format!("payload-{k}"), p)?;
        // `frames` mode: one 28-byte read (payload + FCS) per piece.
        let mut read = p.clone();
        read.extend_from_slice(&fcs(p).to_le_bytes());
        let mut v = vec![0, 0];
        for _ in 0..3 {
            v.extend_from_slice(&read);
        }
        write(out, "ln200_payload", &format!("frames-{k}"), &v)?;
    }

    let nmea = topic(capture::TOPIC_NMEA);
    for (k, w) in nmea.chunks(4).take(4).enumerate() {
        write(
            out,
            "nmea",
            &format!("nmea-{k}"),
            &stream([k as u8 * 61, 3], w),
        )?;
    }

    let dmi = topic(capture::TOPIC_DMI);
    let events = topic(capture::TOPIC_EVENTS);
    for (k, w) in dmi.chunks(6).take(3).enumerate() {
        write(
            out,
            "can",
            &format!("dmi-{k}"),
            &stream([k as u8 * 11, 40], w),
        )?;
    }
    let mut ev = events.clone();
    if ev.is_empty() {
        ev.push(b"(1700000000.000100) can0 320#2A00C80001000000\n".to_vec());
    }
    write(out, "can", "events", &stream([5, 200], &ev))?;
    // slcan: the DMI lines as a USB adapter sends them, with and without a stamp.
    let mut slcan = vec![1, 50];
    for (k, line) in dmi
        .iter()
        .flat_map(|m| m.split(|&b| b == b'\n'))
        .take(8)
        .enumerate()
    {
        if let Ok(l) = CandumpLine::parse(line) {
            format_slcan(
                &mut slcan,
                &l.frame,
                (k % 2 == 0).then_some(k as u16 * 1000),
            );
        }
    }
    write(out, "can", "slcan", &slcan)?;

    let laser = topic(capture::TOPIC_LASER);
    for (k, w) in laser.chunks(3).take(3).enumerate() {
        write(
            out,
            "laser",
            &format!("laser-{k}"),
            &stream([k as u8 * 23, 2], w),
        )?;
    }

    // Captures: a small one with every channel kind (uncompressed and zstd), and the
    // first bytes of the simulated one (a cut file).
    for (name, compression) in [
        ("small", ChunkCompression::None),
        ("small-zstd", ChunkCompression::Zstd),
    ] {
        let path = tmp.join(format!("{name}.mcap"));
        let mut w = CaptureWriter::create(
            &path,
            CaptureOptions {
                compression,
                flush_interval_ns: 1_000_000,
                ..Default::default()
            },
        )?;
        // Metadata as the simulator writes it, without its bulky entries (route
        // tables): libFuzzer's input length follows the largest seed.
        for (n, e) in &metadata {
            let small: BTreeMap<String, String> = e
                .iter()
                .filter(|(_, v)| v.len() < 4096)
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            w.write_metadata(n, small)?;
        }
        let none = BTreeMap::new();
        for (t, enc) in [
            (capture::TOPIC_LN200, capture::ENC_LN200_HDLC),
            (capture::TOPIC_NMEA, capture::ENC_NMEA),
            (capture::TOPIC_DMI, capture::ENC_CANDUMP),
            (capture::TOPIC_EVENTS, capture::ENC_CANDUMP),
            (capture::TOPIC_LASER, capture::ENC_LASER),
        ] {
            let ch = w.add_raw_channel(t, enc, &none)?;
            for (log_time, data) in by_topic.get(t).into_iter().flatten().take(3) {
                w.write(ch, *log_time, *log_time, data)?;
            }
        }
        for t in [capture::TOPIC_TRUTH_NAV, capture::TOPIC_TRUTH_ROAD] {
            let ch = w.add_json_channel(t, &none)?;
            for (log_time, data) in by_topic.get(t).into_iter().flatten().take(1) {
                w.write(ch, *log_time, *log_time, data)?;
            }
        }
        let cam = w.add_raw_image_channel(capture::TOPIC_CAMERA, &none)?;
        let t0 = by_topic
            .get(capture::TOPIC_LN200)
            .and_then(|v| v.first())
            .map_or(1_700_000_000_000_000_000, |m| m.0);
        let img = RawImage {
            timestamp: Some(Timestamp::from_unix_ns(t0)),
            width: 4,
            height: 2,
            encoding: "bayer_rggb8".into(),
            step: 4,
            data: (0..8).collect(),
            frame_id: "camera".into(),
        };
        w.write(cam, t0, t0, &img.encode_to_vec())?;
        w.finish()?;
        write(out, "capture", name, &std::fs::read(&path)?)?;
    }
    let whole = std::fs::read(&cap)?;
    write(out, "capture", "cut", &whole[..whole.len().min(6000)])?;

    for f in ["georef.toml", "euroc.toml", "kitti00.toml"] {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(f);
        write(out, "config", f, &std::fs::read(&p)?)?;
    }
    write(
        out,
        "config",
        "devices.toml",
        DeviceConfig::default().to_toml().as_bytes(),
    )?;
    // gpsd clients: what gpspipe -w, cgps and python-gps send, and their near misses
    // (the first two bytes choose the read sizes).
    for (name, req) in [
        ("watch", "\x10\x00?WATCH={\"enable\":true,\"json\":true};\n"),
        ("watch-off", "\x00\x07?WATCH={\"enable\":false};?POLL;\r\n"),
        ("poll-version", "\x01\x00?VERSION;?DEVICES;?POLL;\n"),
        (
            "nested",
            "\x05\x03?WATCH={\"device\":\"/dev/x\",\"raw\":{\"a\":\"}\\\"\"}};\n",
        ),
        (
            "garbage",
            "\x02\x00GET / HTTP/1.1\r\nHost: x\r\n\r\n?POLL;\n",
        ),
        ("open", "\x00\x01?WATCH={\"enable\":true"),
    ] {
        write(out, "gpsd_requests", name, req.as_bytes())?;
    }
    std::fs::remove_dir_all(&tmp)?;
    println!("seeds written to {}", out.display());
    Ok(())
}
