//! `georef capture info|export`, and the text the simulate and replay commands print
//! for captures. Library functions so tests check exactly what users see.

use super::capture_replay::CaptureRun;
use super::capture_sim::CaptureSimReport;
use crate::capture::decode::{DecodeOptions, Decoded, decode_capture};
use crate::capture::reader::ReadEnd;
use crate::sim::scenario::Scenario;
use crate::vision::{GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
use std::fmt::Write as _;
use std::path::Path;

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The summary `georef simulate --scenario` prints.
pub fn describe_simulation(s: &Scenario, r: &CaptureSimReport, out: &Path) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Simulated scenario {} (seed {}), {:.1} s → {} ({:.1} MB, {} messages)",
        s.name,
        r.seed,
        r.duration_s,
        out.display(),
        r.bytes as f64 / 1e6,
        r.messages
    );
    let _ = writeln!(
        t,
        "  LN-200 {} frames ({} dropped on the link) · NMEA {} bursts · DMI {} frames (scale error {:+.0} ppm) · {} tape events",
        r.imu_frames,
        r.imu_frames_dropped,
        r.nmea_bursts,
        r.dmi_frames,
        r.dmi_scale_error_ppm,
        r.tape_events
    );
    if r.laser_frames > 0 {
        let _ = writeln!(t, "  laser profiler {} frames", r.laser_frames);
    }
    if r.camera_frames > 0 {
        let _ = writeln!(
            t,
            "  camera {} frames ({} triggers missed at the readout limit), rendered at {:.2} frames/s",
            r.camera_frames,
            r.camera_triggers_missed,
            r.camera_frames as f64 / r.render_s.max(1e-9)
        );
    }
    for (a, b) in &r.outages {
        let _ = writeln!(t, "  GPS outage {a:.1}–{b:.1} s of week ({:.0} s)", b - a);
    }
    t
}

/// The summary `georef replay FILE.mcap` prints.
pub fn describe_replay(file: &Path, run: &CaptureRun, out: &Path, wall_s: f64) -> String {
    let d = &run.decoded;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Replayed {}: {} IMU samples, {} GNSS fixes ({} NMEA epochs refused), {} solutions in {:.2} s → {}",
        file.display(),
        d.imu.len(),
        d.gnss.len(),
        d.fix_rejections.values().sum::<u64>(),
        run.report.solutions,
        wall_s,
        out.display()
    );
    let s = &run.report.stats;
    let _ = writeln!(
        t,
        "  GNSS used {} rejected {} skipped (rate) {} · NHC {} · ZUPT {} · IMU gaps {} · covariance faults {}",
        s.gnss_used,
        s.gnss_rejected,
        s.gnss_decimated,
        s.nhc_updates,
        s.zupt_updates,
        s.imu_gaps,
        s.covariance_faults
    );
    t.push_str(&describe_aiding(s));
    t.push_str(&describe_consistency(s));
    if let Some(e) = &run.report.installation {
        t.push_str(&describe_installation(e));
    }
    if let Some(c) = &run.report.camera_estimate {
        t.push_str(&describe_camera_estimate(c));
    }
    if let Some(a) = &run.accuracy {
        t.push_str(&describe_accuracy(a));
    }
    t
}

/// The DMI and vision lines of a replay's counters (empty when neither was offered).
pub fn describe_aiding(s: &crate::fusion::NavStats) -> String {
    let mut t = String::new();
    let mean = |sum: f64, n: u64| if n > 0 { sum / n as f64 } else { f64::NAN };
    if s.dmi_used + s.dmi_rejected + s.dmi_skipped + s.dmi_before_alignment > 0 {
        let _ = writeln!(
            t,
            "  DMI increments used {} rejected {} skipped {} ({} readings before alignment) · mean NIS {:.2} (χ²₁: 1)",
            s.dmi_used,
            s.dmi_rejected,
            s.dmi_skipped,
            s.dmi_before_alignment,
            mean(s.dmi_nis_sum, s.dmi_used)
        );
    }
    if s.vision_used + s.vision_rotation_only + s.vision_rejected + s.vision_skipped > 0 {
        let _ = writeln!(
            t,
            "  relative poses used {} (rotation only {}) rejected {} skipped {} · mean NIS {:.2} (χ²₅: 5)",
            s.vision_used,
            s.vision_rotation_only,
            s.vision_rejected,
            s.vision_skipped,
            mean(s.vision_nis_sum, s.vision_used)
        );
        if let Some((rot, dir)) = s.vision_sigma_in_force {
            let _ = writeln!(
                t,
                "  relative-pose noise in force at the end (from the innovations, floor as configured): rotation {:.4}°, direction {:.3}°",
                rot.to_degrees(),
                dir.to_degrees()
            );
        }
    }
    t
}

/// Every monitored stream's consistency over the run: updates, mean NIS per degree of
/// freedom (1 when consistent), windows outside the band, the noise scale, and the
/// flag with its cause.
pub fn describe_consistency(s: &crate::fusion::NavStats) -> String {
    use crate::fusion::monitor::Stream;
    let mut t = String::new();
    let active: Vec<_> = Stream::ALL
        .into_iter()
        .map(|k| (k, s.stream(k)))
        .filter(|(_, m)| m.updates > 0)
        .collect();
    if active.is_empty() {
        return t;
    }
    let _ = writeln!(
        t,
        "  consistency (NIS per degree of freedom, 1 when consistent; windows outside the band):"
    );
    for (k, m) in active {
        let status = match m.flagged_since {
            Some(since) => format!(
                "FLAGGED since {since:.1} s, noise ×{:.1}: {}",
                m.scale,
                k.cause(m.scale.sqrt())
            ),
            None if m.times_flagged > 0 => format!(
                "ok at the end (flagged {} time(s) before, noise up to ×{:.1})",
                m.times_flagged, m.max_scale
            ),
            None => "ok".to_owned(),
        };
        let _ = writeln!(
            t,
            "    {:<6} {:>7} updates  mean {:>6.2}  above {}/{} below {}/{}  {status}",
            k.name(),
            m.updates,
            m.mean_nis_per_dof(),
            m.windows_high,
            m.windows,
            m.windows_low,
            m.windows,
        );
    }
    t
}

/// The installation at the end of a run: each estimated part with its 1σ, against
/// what was configured; a part whose σ stayed above half its prior is reported as not
/// determined by the drive.
pub fn describe_installation(e: &crate::filter::InstallationEstimate) -> String {
    use crate::filter::Block;
    let mut t = String::new();
    if e.sigma.is_empty() {
        return t;
    }
    let determined = |s: f64, p: f64| {
        if s <= 0.5 * p {
            ""
        } else {
            " (not determined)"
        }
    };
    let _ = writeln!(t, "  installation estimate (1σ; configured in brackets):");
    for (b, s, p) in &e.sigma {
        let (est, cfg) = (&e.estimated, &e.configured);
        let line = match b {
            Block::Mount => {
                let a = crate::attitude::Euler::from_dcm(&est.c_vb);
                let c = crate::attitude::Euler::from_dcm(&cfg.c_vb);
                let part = |name: &str, v: f64, c: f64, s: f64, p: f64| {
                    format!(
                        "{name} {:+.3}° ± {:.3}{} [{:+.3}]",
                        v.to_degrees(),
                        s.to_degrees(),
                        determined(s, p),
                        c.to_degrees()
                    )
                };
                format!(
                    "IMU to vehicle: {}, {}, {}",
                    part("roll", a.roll, c.roll, s.x, p.x),
                    part("pitch", a.pitch, c.pitch, s.y, p.y),
                    part("yaw", a.yaw, c.yaw, s.z, p.z)
                )
            }
            Block::NhcLever | Block::GnssLever | Block::DmiLever => {
                let (v, c) = match b {
                    Block::NhcLever => (est.nhc_lever_b, cfg.nhc_lever_b),
                    Block::GnssLever => (est.antenna.lever_b, cfg.antenna.lever_b),
                    _ => (est.dmi_lever_b, cfg.dmi_lever_b),
                };
                let axes: Vec<String> = (0..3)
                    .map(|k| {
                        format!(
                            "{:+.3} ± {:.3}{} [{:+.3}]",
                            v[k],
                            s[k],
                            determined(s[k], p[k]),
                            c[k]
                        )
                    })
                    .collect();
                format!("{} (body, m): {}", b.name(), axes.join(", "))
            }
            Block::GnssLatency | Block::DmiLatency => {
                let (v, c) = if *b == Block::GnssLatency {
                    (est.antenna.latency, cfg.antenna.latency)
                } else {
                    (est.dmi_latency, cfg.dmi_latency)
                };
                format!(
                    "{}: {:+.1} ms ± {:.1}{} [{:+.1}]",
                    b.name(),
                    v * 1e3,
                    s.x * 1e3,
                    determined(s.x, p.x),
                    c * 1e3
                )
            }
            Block::DmiScale => format!(
                "DMI scale: {:+.0} ppm ± {:.0}{}",
                e.dmi_scale * 1e6,
                s.x * 1e6,
                determined(s.x, p.x)
            ),
            _ => continue,
        };
        let _ = writeln!(t, "    {line}");
    }
    t
}

/// The online camera–IMU calibration at the end of a replay (against the configured one).
pub fn describe_camera_estimate(c: &crate::app::replay::CameraEstimate) -> String {
    let d = c.mount_correction_b.map(f64::to_degrees);
    let s = c.sigma_mount.map(f64::to_degrees);
    let dl = c.estimated.lever_b - c.configured.lever_b;
    format!(
        "  camera–IMU estimate: mount correction roll {:+.4}° ± {:.4} pitch {:+.4}° ± {:.4} yaw {:+.4}° ± {:.4} (body axes) · lever change [{:+.3}, {:+.3}, {:+.3}] m ± [{:.3}, {:.3}, {:.3}] · time offset {:+.2} ms ± {:.2} (configured {:+.2} ms)\n",
        d.x,
        s.x,
        d.y,
        s.y,
        d.z,
        s.z,
        dl.x,
        dl.y,
        dl.z,
        c.sigma_lever.x,
        c.sigma_lever.y,
        c.sigma_lever.z,
        c.estimated.time_offset * 1e3,
        c.sigma_time_offset * 1e3,
        c.configured.time_offset * 1e3
    )
}

/// The accuracy lines of a replay against a capture's truth.
pub fn describe_accuracy(a: &crate::app::capture_replay::Accuracy) -> String {
    let mut t = String::new();
    let line = |label: &str, m: &crate::eval::Summary| {
        format!(
            "  {label:<30} horizontal RMS {:>6.3} m  max {:>6.3} m | vertical RMS {:>6.3} m | yaw RMS {:>7.4}° | mean NEES {:.2}\n",
            m.horizontal_rms,
            m.horizontal_max,
            m.vertical_rms,
            m.yaw_rms.to_degrees(),
            m.mean_pos_nees
        )
    };
    t.push_str("Accuracy against the capture's truth (after the initial stop):\n");
    t.push_str(&line("GNSS-aided (from +60 s, no outages)", &a.aided));
    t.push_str(&line("whole run", &a.overall));
    for (s, e, h) in &a.outages {
        let _ = writeln!(
            t,
            "  outage {s:.1}–{e:.1} s ({:.0} s): horizontal error at its end {h:.3} m",
            e - s
        );
    }
    t
}

/// `georef capture info`.
pub fn info(path: &Path, corners: bool) -> Result<String, crate::capture::CaptureError> {
    let params = GoodFeatures::default();
    let (d, mut counts) = decode_counting_corners(path, corners, &params)?;
    let mut t = describe_capture(path, &d);
    if corners && !counts.is_empty() {
        counts.sort_unstable();
        let _ = writeln!(
            t,
            "Shi–Tomasi corners per frame ({} frames, quality {}, min distance {} px): median {}, min {}, max {}",
            counts.len(),
            params.quality_level,
            params.min_distance,
            counts[counts.len() / 2],
            counts[0],
            counts[counts.len() - 1]
        );
    }
    Ok(t)
}

/// Shi–Tomasi corner count of every camera frame of a capture, in order.
pub fn frame_corners(path: &Path) -> Result<Vec<usize>, crate::capture::CaptureError> {
    Ok(decode_counting_corners(path, true, &GoodFeatures::default())?.1)
}

fn decode_counting_corners(
    path: &Path,
    corners: bool,
    params: &GoodFeatures,
) -> Result<(Decoded, Vec<usize>), crate::capture::CaptureError> {
    let mut detector = ShiTomasi::new();
    let mut gray = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    let d = decode_capture(path, &DecodeOptions::default(), |_, img| {
        if corners && img.encoding == "bayer_rggb8" {
            let (w, h) = (img.width as usize, img.height as usize);
            if img.data.len() >= w * h {
                bayer_rggb_to_gray(&img.data, w, h, &mut gray);
                counts.push(detector.detect(&gray, w, h, params).len());
            }
        }
    })?;
    Ok((d, counts))
}

/// The channel table and per-device decoder counters.
pub fn describe_capture(path: &Path, d: &Decoded) -> String {
    let mut t = String::new();
    let _ = writeln!(t, "{}", path.display());
    let end = match &d.end {
        ReadEnd::Complete => "complete".to_owned(),
        ReadEnd::Truncated { offset } => {
            format!("TRUNCATED at byte {offset} (everything before was read)")
        }
        ReadEnd::Damaged { offset, reason } => format!("DAMAGED at byte {offset}: {reason}"),
        ReadEnd::NotYet => "not read".to_owned(),
    };
    let _ = writeln!(t, "  file: {end}");
    let span = d
        .channels
        .iter()
        .filter_map(|c| Some((c.first_ns?, c.last_ns?)))
        .fold(None, |acc: Option<(u64, u64)>, (a, b)| {
            Some(acc.map_or((a, b), |(x, y)| (x.min(a), y.max(b))))
        });
    if let Some((a, b)) = span {
        let _ = writeln!(
            t,
            "  time span: {:.3} s (log time {:.3} … {:.3} s since the Unix epoch)",
            secs(b - a),
            secs(a),
            secs(b)
        );
    }
    let _ = writeln!(
        t,
        "  {:<15} {:<14} {:<20} {:>9} {:>11} {:>10} {:>5} {:>12}",
        "channel", "encoding", "schema", "messages", "bytes", "median dt", "gaps", "longest gap"
    );
    for c in &d.channels {
        let _ = writeln!(
            t,
            "  {:<15} {:<14} {:<20} {:>9} {:>11} {:>8.2}ms {:>5} {:>10.3} s",
            c.topic,
            c.message_encoding,
            if c.schema.is_empty() { "-" } else { &c.schema },
            c.messages,
            c.bytes,
            c.median_interval_ns as f64 * 1e-6,
            c.gaps,
            secs(c.longest_gap_ns)
        );
    }
    let l = &d.ln200;
    let _ = writeln!(
        t,
        "  LN-200: {} samples · FCS errors {} · aborted {} · oversize {} · runts {} · word-checksum/length errors {} · bad reads {} · status flagged {} · lost frames {} · clock restarts {}",
        l.samples,
        l.link.fcs_errors,
        l.link.aborted,
        l.link.oversize,
        l.link.runts,
        l.checksum_errors,
        l.bad_reads,
        l.status_flagged,
        l.lost_frames,
        l.clock_restarts
    );
    let n = &d.nmea;
    let _ = writeln!(
        t,
        "  GPS NMEA: {} sentences ok · checksum errors {} · malformed {} · unknown {} · overlong {} · {} epochs ({} without fix) · {} fixes used; refused: {:?}",
        n.sentences_ok,
        n.checksum_errors,
        n.malformed,
        n.unknown_types,
        n.overlong,
        n.epochs,
        n.epochs_without_fix,
        d.gnss.len(),
        d.fix_rejections
    );
    let m = &d.dmi_stats;
    let _ = writeln!(t, "  DMI: {} samples · {m:?}", d.dmi.len());
    let e = &d.event_stats;
    let _ = writeln!(t, "  tape events: {} · {e:?}", d.events.len());
    let _ = writeln!(
        t,
        "  camera: {} frames ({} undecodable) · truth: {} epochs, {} tape marks",
        d.frames.len(),
        d.frames_undecodable,
        d.truth.len(),
        d.truth_tapes.len()
    );
    if !d.laser.is_empty() || d.devices.laser.is_some() || d.laser_stats.skipped_bytes > 0 {
        let l = &d.laser_stats;
        let _ = writeln!(
            t,
            "  laser profiler: {} samples · lost {} · CRC errors {} · bytes skipped {} · no-return ranges {} · truth: {} road records",
            d.laser.len(),
            l.lost,
            l.crc_errors,
            l.skipped_bytes,
            l.no_return,
            d.truth_road.len()
        );
        if let Some(dev) = &d.devices.laser {
            let names: Vec<String> = dev
                .channels
                .iter()
                .map(|c| {
                    format!(
                        "{} at ({:.3}, {:.3}, {:.3}) m",
                        c.name, c.mount_b_m[0], c.mount_b_m[1], c.mount_b_m[2]
                    )
                })
                .collect();
            let _ = writeln!(
                t,
                "  laser channels (device record, {} Hz, latency {:.1} ms): {}",
                dev.rate_hz,
                dev.latency_s * 1e3,
                names.join(" · ")
            );
        }
    }
    if d.devices_from_capture {
        let c = &d.devices.camera;
        let m = c.mount();
        let r = m.c_bc;
        let _ = writeln!(
            t,
            "  camera mount (device record): roll {:.4}° pitch {:.4}° yaw {:.4}° (Table 8) · lever {:?} m · R_body_cam [[{}, {}, {}], [{}, {}, {}], [{}, {}, {}]]",
            c.mount_rpy_rad[0].to_degrees(),
            c.mount_rpy_rad[1].to_degrees(),
            c.mount_rpy_rad[2].to_degrees(),
            m.lever_b.as_slice(),
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)]
        );
    }
    t
}

/// `georef capture export --to kf-gins`.
pub fn export_kfgins(path: &Path, dir: &Path) -> anyhow::Result<String> {
    let d = decode_capture(path, &DecodeOptions::default(), |_, _| {})?;
    let mut config = d.config_toml.clone().unwrap_or_default();
    if config.is_empty() {
        let mut c = crate::config::Config::default();
        c.imu.rate_hz = d.devices.ln200.rate_hz;
        c.gnss.lever_arm_m = d.devices.gps.lever_b_m;
        config = toml::to_string(&c)?;
    }
    super::simulate::write_kfgins_parts(
        dir,
        &d.imu,
        &d.gnss,
        &d.truth,
        d.week.unwrap_or(0),
        &config,
    )?;
    Ok(format!(
        "{} → {}/{{imu.txt,gnss.txt{},georef.toml}} ({} IMU samples, {} GNSS fixes)",
        path.display(),
        dir.display(),
        if d.truth.is_empty() { "" } else { ",truth.nav" },
        d.imu.len(),
        d.gnss.len()
    ))
}

/// `georef capture export --to euroc`: the ASL/EuRoC folder layout.
pub fn export_euroc(path: &Path, dir: &Path) -> anyhow::Result<String> {
    super::euroc_export::export(path, dir)
}
