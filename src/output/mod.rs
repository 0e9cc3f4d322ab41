//! Solution writers: KF-GINS navigation text, TUM trajectory, CSV with standard
//! deviations, and streamed GeoJSON.
//!
//! All writers take any [`Write`] (use a `BufWriter<File>`, as [`create_writer`]
//! does), format each record into a reused line buffer with the fast fixed-decimal
//! formatter in [`fixed`], hold no per-record state (constant memory), and are
//! finished by [`SolutionWriter::finish`], which writes any trailer and flushes.
//! Dropping an unfinished writer finishes it, ignoring errors (so a GeoJSON file
//! is closed even on an early return); call `finish` to see the errors. Writing
//! after `finish` is an error.
//!
//! Degrees appear only here, at the edge; yaw is printed in [0, 360) everywhere.

pub mod fixed;

mod csv;
mod geojson;
pub mod gpsd;
mod kfgins;
pub mod mcap;
pub mod nmea_out;
pub mod rotating;
mod tum;

pub use csv::{CSV_HEADER, CsvWriter};
pub use geojson::GeojsonWriter;
pub use kfgins::KfGinsNavWriter;
pub use tum::TumWriter;

use crate::attitude::Euler;
use crate::ins::NavState;
use nalgebra::Vector3;
use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;
use std::str::FromStr;

/// 1σ uncertainties of a solution epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolutionSigma {
    /// Position σ along north, east, down (m).
    pub pos_ned_m: Vector3<f64>,
    /// Velocity σ along north, east, down [m/s].
    pub vel_ned_mps: Vector3<f64>,
    /// Attitude σ of roll, pitch, yaw (rad).
    pub att_rpy_rad: Vector3<f64>,
}

/// One output epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolutionRecord {
    /// GPS week (0 when unknown, as KF-GINS writes).
    pub week: u32,
    /// The navigation state; `nav.t` is printed as the time column.
    pub nav: NavState,
    pub sigma: Option<SolutionSigma>,
}

/// A sink for solution records.
pub trait SolutionWriter {
    /// Writes one record.
    fn write(&mut self, rec: &SolutionRecord) -> io::Result<()>;
    /// Writes any trailer and flushes. Further `write`s fail; further `finish`es
    /// do nothing.
    fn finish(&mut self) -> io::Result<()>;
}

/// Output file formats.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum OutputFormat {
    /// KF-GINS navigation result text (`week sow lat lon h vN vE vD roll pitch yaw`).
    #[value(name = "kf-gins")]
    KfGins,
    /// TUM trajectory `t x y z qx qy qz qw` in a local ENU frame.
    #[value(name = "tum")]
    Tum,
    /// CSV with standard deviations.
    #[value(name = "csv")]
    Csv,
    /// GeoJSON FeatureCollection with one LineString.
    #[value(name = "geojson")]
    Geojson,
    /// MCAP for Foxglove: `/nav/fix` (foxglove.LocationFix) and `/nav/state` (JSON).
    #[value(name = "mcap")]
    Mcap,
}

impl OutputFormat {
    /// The usual file extension.
    pub fn extension(self) -> &'static str {
        match self {
            Self::KfGins => "nav",
            Self::Tum => "tum",
            Self::Csv => "csv",
            Self::Geojson => "geojson",
            Self::Mcap => "mcap",
        }
    }
}

impl fmt::Display for OutputFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::KfGins => "kf-gins",
            Self::Tum => "tum",
            Self::Csv => "csv",
            Self::Geojson => "geojson",
            Self::Mcap => "mcap",
        })
    }
}

impl FromStr for OutputFormat {
    type Err = crate::datasets::UnknownFormatName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        <Self as clap::ValueEnum>::from_str(s.trim(), true).map_err(|_| {
            crate::datasets::UnknownFormatName {
                name: s.to_string(),
                expected: "kf-gins, tum, csv, geojson",
            }
        })
    }
}

/// Options of [`create_writer_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterOptions {
    /// GeoJSON: keep every n-th record (the last one is always kept). 1 keeps all.
    pub geojson_every: usize,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self { geojson_every: 1 }
    }
}

const FILE_BUFFER: usize = 256 * 1024;

/// Creates (truncates) `path` and returns a buffered writer of `format`.
pub fn create_writer(
    path: impl AsRef<Path>,
    format: OutputFormat,
) -> io::Result<Box<dyn SolutionWriter + Send>> {
    create_writer_with(path, format, &WriterOptions::default())
}

/// [`create_writer`] with options.
pub fn create_writer_with(
    path: impl AsRef<Path>,
    format: OutputFormat,
    options: &WriterOptions,
) -> io::Result<Box<dyn SolutionWriter + Send>> {
    let out = BufWriter::with_capacity(FILE_BUFFER, File::create(path)?);
    Ok(match format {
        OutputFormat::KfGins => Box::new(KfGinsNavWriter::new(out)),
        OutputFormat::Tum => Box::new(TumWriter::new(out)),
        OutputFormat::Csv => Box::new(CsvWriter::new(out)),
        OutputFormat::Geojson => {
            Box::new(GeojsonWriter::with_decimation(out, options.geojson_every))
        }
        OutputFormat::Mcap => Box::new(mcap::McapSolutionWriter::new(out)?),
    })
}

/// Decimates the per-IMU-epoch solution stream of the live outputs (gpsd, NMEA) to
/// `rate_hz`: the first solution in each 1/rate slot of GPS time passes. Slots are
/// taken from the time of validity, not the wall clock, so a replay decimates exactly
/// like the live run and every output shows the same epochs.
#[derive(Debug, Clone)]
pub struct RateGate {
    rate_hz: f64,
    last: Option<(u32, i64)>,
}

impl RateGate {
    /// Time stamps this close below a slot boundary count into the next slot, so
    /// `456300.1` stored as `456300.09999999998` opens the slot it names [s].
    const BOUNDARY_TOLERANCE_S: f64 = 1e-6;

    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            last: None,
        }
    }

    /// Whether the solution at GPS `week`, `sow` [s] opens a new slot. A jump back
    /// in time (a replay restarted) opens one too.
    pub fn pass(&mut self, week: u32, sow: f64) -> bool {
        let slot = ((sow + Self::BOUNDARY_TOLERANCE_S) * self.rate_hz).floor() as i64;
        let key = (week, slot);
        if self.last == Some(key) {
            return false;
        }
        self.last = Some(key);
        true
    }
}

/// What a navigation mode means to a consumer of the live outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FixKind {
    /// Aligning, degraded (no IMU data) or unknown: nothing to report as a fix.
    None,
    /// GNSS-aided (or recovering) or stationary after alignment: inertial blended with
    /// GNSS.
    Aided,
    /// GNSS outage (inertial only), or a solution bridged across a long IMU gap.
    DeadReckoning,
}

impl FixKind {
    pub(crate) fn of(m: u32) -> Self {
        use crate::bus::mode;
        match m {
            mode::GNSS_AIDED | mode::STATIONARY | mode::RECOVERY => Self::Aided,
            // Bridged across a long IMU gap: reported, but as an estimated (DR) fix.
            mode::DEAD_RECKONING | mode::DEGRADED_IMU_GAP => Self::DeadReckoning,
            _ => Self::None,
        }
    }
}

/// Below this horizontal speed the direction of motion is noise and no course over
/// ground is reported [m/s].
pub(crate) const MIN_SPEED_FOR_TRACK_MPS: f64 = 0.1;

/// Horizontal speed [m/s] and course over ground [deg true, [0, 360)] of `v_n`; no
/// course below [`MIN_SPEED_FOR_TRACK_MPS`].
pub(crate) fn ground_track(v_n: &[f64; 3]) -> (f64, Option<f64>) {
    let speed = v_n[0].hypot(v_n[1]);
    let track =
        (speed >= MIN_SPEED_FOR_TRACK_MPS).then(|| yaw_0_360(v_n[1].atan2(v_n[0]).to_degrees()));
    (speed, track)
}

/// Roll, pitch, yaw [deg] of `q_nb` with yaw in [0, 360).
pub(crate) fn rpy_deg(nav: &NavState) -> [f64; 3] {
    let e = Euler::from_quaternion(&nav.q_nb);
    [
        e.roll.to_degrees(),
        e.pitch.to_degrees(),
        yaw_0_360(e.yaw.to_degrees()),
    ]
}

/// Maps degrees to [0, 360).
pub(crate) fn yaw_0_360(deg: f64) -> f64 {
    let y = deg.rem_euclid(360.0);
    // rem_euclid can return 360.0 for tiny negative inputs.
    if y >= 360.0 { 0.0 } else { y }
}

/// The output side every writer shares: the sink, the line being assembled, and the
/// finished latch (a write after `finish` fails; a second `finish` does nothing).
#[derive(Debug)]
pub(crate) struct LineOut<W: Write> {
    out: W,
    /// Text assembled for the next write (one or more complete lines).
    pub(crate) line: Vec<u8>,
    finished: bool,
}

impl<W: Write> LineOut<W> {
    pub(crate) fn new(out: W, capacity: usize) -> Self {
        Self {
            out,
            line: Vec::with_capacity(capacity),
            finished: false,
        }
    }

    /// Fails once the writer is finished.
    pub(crate) fn check_open(&self) -> io::Result<()> {
        if self.finished {
            Err(io::Error::other("solution writer already finished"))
        } else {
            Ok(())
        }
    }

    pub(crate) fn is_finished(&self) -> bool {
        self.finished
    }

    /// Writes the assembled text and clears the buffer.
    pub(crate) fn commit(&mut self) -> io::Result<()> {
        let r = self.out.write_all(&self.line);
        self.line.clear();
        r
    }

    /// Writes whatever the writer assembled as its trailer, flushes, and latches.
    pub(crate) fn close(&mut self) -> io::Result<()> {
        if self.finished {
            return Ok(());
        }
        self.finished = true;
        self.commit()?;
        self.out.flush()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;
    use crate::earth::Geodetic;

    pub fn record(t: f64, lat: f64, lon: f64, h: f64, rpy_deg: [f64; 3]) -> SolutionRecord {
        SolutionRecord {
            week: 2017,
            nav: NavState {
                t,
                pos: Geodetic::from_degrees(lat, lon, h),
                v_n: Vector3::new(1.25, -0.5, 0.125),
                q_nb: Euler::from_degrees(rpy_deg[0], rpy_deg[1], rpy_deg[2]).to_quaternion(),
            },
            sigma: None,
        }
    }

    #[test]
    fn rate_gate_slots_by_time_of_validity() {
        let mut g = RateGate::new(10.0);
        // 1 s of 200 Hz epochs starting on a slot boundary: exactly 10 pass, at the
        // boundaries, even though k * 0.005 is not exact in binary.
        let passed: Vec<f64> = (0..200)
            .map(|k| 456_300.0 + k as f64 * 0.005)
            .filter(|&t| g.pass(2390, t))
            .collect();
        assert_eq!(passed.len(), 10);
        for (i, t) in passed.iter().enumerate() {
            assert!((t - (456_300.0 + i as f64 * 0.1)).abs() < 1e-6, "{t}");
        }
        // A new week with the same slot number passes; a repeat does not.
        assert!(g.pass(2391, 456_300.9));
        assert!(!g.pass(2391, 456_300.95));
        // Time going back (replay restart) passes.
        assert!(g.pass(2390, 0.0));
    }

    #[test]
    fn ground_track_direction() {
        let (s, t) = ground_track(&[3.0, 4.0, -1.0]);
        assert_eq!(s, 5.0);
        assert!((t.unwrap() - 4f64.atan2(3.0).to_degrees()).abs() < 1e-12);
        assert_eq!(ground_track(&[0.0, -2.0, 0.0]).1, Some(270.0));
        assert_eq!(ground_track(&[0.05, 0.05, 0.0]).1, None);
    }

    #[test]
    fn yaw_range() {
        assert_eq!(yaw_0_360(-90.0), 270.0);
        assert_eq!(yaw_0_360(180.0), 180.0);
        assert_eq!(yaw_0_360(-1e-300), 0.0);
        assert_eq!(yaw_0_360(360.0), 0.0);
    }

    #[test]
    fn format_names() {
        assert_eq!("kf-gins".parse::<OutputFormat>(), Ok(OutputFormat::KfGins));
        assert_eq!("GeoJSON".parse::<OutputFormat>(), Ok(OutputFormat::Geojson));
        assert!("kml".parse::<OutputFormat>().is_err());
        let names: Vec<String> = <OutputFormat as clap::ValueEnum>::value_variants()
            .iter()
            .map(|v| v.to_string())
            .collect();
        assert_eq!(names, ["kf-gins", "tum", "csv", "geojson", "mcap"]);
    }

    #[test]
    fn create_writer_every_format() {
        let dir = tempfile::tempdir().unwrap();
        for f in <OutputFormat as clap::ValueEnum>::value_variants() {
            let p = dir.path().join(format!("out.{}", f.extension()));
            let mut w = create_writer(&p, *f).unwrap();
            w.write(&record(1.0, 30.0, 114.0, 20.0, [1.0, 2.0, 3.0]))
                .unwrap();
            w.write(&record(2.0, 30.0001, 114.0, 20.0, [1.0, 2.0, 3.0]))
                .unwrap();
            w.finish().unwrap();
            w.finish().unwrap();
            assert!(w.write(&record(3.0, 30.0, 114.0, 20.0, [0.0; 3])).is_err());
            if *f == OutputFormat::Mcap {
                let bytes = std::fs::read(&p).unwrap();
                let n = ::mcap::MessageStream::new(&bytes).unwrap().count();
                assert_eq!(n, 4, "two fixes and two states");
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            assert!(text.ends_with('\n'), "{f}: {text:?}");
        }
    }

    /// 120 000 KF-GINS lines (600 s at 200 Hz) must take well under 0.2 s.
    #[test]
    fn kfgins_throughput() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("speed.nav");
        let recs: Vec<SolutionRecord> = (0..120_000)
            .map(|k| {
                let t = 456_300.0 + k as f64 * 0.005;
                record(
                    t,
                    30.5 + k as f64 * 1e-8,
                    114.3,
                    21.0,
                    [0.5, -1.0, k as f64 * 0.003],
                )
            })
            .collect();
        let start = std::time::Instant::now();
        let mut w = create_writer(&p, OutputFormat::KfGins).unwrap();
        for r in &recs {
            w.write(r).unwrap();
        }
        w.finish().unwrap();
        let el = start.elapsed();
        println!("120000 KF-GINS lines in {:.1} ms", el.as_secs_f64() * 1e3);
        // Generous bound for unoptimised/debug or loaded CI builds; the
        // optimised figure is printed above.
        assert!(el.as_secs_f64() < 2.0, "{el:?}");
    }
}
