use super::*;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::io::Cursor;

/// (topic, log time, data) of each message.
type Sent = Vec<(String, u64, Vec<u8>)>;

/// A capture with raw, JSON and image channels, messages over ~5 s of log time.
fn sample_capture(compression: ChunkCompression) -> (Vec<u8>, Sent) {
    let mut w = CaptureWriter::new(
        Cursor::new(Vec::new()),
        CaptureOptions {
            compression,
            ..Default::default()
        },
    )
    .unwrap();
    let none = BTreeMap::new();
    let imu = w
        .add_raw_channel(TOPIC_LN200, ENC_LN200_HDLC, &none)
        .unwrap();
    let gps = w.add_raw_channel(TOPIC_NMEA, ENC_NMEA, &none).unwrap();
    let cam = w.add_raw_image_channel(TOPIC_CAMERA, &none).unwrap();
    w.write_metadata(META_DEVICES, BTreeMap::from([("k".into(), "v".into())]))
        .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut sent = Vec::new();
    let t0 = 1_761_436_782_000_000_000u64;
    for k in 0..1000u64 {
        let t = t0 + k * 5_000_000;
        let bytes: Vec<u8> = (0..rng.random_range(1..64)).map(|_| rng.random()).collect();
        w.write(imu, t, t, &bytes).unwrap();
        sent.push((TOPIC_LN200.to_owned(), t, bytes));
        if k % 200 == 0 {
            let s = format!("$GPGGA,{k}*00\r\n").into_bytes();
            w.write(gps, t, t, &s).unwrap();
            sent.push((TOPIC_NMEA.to_owned(), t, s));
        }
        if k % 67 == 0 {
            let img: Vec<u8> = (0..4096).map(|i| (i * 7 + k) as u8).collect();
            w.write(cam, t, t, &img).unwrap();
            sent.push((TOPIC_CAMERA.to_owned(), t, img));
        }
    }
    let bytes = w.finish().unwrap().into_inner();
    (bytes, sent)
}

fn read_all(bytes: &[u8]) -> (Sent, ReadEnd, usize) {
    let mut r = CaptureReader::new(Cursor::new(bytes)).unwrap();
    let mut got = Vec::new();
    let mut meta = 0;
    while let Some(item) = r.next_item().unwrap() {
        match item {
            CaptureItem::Message(m) => got.push((m.channel.topic.clone(), m.log_time, m.data)),
            CaptureItem::Metadata { .. } => meta += 1,
        }
    }
    (got, r.end.clone(), meta)
}

#[test]
fn round_trip_all_messages_in_order() {
    for c in [ChunkCompression::None, ChunkCompression::Zstd] {
        let (bytes, sent) = sample_capture(c);
        let (got, end, meta) = read_all(&bytes);
        assert_eq!(end, ReadEnd::Complete);
        assert_eq!(meta, 1);
        assert_eq!(got, sent, "{c:?}");
    }
}

/// The standard reader of the `mcap` crate (the same code Foxglove's and the `mcap`
/// CLI's readers follow the specification of) reads our files, summary included.
#[test]
fn the_mcap_crate_reads_our_files() {
    let (bytes, sent) = sample_capture(ChunkCompression::None);
    let n = mcap::MessageStream::new(&bytes).unwrap().count();
    assert_eq!(n, sent.len());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, sent.len() as u64);
    assert!(
        summary.chunk_indexes.len() >= 4,
        "≥1 chunk per second of log time"
    );
}

/// Chunks are closed at least once per second of log time.
#[test]
fn chunks_are_at_most_one_second_long() {
    let (bytes, _) = sample_capture(ChunkCompression::None);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    for c in &summary.chunk_indexes {
        assert!(c.message_end_time - c.message_start_time <= 1_000_000_000);
    }
}

/// Acceptance 3: a file cut at any of 100 random byte positions opens and yields every
/// message whose record lies wholly before the cut, and nothing else.
#[test]
fn truncated_files_yield_everything_before_the_cut() {
    let (bytes, sent) = sample_capture(ChunkCompression::None);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let mut ends = Vec::new();
    let mut r = CaptureReader::new(Cursor::new(&bytes)).unwrap();
    while let Some(item) = r.next_item().unwrap() {
        if let CaptureItem::Message(m) = item {
            // The offset is where the message's data ends in the file.
            let e = m.end_offset as usize;
            assert_eq!(&bytes[e - m.data.len()..e], m.data.as_slice());
            ends.push(m.end_offset);
        }
    }
    assert_eq!(ends.len(), sent.len());
    for _ in 0..100 {
        let cut = rng.random_range(8..bytes.len());
        let (got, end, _) = read_all(&bytes[..cut]);
        let whole = ends.iter().filter(|e| **e <= cut as u64).count();
        assert_eq!(got.len(), whole, "cut at {cut} of {}: {end:?}", bytes.len());
        assert_eq!(&got[..], &sent[..whole]);
        assert!(
            matches!(end, ReadEnd::Truncated { .. } | ReadEnd::Complete),
            "{end:?}"
        );
    }
}

/// Garbage after a cut, or a damaged record, stops the read cleanly.
#[test]
fn garbage_is_reported_not_panicked_on() {
    let (mut bytes, _) = sample_capture(ChunkCompression::None);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let k = rng.random_range(8..bytes.len());
        bytes[k] = rng.random();
    }
    let mut r = CaptureReader::new(Cursor::new(&bytes)).unwrap();
    while let Some(_item) = r.next_item().unwrap() {}
    assert_ne!(r.end, ReadEnd::NotYet);
    assert!(CaptureReader::new(Cursor::new(b"not an mcap file")).is_err());
}
