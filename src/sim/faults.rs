//! Fault injection on captures: a capture is copied message by message and the raw
//! device bytes of chosen channels are damaged the way a loose connector, a noisy
//! line, a confused receiver or a slipping wheel would damage them. The copy is then
//! decoded and navigated by the real code, so a fault reaches the estimator only
//! through the drivers, exactly as it would on the van.
//!
//! Times of a fault are seconds after the capture's first message (the scenario's
//! own clock: `[[outages]] start_s` counts the same way). Everything is seeded and
//! deterministic.

use crate::capture::foxglove::RawImage;
use crate::capture::{self, CaptureError, CaptureItem, CaptureOptions, CaptureWriter, ChannelId};
use prost::Message as _;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

/// A window of a run [s after the first message], start inclusive, end exclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub start_s: f64,
    pub end_s: f64,
}

impl Window {
    pub fn new(start_s: f64, duration_s: f64) -> Self {
        Self {
            start_s,
            end_s: start_s + duration_s,
        }
    }

    fn contains(&self, t: f64) -> bool {
        t >= self.start_s && t < self.end_s
    }
}

/// One fault. `topic` is a capture topic (`capture::TOPIC_*`).
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// Each bit of the channel's bytes inside the window is flipped with this
    /// probability (line noise).
    BitErrors {
        topic: &'static str,
        window: Window,
        bit_error_rate: f64,
    },
    /// Each byte inside the window is lost with this probability (a UART overrun).
    ByteDrops {
        topic: &'static str,
        window: Window,
        probability: f64,
    },
    /// Every message of the channel inside the window is lost (a stalled device, an
    /// unplugged cable, a camera that stops delivering).
    Silence { topic: &'static str, window: Window },
    /// The first message at or after `at_s` is delivered twice (a driver re-reading
    /// its buffer): the same bytes, the same receive time.
    Repeat { topic: &'static str, at_s: f64 },
    /// The messages received inside `from` are delivered again right after the
    /// first message at or after `at_s` (≥ `from.end_s`): a whole GPS epoch repeated
    /// (`at_s` = the end of its window), or stale data with an old time of validity
    /// arriving late.
    Resend {
        topic: &'static str,
        from: Window,
        at_s: f64,
    },
    /// The receive time of the messages inside the window is moved back by
    /// `back_s` (a host clock stepping back): they are written in their place, with
    /// earlier stamps than the messages before them.
    ClockStepBack {
        topic: &'static str,
        window: Window,
        back_s: f64,
    },
    /// The GPS positions (GGA and RMC) inside the window are moved by `offset_ne_m`
    /// [north, east, m]; `ramp_s` > 0 grows the offset linearly from zero over that
    /// time and shrinks it again at the end (a multipath bias builds and fades).
    GpsOffset {
        window: Window,
        offset_ne_m: [f64; 2],
        ramp_s: f64,
    },
    /// Camera frames inside the window have every pixel set to `value` (0: a dark
    /// frame, a covered lens; 255: saturated).
    FlatFrames { window: Window, value: u8 },
    /// The DMI counts inside the window advance by `factor` times the true
    /// increments (wheel slip, spinning on ice); the extra ticks stay in the count.
    DmiSlip { window: Window, factor: f64 },
    /// The DMI count stops changing inside the window while the vehicle moves (a
    /// stuck encoder); afterwards it resumes from the held value (the ticks are lost).
    DmiStuck { window: Window },
}

/// What the injection did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InjectReport {
    pub messages_in: u64,
    pub messages_out: u64,
    pub messages_dropped: u64,
    pub messages_added: u64,
    pub messages_modified: u64,
    pub bits_flipped: u64,
    pub bytes_dropped: u64,
}

/// One message in flight through the transformer.
#[derive(Debug, Clone)]
struct Msg {
    topic: String,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// Copies the capture `src` to `dst` with `faults` applied in order (metadata and
/// every channel kept). Seeded by `seed`.
pub fn inject(
    src: &Path,
    dst: &Path,
    faults: &[Fault],
    seed: u64,
) -> Result<InjectReport, CaptureError> {
    let mut reader = capture::open(src)?;
    let mut w = CaptureWriter::create(dst, CaptureOptions::default())?;
    let mut channels: BTreeMap<String, ChannelId> = BTreeMap::new();
    let mut infos: BTreeMap<String, std::sync::Arc<capture::ChannelInfo>> = BTreeMap::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut report = InjectReport::default();
    let mut state = State::new(faults.len());
    let mut t0: Option<u64> = None;
    while let Some(item) = reader.next_item()? {
        let m = match item {
            CaptureItem::Metadata { name, entries } => {
                w.write_metadata(&name, entries)?;
                continue;
            }
            CaptureItem::Message(m) => m,
        };
        report.messages_in += 1;
        let start = *t0.get_or_insert(m.log_time);
        infos
            .entry(m.channel.topic.clone())
            .or_insert_with(|| m.channel.clone());
        let mut out = vec![Msg {
            topic: m.channel.topic.clone(),
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: m.data,
        }];
        for (k, f) in faults.iter().enumerate() {
            out = out
                .into_iter()
                .flat_map(|msg| state.apply(k, f, msg, start, &mut rng, &mut report))
                .collect();
        }
        if out.is_empty() {
            report.messages_dropped += 1;
        } else {
            report.messages_added += out.len() as u64 - 1;
        }
        for msg in out {
            let ch = match channels.get(&msg.topic) {
                Some(c) => *c,
                None => {
                    let Some(info) = infos.get(&msg.topic) else {
                        continue;
                    };
                    let c = w.add_channel_like(info)?;
                    channels.insert(msg.topic.clone(), c);
                    c
                }
            };
            w.write(ch, msg.log_time, msg.publish_time, &msg.data)?;
            report.messages_out += 1;
        }
    }
    w.finish()?;
    Ok(report)
}

/// Per-fault memory (a message kept for a resend, a repeat done, DMI counts).
#[derive(Debug, Default, Clone)]
struct FaultState {
    done: bool,
    kept: Vec<Vec<u8>>,
    /// DMI: the true count at the window start and the output count there.
    dmi_base: Option<(i64, i64)>,
    /// DMI: ticks added (slip) or lost (stuck) so far, carried after the window.
    dmi_offset: i64,
}

struct State {
    per_fault: Vec<FaultState>,
}

impl State {
    fn new(n: usize) -> Self {
        Self {
            per_fault: vec![FaultState::default(); n],
        }
    }

    fn apply(
        &mut self,
        k: usize,
        f: &Fault,
        mut m: Msg,
        t0: u64,
        rng: &mut ChaCha8Rng,
        r: &mut InjectReport,
    ) -> Vec<Msg> {
        let t = m.log_time.saturating_sub(t0) as f64 * 1e-9;
        let st = &mut self.per_fault[k];
        match f {
            Fault::BitErrors {
                topic,
                window,
                bit_error_rate,
            } if m.topic == *topic && window.contains(t) => {
                let mut changed = false;
                for b in m.data.iter_mut() {
                    for bit in 0..8 {
                        if rng.random::<f64>() < *bit_error_rate {
                            *b ^= 1 << bit;
                            r.bits_flipped += 1;
                            changed = true;
                        }
                    }
                }
                r.messages_modified += u64::from(changed);
                vec![m]
            }
            Fault::ByteDrops {
                topic,
                window,
                probability,
            } if m.topic == *topic && window.contains(t) => {
                let n = m.data.len();
                m.data.retain(|_| rng.random::<f64>() >= *probability);
                r.bytes_dropped += (n - m.data.len()) as u64;
                r.messages_modified += u64::from(n != m.data.len());
                vec![m]
            }
            Fault::Silence { topic, window } if m.topic == *topic && window.contains(t) => {
                Vec::new()
            }
            Fault::Repeat { topic, at_s } if m.topic == *topic && t >= *at_s && !st.done => {
                st.done = true;
                vec![m.clone(), m]
            }
            Fault::Resend { topic, from, at_s } if m.topic == *topic => {
                if from.contains(t) {
                    st.kept.push(m.data.clone());
                }
                if t >= *at_s && !st.done {
                    st.done = true;
                    let mut out = vec![m.clone()];
                    out.extend(
                        std::mem::take(&mut st.kept)
                            .into_iter()
                            .map(|data| Msg { data, ..m.clone() }),
                    );
                    return out;
                }
                vec![m]
            }
            Fault::ClockStepBack {
                topic,
                window,
                back_s,
            } if m.topic == *topic && window.contains(t) => {
                let back = (back_s * 1e9) as u64;
                m.log_time = m.log_time.saturating_sub(back);
                m.publish_time = m.publish_time.saturating_sub(back);
                r.messages_modified += 1;
                vec![m]
            }
            Fault::GpsOffset {
                window,
                offset_ne_m,
                ramp_s,
            } if m.topic == capture::TOPIC_NMEA && window.contains(t) => {
                let w = if *ramp_s > 0.0 {
                    ((t - window.start_s) / ramp_s)
                        .min((window.end_s - t) / ramp_s)
                        .clamp(0.0, 1.0)
                } else {
                    1.0
                };
                let off = [offset_ne_m[0] * w, offset_ne_m[1] * w];
                let text = String::from_utf8_lossy(&m.data).into_owned();
                m.data = offset_nmea(&text, off).into_bytes();
                r.messages_modified += 1;
                vec![m]
            }
            Fault::FlatFrames { window, value }
                if m.topic == capture::TOPIC_CAMERA && window.contains(t) =>
            {
                if let Ok(mut img) = RawImage::decode(m.data.as_slice()) {
                    img.data.iter_mut().for_each(|p| *p = *value);
                    m.data = img.encode_to_vec();
                    r.messages_modified += 1;
                }
                vec![m]
            }
            Fault::DmiSlip { window, factor } if m.topic == capture::TOPIC_DMI => {
                let inside = window.contains(t);
                rewrite_dmi(&mut m, |ticks| {
                    if inside {
                        let (base_true, base_out) =
                            *st.dmi_base.get_or_insert((ticks, ticks + st.dmi_offset));
                        let out = base_out + ((ticks - base_true) as f64 * factor).round() as i64;
                        st.dmi_offset = out - ticks;
                        out
                    } else {
                        st.dmi_base = None;
                        ticks + st.dmi_offset
                    }
                });
                r.messages_modified += u64::from(inside || st.dmi_offset != 0);
                vec![m]
            }
            Fault::DmiStuck { window } if m.topic == capture::TOPIC_DMI => {
                let inside = window.contains(t);
                rewrite_dmi(&mut m, |ticks| {
                    if inside {
                        let (_, held) = *st.dmi_base.get_or_insert((ticks, ticks + st.dmi_offset));
                        st.dmi_offset = held - ticks;
                        held
                    } else {
                        st.dmi_base = None;
                        ticks + st.dmi_offset
                    }
                });
                r.messages_modified += u64::from(inside || st.dmi_offset != 0);
                vec![m]
            }
            _ => vec![m],
        }
    }
}

/// Rewrites the cumulative tick count (bytes 0–3, i32 little-endian) of every DMI
/// candump line in `m` through `f`, which sees and returns the unwrapped count.
fn rewrite_dmi(m: &mut Msg, mut f: impl FnMut(i64) -> i64) {
    let text = String::from_utf8_lossy(&m.data).into_owned();
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        let Some(hash) = line.find('#') else {
            out.push_str(line);
            continue;
        };
        let (head, rest) = line.split_at(hash + 1);
        let hex: String = rest.chars().take_while(|c| c.is_ascii_hexdigit()).collect();
        let tail = &rest[hex.len()..];
        let mut bytes: Vec<u8> = (0..hex.len() / 2)
            .filter_map(|i| u8::from_str_radix(hex.get(2 * i..2 * i + 2)?, 16).ok())
            .collect();
        if bytes.len() >= 4 {
            let ticks = i64::from(i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]));
            // The device wraps at 32 bits; so does the rewritten count.
            let new = f(ticks) as i32;
            bytes[..4].copy_from_slice(&new.to_le_bytes());
        }
        out.push_str(head);
        for b in &bytes {
            out.push_str(&format!("{b:02X}"));
        }
        out.push_str(tail);
    }
    m.data = out.into_bytes();
}

/// Moves the positions of every GGA and RMC sentence in `text` by `off_ne` [m],
/// keeping each field's number of decimals, and re-computes the checksums.
fn offset_nmea(text: &str, off_ne: [f64; 2]) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        out.push_str(&offset_sentence(line, off_ne).unwrap_or_else(|| line.to_owned()));
    }
    out
}

fn offset_sentence(line: &str, off_ne: [f64; 2]) -> Option<String> {
    let body_start = line.find('$')? + 1;
    let star = line.rfind('*')?;
    let body = line.get(body_start..star)?;
    let mut f: Vec<String> = body.split(',').map(str::to_owned).collect();
    let (lat_i, lon_i) = match f.first()?.get(2..)? {
        "GGA" => (2, 4),
        "RMC" => (3, 5),
        _ => return None,
    };
    let lat = parse_ddmm(f.get(lat_i)?, f.get(lat_i + 1)?, 2)?;
    let lon = parse_ddmm(f.get(lon_i)?, f.get(lon_i + 1)?, 3)?;
    // Spherical metres per radian are plenty for offsets of metres to 100 m.
    const R: f64 = 6_378_137.0;
    let lat2 = lat + (off_ne[0] / R).to_degrees();
    let lon2 = lon + (off_ne[1] / (R * lat.to_radians().cos())).to_degrees();
    let dec = |s: &str| s.split_once('.').map_or(0, |(_, d)| d.len());
    let (ld, od) = (dec(&f[lat_i]), dec(&f[lon_i]));
    (f[lat_i], f[lat_i + 1]) = format_ddmm(lat2, 2, ld, ['N', 'S']);
    (f[lon_i], f[lon_i + 1]) = format_ddmm(lon2, 3, od, ['E', 'W']);
    let body = f.join(",");
    let cs = body.bytes().fold(0u8, |a, b| a ^ b);
    let rest = line.get(star + 3..).unwrap_or("");
    Some(format!("{}{body}*{cs:02X}{rest}", line.get(..body_start)?))
}

/// `ddmm.mmmm` (or `dddmm.mmmm`) and a hemisphere letter → signed degrees.
fn parse_ddmm(v: &str, hemi: &str, deg_digits: usize) -> Option<f64> {
    let d: f64 = v.get(..deg_digits)?.parse().ok()?;
    let m: f64 = v.get(deg_digits..)?.parse().ok()?;
    let x = d + m / 60.0;
    Some(if matches!(hemi, "S" | "W") { -x } else { x })
}

fn format_ddmm(x: f64, deg_digits: usize, decimals: usize, hemi: [char; 2]) -> (String, String) {
    let h = if x < 0.0 { hemi[1] } else { hemi[0] };
    let a = x.abs();
    let mut d = a.floor();
    let mut m = (a - d) * 60.0;
    // Rounding to the field's decimals can carry into the degrees.
    if format!("{m:.decimals$}").starts_with("60") {
        d += 1.0;
        m = 0.0;
    }
    let width = decimals + 3 - usize::from(decimals == 0);
    (
        format!("{:0deg_digits$}{m:0width$.decimals$}", d as u32),
        h.to_string(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nmea_offset_moves_gga_and_rmc_and_keeps_checksums() {
        let gga = "$GPGGA,235945.00,2939.0960000,N,08219.4880000,W,2,12,0.9,30.000,M,-30.0,M,,*";
        let rmc = "$GPRMC,235945.00,A,2939.0960000,N,08219.4880000,W,0.0,0.0,251025,,,D*";
        let with_cs = |s: &str| {
            let b = &s[1..s.len() - 1];
            format!("{s}{:02X}\r\n", b.bytes().fold(0u8, |a, c| a ^ c))
        };
        let text = with_cs(gga) + &with_cs(rmc);
        let moved = offset_nmea(&text, [100.0, -50.0]);
        let mut dec = crate::drivers::nmea::NmeaDecoder::new(Default::default());
        let mut epochs = Vec::new();
        dec.push(0, moved.as_bytes(), |e| epochs.push(e));
        dec.flush(|e| epochs.push(e));
        assert_eq!(dec.stats.checksum_errors, 0, "{moved}");
        assert_eq!(dec.stats.sentences_ok, 2, "{moved}");
        let lines: Vec<&str> = moved.lines().collect();
        let f: Vec<&str> = lines[0].split(',').collect();
        let lat = parse_ddmm(f[2], f[3], 2).unwrap();
        let lon = parse_ddmm(f[4], f[5], 3).unwrap();
        let lat0 = 29.0 + 39.096 / 60.0;
        let lon0 = -(82.0 + 19.488 / 60.0);
        let dn = (lat - lat0).to_radians() * 6_378_137.0;
        let de = (lon - lon0).to_radians() * 6_378_137.0 * lat0.to_radians().cos();
        assert!(
            (dn - 100.0).abs() < 0.01 && (de + 50.0).abs() < 0.01,
            "{dn} {de}"
        );
        assert_eq!(f[2].len(), "2939.0960000".len());
    }

    #[test]
    fn dmi_rewrite_changes_only_the_count() {
        let mut m = Msg {
            topic: capture::TOPIC_DMI.into(),
            log_time: 0,
            publish_time: 0,
            data: b"(1.000000) can0 310#E803000010000700\n".to_vec(),
        };
        rewrite_dmi(&mut m, |t| {
            assert_eq!(t, 1000);
            t + 5
        });
        assert_eq!(m.data, b"(1.000000) can0 310#ED03000010000700\n");
    }
}
