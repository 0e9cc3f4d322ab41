//! `georef monitor`: a live summary of a running daemon, from another process.
//!
//! Subscribes to `{prefix}/health` (once per health period) and `{prefix}/nav` (every
//! IMU epoch), keeps the latest of each, and redraws once per `interval`: on a
//! terminal by clearing the screen (two ANSI sequences), otherwise as plain blocks
//! separated by a blank line, or as one JSON object per line (`json`). The table is a
//! dozen lines of fixed-width text that changes once a second; a TUI crate would add
//! raw-mode terminal handling and a dependency tree for nothing the operator needs
//! (and would not work on a serial console or piped into `less`).

use crate::bus::{Bus, BusError, DeviceHealth, HealthMsg, NavMsg, Topic, link_state, mode};
use crate::output::yaw_0_360;
use std::fmt::Write as _;
use std::io::{self, Write};
use std::time::{Duration, Instant};

/// How to monitor.
#[derive(Debug, Clone, Copy)]
pub struct MonitorOptions {
    /// Time between refreshes.
    pub interval: Duration,
    /// Exit after this many refreshes (`None`: until interrupted).
    pub count: Option<usize>,
    /// One JSON object per refresh instead of the table.
    pub json: bool,
    /// Clear the screen before each table (stdout is a terminal).
    pub ansi: bool,
    /// Give up when nothing at all arrives for this long after start.
    pub timeout: Duration,
    /// Marks the data stale when the last health message is older than this.
    pub stale_after: Duration,
}

impl Default for MonitorOptions {
    fn default() -> Self {
        Self {
            interval: Duration::from_secs(1),
            count: None,
            json: false,
            ansi: false,
            timeout: Duration::from_secs(5),
            stale_after: Duration::from_secs(3),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("no georef daemon on bus prefix `{prefix}` (is the service running?)")]
    NoDaemon { prefix: String },
    #[error("receiving from {service}: {detail}")]
    Receive { service: String, detail: String },
    #[error("writing the monitor output: {0}")]
    Output(#[from] io::Error),
}

/// What the monitor saw of the nav stream over the last refresh interval.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NavRate {
    /// Solutions received per second.
    pub rate_hz: f64,
    /// Solutions this monitor missed (`seq` gaps) since it started.
    pub missed: u64,
}

/// Watches the daemon on `prefix` and writes a refresh to `out` every
/// `opts.interval`, `opts.count` times (or until an error).
pub fn monitor(
    prefix: &str,
    opts: &MonitorOptions,
    out: &mut impl Write,
) -> Result<(), MonitorError> {
    let bus = Bus::new(prefix)?;
    let health_sub = bus.subscriber::<HealthMsg>(Topic::Health)?;
    let nav_sub = bus.subscriber::<NavMsg>(Topic::Nav)?;
    let recv_err = |topic: Topic, e: &dyn std::fmt::Debug| MonitorError::Receive {
        service: bus.service_name(topic),
        detail: format!("{e:?}"),
    };
    let started = Instant::now();
    let mut health: Option<(HealthMsg, Instant)> = None;
    let mut nav: Option<(NavMsg, Instant)> = None;
    let mut next_nav_seq: Option<u64> = None;
    let mut rate = NavRate::default();
    let mut refreshes = 0usize;
    let poll = Duration::from_millis(50).min(opts.interval);
    loop {
        let period_start = Instant::now();
        let mut nav_count = 0u64;
        while period_start.elapsed() < opts.interval {
            while let Some(s) = health_sub
                .receive()
                .map_err(|e| recv_err(Topic::Health, &e))?
            {
                health = Some((*s.payload(), Instant::now()));
            }
            while let Some(s) = nav_sub.receive().map_err(|e| recv_err(Topic::Nav, &e))? {
                let m = *s.payload();
                if let Some(n) = next_nav_seq
                    && m.seq > n
                {
                    rate.missed += m.seq - n;
                }
                next_nav_seq = Some(m.seq + 1);
                nav_count += 1;
                nav = Some((m, Instant::now()));
            }
            if health.is_none() && nav.is_none() && started.elapsed() >= opts.timeout {
                return Err(MonitorError::NoDaemon {
                    prefix: prefix.to_owned(),
                });
            }
            std::thread::sleep(poll.min(opts.interval.saturating_sub(period_start.elapsed())));
        }
        rate.rate_hz = nav_count as f64 / period_start.elapsed().as_secs_f64();
        if health.is_none() && nav.is_none() {
            continue;
        }
        let h = health.as_ref().map(|(m, _)| m);
        let n = nav.as_ref().map(|(m, _)| m);
        let health_age = health.as_ref().map(|(_, t)| t.elapsed());
        let stale = health_age.is_none_or(|a| a > opts.stale_after);
        if opts.json {
            let mut v = render_json(h, n, &rate);
            v["stale"] = serde_json::Value::Bool(stale);
            writeln!(out, "{v}")?;
        } else {
            let mut text = String::new();
            if opts.ansi {
                text.push_str("\x1b[H\x1b[2J");
            }
            let _ = writeln!(
                text,
                "georef monitor — bus `{prefix}` — {}",
                chrono::DateTime::from_timestamp_nanos(crate::bus::unix_now_ns())
                    .format("%Y-%m-%d %H:%M:%S UTC")
            );
            if stale {
                let _ = match health_age {
                    Some(a) => writeln!(
                        text,
                        "!! no health message for {:.1} s: the daemon may have stopped",
                        a.as_secs_f64()
                    ),
                    None => writeln!(text, "!! no health message yet"),
                };
            }
            text.push_str(&render(h, n));
            let _ = writeln!(
                text,
                "nav received  {:.1} Hz  ({} missed by this monitor)",
                rate.rate_hz, rate.missed
            );
            if !opts.ansi {
                text.push('\n');
            }
            out.write_all(text.as_bytes())?;
        }
        out.flush()?;
        refreshes += 1;
        if opts.count.is_some_and(|c| refreshes >= c) {
            return Ok(());
        }
    }
}

fn age(s: f64) -> String {
    if s < 0.0 {
        "never".into()
    } else {
        format!("{s:.1} s")
    }
}

fn device_row(d: &DeviceHealth) -> String {
    format!(
        "{:<8} {:<10} {:>8.1} {:>10} {:>12} {:>7} {:>7} {:>6} {:>8}",
        d.name_str(),
        link_state::name(d.state),
        d.rate_hz,
        d.frames,
        d.bytes,
        d.checksum_errors,
        d.gaps,
        d.reconnects,
        age(d.last_age_s)
    )
}

/// The table of one refresh: devices and counters from the health message, the
/// solution from the latest nav message.
pub fn render(health: Option<&HealthMsg>, nav: Option<&NavMsg>) -> String {
    let mut s = String::new();
    match health {
        Some(h) => {
            let _ = writeln!(
                s,
                "uptime {:.0} s   mode {}   health #{}",
                h.uptime_s,
                mode::name(h.mode),
                h.seq
            );
            let _ = writeln!(
                s,
                "{:<8} {:<10} {:>8} {:>10} {:>12} {:>7} {:>7} {:>6} {:>8}",
                "device", "state", "rate Hz", "frames", "bytes", "errors", "gaps", "reconn", "last"
            );
            let n = (h.n_devices as usize).min(h.devices.len());
            for d in &h.devices[..n] {
                let _ = writeln!(s, "{}", device_row(d));
            }
            let _ = writeln!(
                s,
                "latency  p50 {:.0} µs  p99 {:.0} µs  max {:.0} µs   imu age {}  gnss age {}",
                h.latency_p50_us,
                h.latency_p99_us,
                h.latency_max_us,
                age(h.imu_age_s),
                age(h.gnss_age_s)
            );
            let _ = writeln!(
                s,
                "imu epochs {}  missed {}   gnss used {}  rejected {}   late applied {}  dropped {}   nav dropped {}",
                h.imu_epochs,
                h.imu_missed,
                h.gnss_used,
                h.gnss_rejected,
                h.late_applied,
                h.late_dropped,
                h.nav_dropped
            );
        }
        None => s.push_str("health   (none received yet)\n"),
    }
    match nav {
        Some(n) => {
            let [vn, ve, vd] = n.v_n;
            let speed = vn.hypot(ve);
            let _ = writeln!(
                s,
                "solution t {:.3} s (week {})  mode {}",
                n.t,
                n.week,
                mode::name(n.mode)
            );
            let _ = writeln!(
                s,
                "position lat {:.8}°  lon {:.8}°  h {:.3} m   σh {:.3} m  σv {:.3} m",
                n.lat.to_degrees(),
                n.lon.to_degrees(),
                n.h,
                n.sigma_horizontal(),
                n.sigma_pos_ned[2]
            );
            let _ = writeln!(
                s,
                "velocity N {vn:.3}  E {ve:.3}  D {vd:.3} m/s   speed {speed:.2} m/s ({:.1} km/h)",
                speed * 3.6
            );
            let _ = writeln!(
                s,
                "attitude roll {:.3}°  pitch {:.3}°  heading {:.3}°   σ heading {:.3}°",
                n.rpy[0].to_degrees(),
                n.rpy[1].to_degrees(),
                yaw_0_360(n.rpy[2].to_degrees()),
                n.sigma_att[2].to_degrees()
            );
        }
        None => s.push_str("solution (none received yet: aligning or not running)\n"),
    }
    s
}

/// One refresh as JSON (units in the key names).
pub fn render_json(
    health: Option<&HealthMsg>,
    nav: Option<&NavMsg>,
    rate: &NavRate,
) -> serde_json::Value {
    let health = health.map(|h| {
        let n = (h.n_devices as usize).min(h.devices.len());
        let devices: Vec<_> = h.devices[..n]
            .iter()
            .map(|d| {
                serde_json::json!({
                    "name": d.name_str(),
                    "state": link_state::name(d.state),
                    "rate_hz": d.rate_hz,
                    "frames": d.frames,
                    "bytes": d.bytes,
                    "checksum_errors": d.checksum_errors,
                    "gaps": d.gaps,
                    "reconnects": d.reconnects,
                    "last_age_s": d.last_age_s,
                })
            })
            .collect();
        serde_json::json!({
            "seq": h.seq,
            "uptime_s": h.uptime_s,
            "mode": mode::name(h.mode),
            "devices": devices,
            "latency_p50_us": h.latency_p50_us,
            "latency_p99_us": h.latency_p99_us,
            "latency_max_us": h.latency_max_us,
            "imu_age_s": h.imu_age_s,
            "gnss_age_s": h.gnss_age_s,
            "imu_epochs": h.imu_epochs,
            "imu_missed": h.imu_missed,
            "gnss_used": h.gnss_used,
            "gnss_rejected": h.gnss_rejected,
            "late_applied": h.late_applied,
            "late_dropped": h.late_dropped,
            "nav_dropped": h.nav_dropped,
        })
    });
    let nav = nav.map(|n| {
        serde_json::json!({
            "seq": n.seq,
            "week": n.week,
            "sow": n.t,
            "mode": mode::name(n.mode),
            "lat_deg": n.lat.to_degrees(),
            "lon_deg": n.lon.to_degrees(),
            "h_m": n.h,
            "sigma_h_m": n.sigma_horizontal(),
            "v_ned_mps": n.v_n,
            "rpy_deg": [n.rpy[0].to_degrees(), n.rpy[1].to_degrees(), yaw_0_360(n.rpy[2].to_degrees())],
        })
    });
    serde_json::json!({
        "health": health,
        "nav": nav,
        "nav_rate_hz": rate.rate_hz,
        "nav_missed": rate.missed,
    })
}

#[cfg(test)]
mod tests;
