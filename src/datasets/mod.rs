//! Readers for recorded data sets: IMU, GNSS, reference trajectories.
//!
//! Every reader streams its file line by line and returns a `Vec`; blank lines and
//! lines whose first non-blank character is `#` or `%` are skipped anywhere in the
//! file; a missing final newline and CRLF line ends are fine. Every failure is a
//! [`DatasetError`] naming the file, the 1-based line and the problem; no input
//! makes a reader panic. Times are returned as given by the file (GPS seconds of
//! week for KF-GINS, seconds of day for KITTI, Unix seconds for EuRoC): the rest of
//! the system only needs monotonic seconds. All readers require strictly
//! increasing times.
//!
//! | format | IMU | GNSS | reference |
//! |---|---|---|---|
//! | KF-GINS text | [`read_imu`] `kf-gins` | [`read_gnss`] `kf-gins` | [`read_kfgins_nav`] |
//! | EuRoC ASL | [`read_imu`] `euroc` (sensor frame S!) | – | [`read_tum`] |
//! | KITTI-00 (GTSAM export) | [`read_imu`] `kitti00` | [`read_gnss`] `kitti00`, [`read_kitti00_gps`] | [`read_kitti00_truth`] |

mod aiding;
pub mod cadence;
mod euroc;
mod kfgins;
mod kitti;
mod text;
mod tum;

pub use aiding::{CameraImuCalibration, read_camera_imu, read_dmi_csv, read_rel_poses};
pub use kitti::{
    KITTI00_GPS_SIGMA_NED_M, KITTI00_GT_TIME_OFFSET_S, KITTI00_IMU_RATE_HZ, KITTI00_ORIGIN,
    read_kitti00_gps, read_kitti00_truth,
};
pub use tum::read_tum;

use crate::ins::{ImuSample, NavState};
pub use crate::measurement::GnssFix;
use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// A data-set reading failure: which file, which line (1-based; `None` when the
/// file could not be opened or the problem concerns no single line), and what.
/// Displays as `path:line: problem` (or `path: problem`); the message is complete,
/// so no `source` chain is attached.
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {problem}", .path.display(), LineSuffix(*.line))]
pub struct DatasetError {
    pub path: PathBuf,
    pub line: Option<usize>,
    pub problem: Problem,
}

impl DatasetError {
    pub(crate) fn new(path: &Path, line: Option<usize>, problem: Problem) -> Self {
        Self {
            path: path.to_path_buf(),
            line,
            problem,
        }
    }
}

/// `:N` for a line number, nothing otherwise.
struct LineSuffix(Option<usize>);

impl fmt::Display for LineSuffix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(n) => write!(f, ":{n}"),
            None => Ok(()),
        }
    }
}

fn fmt_counts(counts: &[usize]) -> String {
    match counts {
        [] => "no".to_string(),
        [one] => one.to_string(),
        [init @ .., last] => {
            let head: Vec<String> = init.iter().map(|c| c.to_string()).collect();
            format!("{} or {}", head.join(", "), last)
        }
    }
}

/// What went wrong on a line (or with a file).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Problem {
    #[error("cannot read the file: {0}")]
    Io(io::Error),
    #[error("the line is not valid UTF-8 text")]
    NotUtf8,
    #[error("the line is longer than {max} bytes")]
    LineTooLong { max: usize },
    #[error("wrong column count: expected {} columns, found {found}", fmt_counts(.expected))]
    ColumnCount {
        expected: &'static [usize],
        found: usize,
    },
    #[error("column {column}: cannot parse {text:?} as a number")]
    BadNumber { column: usize, text: String },
    #[error("column {column}: {text:?} is not a finite number (NaN or infinite)")]
    NotFinite { column: usize, text: String },
    #[error("non-monotonic time: {t} s is before the previous time {prev} s")]
    TimeBackwards { prev: f64, t: f64 },
    #[error("time step {dt} s is not positive (previous time {prev} s)")]
    NonPositiveStep { prev: f64, dt: f64 },
    #[error("unknown format: {0}")]
    UnknownFormat(String),
    #[error("invalid value: {0}")]
    Invalid(String),
}

/// Checks that `t` follows `prev` strictly; returns the step.
pub(crate) fn check_step(line: &text::Line<'_>, prev: f64, t: f64) -> Result<f64, DatasetError> {
    let dt = t - prev;
    if t < prev {
        Err(line.err(Problem::TimeBackwards { prev, t }))
    } else if dt <= 0.0 {
        Err(line.err(Problem::NonPositiveStep { prev, dt }))
    } else {
        Ok(dt)
    }
}

/// IMU file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum ImuFormat {
    /// KF-GINS text: `sow dθx dθy dθz dvx dvy dvz`, increments, forward-right-down.
    #[value(name = "kf-gins")]
    KfGins,
    /// EuRoC ASL `imu0/data.csv`: ns, rates and accelerations in the sensor frame S.
    #[value(name = "euroc")]
    Euroc,
    /// KITTI sequence 00 `imu.txt` as exported by GTSAM (x fwd, y left, z up).
    #[value(name = "kitti00")]
    Kitti00,
}

/// GNSS file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum GnssFormat {
    /// KF-GINS text: `sow lat lon h σN σE σD` (7 columns) or with velocity (13).
    #[value(name = "kf-gins")]
    KfGins,
    /// KITTI sequence 00 `gps.txt` as exported by GTSAM: `Time,X,Y,Z` local ENU.
    #[value(name = "kitti00")]
    Kitti00,
}

/// A format name that is not one of the known ones.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown format {name:?} (expected one of: {expected})")]
pub struct UnknownFormatName {
    pub name: String,
    pub expected: &'static str,
}

fn value_enum_from_str<T: clap::ValueEnum>(
    s: &str,
    expected: &'static str,
) -> Result<T, UnknownFormatName> {
    T::from_str(s.trim(), true).map_err(|_| UnknownFormatName {
        name: s.to_string(),
        expected,
    })
}

impl FromStr for ImuFormat {
    type Err = UnknownFormatName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        value_enum_from_str(s, "kf-gins, euroc, kitti00")
    }
}

impl FromStr for GnssFormat {
    type Err = UnknownFormatName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        value_enum_from_str(s, "kf-gins, kitti00")
    }
}

impl fmt::Display for ImuFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::KfGins => "kf-gins",
            Self::Euroc => "euroc",
            Self::Kitti00 => "kitti00",
        })
    }
}

impl fmt::Display for GnssFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::KfGins => "kf-gins",
            Self::Kitti00 => "kitti00",
        })
    }
}

/// Reads an IMU file into angle and velocity increments.
///
/// * `KfGins`: increments as stored, body frame forward-right-down. `dt` is the
///   difference of consecutive times; the first sample's `dt` is
///   `1/nominal_rate_hz` if given, otherwise the second sample's `dt` (a file with a
///   single sample then fails).
/// * `Euroc`: **the samples stay in the EuRoC sensor frame S** (which is not
///   forward-right-down); the body rotation is applied later from the
///   configuration. Rates are integrated to increments by the trapezoid rule; the
///   first row only starts the series.
/// * `Kitti00`: converted from x fwd / y left / z up to forward-right-down; the
///   first data row is dropped (bogus `dt`, followed by a 1.92 s gap); trapezoid
///   integration as for EuRoC.
///
/// `nominal_rate_hz` (default: none for KF-GINS, 200 Hz for EuRoC, 100 Hz for
/// KITTI) also sets the gap check: every step longer than 5 nominal intervals is
/// reported with `tracing::warn!` (see [`imu_gaps`] to get them as values).
pub fn read_imu(
    path: impl AsRef<Path>,
    format: ImuFormat,
    nominal_rate_hz: Option<f64>,
) -> Result<Vec<ImuSample>, DatasetError> {
    let path = path.as_ref();
    if let Some(r) = nominal_rate_hz
        && !(r.is_finite() && r > 0.0)
    {
        return Err(DatasetError::new(
            path,
            None,
            Problem::Invalid(format!(
                "nominal IMU rate {r} Hz must be positive and finite"
            )),
        ));
    }
    let (samples, rate) = match format {
        ImuFormat::KfGins => {
            let mut s = kfgins::read_imu(path, nominal_rate_hz)?;
            if let Some(r) = cadence::retime_from_cadence(&mut s) {
                tracing::warn!(
                    path = %path.display(),
                    jitter_ms = r.jitter_s * 1e3,
                    period_ms = r.period_s * 1e3,
                    lost_samples = r.missing,
                    "IMU stamps jitter about the sensor's cadence (a host's receive stamps): samples re-timed from the cadence, {:.3} ms RMS change; log the device's own sample times if it has them",
                    r.rms_change_s * 1e3
                );
            }
            let held = cadence::hold_lost_samples(&mut s);
            if held > 0 {
                tracing::warn!(
                    path = %path.display(),
                    rows = held,
                    "IMU rows after lost samples hold their own period only: their rate is held over the gap (the logger lost rows; log at the device's rate or keep its accumulated increments)"
                );
            }
            (s, nominal_rate_hz)
        }
        ImuFormat::Euroc => (
            euroc::read_imu(path)?,
            Some(nominal_rate_hz.unwrap_or(euroc::EUROC_IMU_RATE_HZ)),
        ),
        ImuFormat::Kitti00 => (
            kitti::read_imu(path)?,
            Some(nominal_rate_hz.unwrap_or(KITTI00_IMU_RATE_HZ)),
        ),
    };
    if let Some(rate) = rate {
        warn_gaps(path, &samples, 1.0 / rate);
    }
    Ok(samples)
}

/// Reads a GNSS file. KITTI fixes get the default σ [`KITTI00_GPS_SIGMA_NED_M`]; use
/// [`read_gnss_with_sigma`] to choose another.
pub fn read_gnss(path: impl AsRef<Path>, format: GnssFormat) -> Result<Vec<GnssFix>, DatasetError> {
    read_gnss_with_sigma(path, format, KITTI00_GPS_SIGMA_NED_M)
}

/// Reads a GNSS file; fixes of a format that carries no σ (KITTI) get
/// `unreported_sigma_ned` [m] (the configuration's `gnss.unreported_sigma_m`).
pub fn read_gnss_with_sigma(
    path: impl AsRef<Path>,
    format: GnssFormat,
    unreported_sigma_ned: [f64; 3],
) -> Result<Vec<GnssFix>, DatasetError> {
    let path = path.as_ref();
    match format {
        GnssFormat::KfGins => kfgins::read_gnss(path),
        GnssFormat::Kitti00 => {
            read_kitti00_gps(path, nalgebra::Vector3::from(unreported_sigma_ned))
        }
    }
}

/// One epoch of a KF-GINS navigation (result or reference) file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavRecord {
    /// GPS week (KF-GINS itself writes 0).
    pub week: u32,
    /// `nav.t` is the GPS second of week.
    pub nav: NavState,
}

/// Reads a KF-GINS navigation text file, `week sow lat lon h vN vE vD roll pitch
/// yaw` (degrees; yaw in 0–360 or ±180, wrapped to (−π, π]; the week may be written
/// as an integer or, as KF-GINS does, `0.000000000`). Epochs must increase in
/// (week, sow).
pub fn read_kfgins_nav(path: impl AsRef<Path>) -> Result<Vec<NavRecord>, DatasetError> {
    kfgins::read_nav(path.as_ref())
}

/// A gap in an IMU series: the sample ending at `t` covers `dt` seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuGap {
    /// Index of the sample that ends the gap.
    pub index: usize,
    /// End of the gap (s).
    pub t: f64,
    /// Length of the gap (s).
    pub dt: f64,
}

/// Samples whose `dt` exceeds `factor` nominal intervals.
pub fn imu_gaps(samples: &[ImuSample], nominal_dt: f64, factor: f64) -> Vec<ImuGap> {
    samples
        .iter()
        .enumerate()
        .filter(|(_, s)| s.dt > factor * nominal_dt)
        .map(|(index, s)| ImuGap {
            index,
            t: s.t,
            dt: s.dt,
        })
        .collect()
}

/// The gap threshold of [`read_imu`], in nominal intervals.
pub const IMU_GAP_FACTOR: f64 = 5.0;

fn warn_gaps(path: &Path, samples: &[ImuSample], nominal_dt: f64) {
    let gaps = imu_gaps(samples, nominal_dt, IMU_GAP_FACTOR);
    const SHOWN: usize = 10;
    for g in gaps.iter().take(SHOWN) {
        tracing::warn!(
            file = %path.display(),
            "IMU gap of {:.4} s ({:.1} nominal intervals) ending at t = {:.6} s (sample {})",
            g.dt,
            g.dt / nominal_dt,
            g.t,
            g.index
        );
    }
    if gaps.len() > SHOWN {
        tracing::warn!(file = %path.display(), "{} more IMU gaps not shown", gaps.len() - SHOWN);
    }
}

/// Converts a nanosecond timestamp to seconds with a single final rounding
/// (`ns as f64 * 1e-9` would first round `ns` to 53 bits: up to 128 ns error).
pub(crate) fn ns_to_s(ns: u64) -> f64 {
    (ns / 1_000_000_000) as f64 + (ns % 1_000_000_000) as f64 * 1e-9
}

#[cfg(test)]
pub(crate) mod test_util {
    use std::path::PathBuf;

    pub fn fixture(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(name)
    }

    /// A temporary file with the given content (kept alive by the returned handle).
    pub fn temp_file(content: &[u8]) -> tempfile::NamedTempFile {
        use std::io::Write;
        let mut f = tempfile::NamedTempFile::new().unwrap_or_else(|e| panic!("tempfile: {e}"));
        f.write_all(content)
            .unwrap_or_else(|e| panic!("write: {e}"));
        f.flush().unwrap_or_else(|e| panic!("flush: {e}"));
        f
    }

    /// The shared real data directory, or `None` (with a note) when absent.
    pub fn shared_data(sub: &str) -> Option<PathBuf> {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data")
            .join(sub);
        if p.is_dir() {
            Some(p)
        } else {
            println!("note: {} absent, skipping the real-data test", p.display());
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_util::temp_file;
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn format_names() {
        assert_eq!("kf-gins".parse::<ImuFormat>(), Ok(ImuFormat::KfGins));
        assert_eq!("EUROC".parse::<ImuFormat>(), Ok(ImuFormat::Euroc));
        assert_eq!("kitti00".parse::<ImuFormat>(), Ok(ImuFormat::Kitti00));
        assert_eq!("kitti00".parse::<GnssFormat>(), Ok(GnssFormat::Kitti00));
        assert!("euroc".parse::<GnssFormat>().is_err());
        assert_eq!(ImuFormat::Kitti00.to_string(), "kitti00");
        assert_eq!(GnssFormat::KfGins.to_string(), "kf-gins");
        let names: Vec<String> = <ImuFormat as clap::ValueEnum>::value_variants()
            .iter()
            .map(|v| v.to_string())
            .collect();
        assert_eq!(names, ["kf-gins", "euroc", "kitti00"]);
    }

    #[test]
    fn error_display_names_file_and_line() {
        let e = DatasetError::new(
            Path::new("a/b.txt"),
            Some(7),
            Problem::ColumnCount {
                expected: &[7, 13],
                found: 6,
            },
        );
        assert_eq!(
            e.to_string(),
            "a/b.txt:7: wrong column count: expected 7 or 13 columns, found 6"
        );
        let e = DatasetError::new(Path::new("x"), None, Problem::Invalid("bad".into()));
        assert_eq!(e.to_string(), "x: invalid value: bad");
    }

    #[test]
    fn missing_file_is_an_error() {
        let e = read_imu("/nonexistent/imu.txt", ImuFormat::KfGins, None);
        assert!(matches!(
            e,
            Err(DatasetError {
                line: None,
                problem: Problem::Io(_),
                ..
            })
        ));
        assert!(read_imu("/nonexistent", ImuFormat::KfGins, Some(-1.0)).is_err());
    }

    #[test]
    fn nanoseconds_keep_precision() {
        let ns = 1_403_715_273_262_142_976u64;
        // The correctly rounded double of the exact decimal value.
        let exact: f64 = "1403715273.262142976".parse().unwrap_or_default();
        assert_eq!(ns_to_s(ns), exact);
    }

    #[test]
    fn gaps_are_found() {
        let s: Vec<ImuSample> = [0.01, 0.01, 0.2, 0.01]
            .iter()
            .scan(0.0, |t, dt| {
                *t += dt;
                Some(ImuSample::zero(*t, *dt))
            })
            .collect();
        let g = imu_gaps(&s, 0.01, IMU_GAP_FACTOR);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].index, 2);
    }

    fn all_readers(path: &Path) {
        // Results are irrelevant; only the absence of panics matters.
        for f in [ImuFormat::KfGins, ImuFormat::Euroc, ImuFormat::Kitti00] {
            let _ = read_imu(path, f, None);
            let _ = read_imu(path, f, Some(100.0));
        }
        for f in [GnssFormat::KfGins, GnssFormat::Kitti00] {
            let _ = read_gnss(path, f);
        }
        let _ = read_kfgins_nav(path);
        let _ = read_tum(path);
    }

    /// Lines made of plausible tokens so that parsing gets past the first checks.
    fn line_strategy() -> impl Strategy<Value = String> {
        let token = prop_oneof![
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("-0".to_string()),
            Just("#".to_string()),
            Just("Time".to_string()),
            Just("1e308".to_string()),
            Just("1e999".to_string()),
            Just("18446744073709551616".to_string()),
            (-1e6f64..1e6).prop_map(|x| x.to_string()),
            (0u64..2_000_000_000_000_000_000).prop_map(|x| x.to_string()),
            (0.0f64..100.0).prop_map(|x| format!("{x:.3}")),
            "[a-zA-Z,.;\\- ]{0,6}",
        ];
        let sep = prop_oneof![Just(" "), Just(","), Just("\t"), Just(", ")];
        (prop::collection::vec(token, 0..15), sep).prop_map(|(t, s)| t.join(s))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
            let f = temp_file(&bytes);
            all_readers(f.path());
        }

        #[test]
        fn random_lines_never_panic(lines in prop::collection::vec(line_strategy(), 0..12), header in 0usize..3) {
            let mut text = match header {
                0 => String::new(),
                1 => "Time dt accelX accelY accelZ omegaX omegaY omegaZ\n".to_string(),
                _ => "Time,X,Y,Z\n".to_string(),
            };
            text.push_str(&lines.join("\n"));
            let f = temp_file(text.as_bytes());
            all_readers(f.path());
        }
    }
}
