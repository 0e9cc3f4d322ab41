//! Trajectories to evaluate, read from what georef writes or ships: KF-GINS
//! navigation text, our CSV with standard deviations (`georef replay --out-format
//! csv`), and, for the truth, a simulated capture's `/truth/nav` channel.
//!
//! The format is told by the content, not the file name: a first data line starting
//! with `sow,` is our CSV (its header), else the text is read as KF-GINS nav; a file
//! starting with the MCAP magic is a capture.

use crate::attitude::Euler;
use crate::capture::truth::TruthNav;
use crate::capture::{CaptureItem, META_SIMULATOR, TOPIC_TRUTH_NAV};
use crate::earth::{Geodetic, wrap_pi};
use crate::ins::NavState;
use crate::output::CSV_HEADER;
use nalgebra::Vector3;
use std::io::{BufRead, Read};
use std::path::Path;

/// How a trajectory file was written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackFormat {
    KfGinsNav,
    /// Our CSV (`output::CsvWriter`), σ where the writer had them.
    Csv,
    /// A capture's simulator truth.
    CaptureTruth,
}

impl std::fmt::Display for TrackFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::KfGinsNav => "KF-GINS nav",
            Self::Csv => "CSV with σ",
            Self::CaptureTruth => "capture truth",
        })
    }
}

/// One epoch of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackEpoch {
    /// `nav.t`: GPS seconds of week.
    pub nav: NavState,
    /// 1σ of the position, NED [m], when the file has it.
    pub sigma_pos_ned: Option<Vector3<f64>>,
    /// 1σ of roll, pitch, yaw [rad], when the file has it.
    pub sigma_rpy: Option<Vector3<f64>>,
}

/// A trajectory read from a file.
#[derive(Debug, Clone)]
pub struct Track {
    pub format: TrackFormat,
    pub epochs: Vec<TrackEpoch>,
    /// GPS week of the first epoch, when the file tells it (KF-GINS itself writes 0).
    pub week: Option<u32>,
    /// GPS outage windows the file declares (a simulated capture's `outages_sow`).
    pub outages: Vec<(f64, f64)>,
}

impl Track {
    pub fn states(&self) -> Vec<NavState> {
        self.epochs.iter().map(|e| e.nav).collect()
    }

    /// Whether any epoch carries a position σ.
    pub fn has_sigma(&self) -> bool {
        self.epochs.iter().any(|e| e.sigma_pos_ned.is_some())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{}: {source}", .path.display())]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Dataset(#[from] crate::datasets::DatasetError),
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error("{}:{line}: {problem}", .path.display())]
    Csv {
        path: std::path::PathBuf,
        line: usize,
        problem: String,
    },
    #[error("{}: {problem}", .path.display())]
    Other {
        path: std::path::PathBuf,
        problem: String,
    },
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP";

/// Reads a trajectory, telling the format from the content (module docs).
pub fn read_track(path: &Path) -> Result<Track, InputError> {
    let io = |source| InputError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut head = [0u8; 5];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(io)?;
    if head[..n] == *MCAP_MAGIC {
        return read_capture_truth(path);
    }
    let first = std::io::BufReader::new(std::fs::File::open(path).map_err(io)?)
        .lines()
        .map_while(Result::ok)
        .find(|l| {
            let t = l.trim_start();
            !t.is_empty() && !t.starts_with('#') && !t.starts_with('%')
        });
    match first {
        Some(l) if l.trim_start().starts_with("sow,") => read_csv(path),
        _ => {
            let recs = crate::datasets::read_kfgins_nav(path)?;
            Ok(Track {
                format: TrackFormat::KfGinsNav,
                week: recs.first().map(|r| r.week),
                epochs: recs
                    .iter()
                    .map(|r| TrackEpoch {
                        nav: r.nav,
                        sigma_pos_ned: None,
                        sigma_rpy: None,
                    })
                    .collect(),
                outages: Vec::new(),
            })
        }
    }
}

/// Our CSV (see `output::csv`): the header line, then 19 columns, σ fields either
/// all present or all empty.
fn read_csv(path: &Path) -> Result<Track, InputError> {
    let text = std::fs::read_to_string(path).map_err(|source| InputError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let err = |line: usize, problem: String| InputError::Csv {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let mut epochs: Vec<TrackEpoch> = Vec::new();
    let mut header_seen = false;
    for (k, raw) in text.lines().enumerate() {
        let no = k + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        if !header_seen {
            if l != CSV_HEADER {
                return Err(err(no, format!("expected the header {CSV_HEADER:?}")));
            }
            header_seen = true;
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        if f.len() != 19 {
            return Err(err(no, format!("{} columns, expected 19", f.len())));
        }
        let num = |i: usize| -> Result<f64, InputError> {
            f[i].parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| err(no, format!("column {} {:?} is not a number", i + 1, f[i])))
        };
        let mut v = [0.0; 10];
        for (i, x) in v.iter_mut().enumerate() {
            *x = num(i)?;
        }
        let sig = if f[10..].iter().all(|s| s.is_empty()) {
            None
        } else {
            let mut s = [0.0; 9];
            for (i, x) in s.iter_mut().enumerate() {
                *x = num(10 + i)?;
            }
            if s.iter().any(|x| *x < 0.0) {
                return Err(err(no, "negative standard deviation".into()));
            }
            Some(s)
        };
        if v[1].abs() > 90.0 {
            return Err(err(no, format!("latitude {}° outside ±90°", v[1])));
        }
        if let Some(prev) = epochs.last()
            && v[0] <= prev.nav.t
        {
            return Err(err(no, format!("time {} not after {}", v[0], prev.nav.t)));
        }
        let att = Euler::from_degrees(v[7], v[8], v[9]);
        epochs.push(TrackEpoch {
            nav: NavState {
                t: v[0],
                pos: Geodetic::from_degrees(v[1], v[2], v[3]),
                v_n: Vector3::new(v[4], v[5], v[6]),
                q_nb: Euler::new(wrap_pi(att.roll), att.pitch, wrap_pi(att.yaw)).to_quaternion(),
            },
            sigma_pos_ned: sig.map(|s| Vector3::new(s[0], s[1], s[2])),
            sigma_rpy: sig.map(|s| Vector3::new(s[6], s[7], s[8]).map(f64::to_radians)),
        });
    }
    if !header_seen {
        return Err(err(1, "empty file: no CSV header".into()));
    }
    Ok(Track {
        format: TrackFormat::Csv,
        epochs,
        week: None,
        outages: Vec::new(),
    })
}

/// The truth a simulated capture carries (`/truth/nav`, one message per IMU epoch)
/// and its declared outage windows. Only the truth channel is decoded.
pub fn read_capture_truth(path: &Path) -> Result<Track, InputError> {
    let mut reader = crate::capture::open(path)?;
    let mut epochs: Vec<TrackEpoch> = Vec::new();
    let mut week = None;
    let mut outages = Vec::new();
    let mut undecodable = 0u64;
    while let Some(item) = reader.next_item()? {
        match item {
            CaptureItem::Metadata { name, entries } if name == META_SIMULATOR => {
                outages = parse_outage_list(entries.get("outages_sow").map_or("", |s| s));
            }
            CaptureItem::Message(m) if m.channel.topic == TOPIC_TRUTH_NAV => {
                match serde_json::from_slice::<TruthNav>(&m.data) {
                    Ok(t) => {
                        week.get_or_insert(t.week);
                        // Repeated or out-of-order epochs would break the reference.
                        if epochs.last().is_none_or(|p| t.sow > p.nav.t) {
                            epochs.push(TrackEpoch {
                                nav: t.to_state(),
                                sigma_pos_ned: None,
                                sigma_rpy: None,
                            });
                        }
                    }
                    Err(_) => undecodable += 1,
                }
            }
            _ => {}
        }
    }
    if undecodable > 0 {
        tracing::warn!(
            "{}: {undecodable} undecodable {TOPIC_TRUTH_NAV} messages skipped",
            path.display()
        );
    }
    if epochs.is_empty() {
        return Err(InputError::Other {
            path: path.to_path_buf(),
            problem: format!("no {TOPIC_TRUTH_NAV} messages (not a simulated capture?)"),
        });
    }
    Ok(Track {
        format: TrackFormat::CaptureTruth,
        epochs,
        week,
        outages,
    })
}

/// `a-b,c-d` (the capture's `outages_sow` metadata) → windows; malformed items are
/// skipped.
pub fn parse_outage_list(s: &str) -> Vec<(f64, f64)> {
    s.split(',')
        .filter_map(|w| {
            let (a, b) = w.trim().split_once('-')?;
            Some((a.parse().ok()?, b.parse().ok()?))
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::output::{
        CsvWriter, KfGinsNavWriter, SolutionRecord, SolutionSigma, SolutionWriter,
    };

    fn rec(t: f64, sigma: bool) -> SolutionRecord {
        SolutionRecord {
            week: 2300,
            nav: NavState {
                t,
                pos: Geodetic::from_degrees(29.65, -82.33, 20.0),
                v_n: Vector3::new(10.0, 0.5, 0.0),
                q_nb: Euler::from_degrees(1.0, -2.0, 200.0).to_quaternion(),
            },
            sigma: sigma.then(|| SolutionSigma {
                pos_ned_m: Vector3::new(0.5, 0.25, 1.0),
                vel_ned_mps: Vector3::repeat(0.1),
                att_rpy_rad: Vector3::new(0.01, 0.02, 0.1),
            }),
        }
    }

    #[test]
    fn csv_and_kfgins_are_told_apart_by_content() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("a.txt");
        let nav = dir.path().join("b.txt");
        {
            let mut w = CsvWriter::new(std::fs::File::create(&csv).unwrap());
            w.write(&rec(100.0, false)).unwrap();
            w.write(&rec(100.5, true)).unwrap();
            w.finish().unwrap();
            let mut w = KfGinsNavWriter::new(std::fs::File::create(&nav).unwrap());
            w.write(&rec(100.0, false)).unwrap();
            w.finish().unwrap();
        }
        let c = read_track(&csv).unwrap();
        assert_eq!(c.format, TrackFormat::Csv);
        assert_eq!(c.epochs.len(), 2);
        assert!(c.epochs[0].sigma_pos_ned.is_none());
        let s = c.epochs[1].sigma_pos_ned.unwrap();
        assert!((s - Vector3::new(0.5, 0.25, 1.0)).norm() < 1e-12);
        assert!((c.epochs[1].sigma_rpy.unwrap().z - 0.1).abs() < 1e-9);
        let e = Euler::from_quaternion(&c.epochs[1].nav.q_nb);
        assert!((e.yaw.to_degrees() - (200.0 - 360.0)).abs() < 1e-6);
        let k = read_track(&nav).unwrap();
        assert_eq!(k.format, TrackFormat::KfGinsNav);
        assert_eq!(k.week, Some(2300));
        assert!(!k.has_sigma());
        let d = c.epochs[0].nav.pos.ned_from(&k.epochs[0].nav.pos);
        assert!(d.norm() < 1e-3, "{d}");
    }

    #[test]
    fn bad_csv_names_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.csv");
        std::fs::write(&p, format!("{CSV_HEADER}\n1,2,3\n")).unwrap();
        let e = read_track(&p).unwrap_err().to_string();
        assert!(e.contains("bad.csv:2:") && e.contains("3 columns"), "{e}");
    }

    #[test]
    fn outage_list() {
        assert_eq!(
            parse_outage_list("100.000-130.500, 200-260,junk"),
            vec![(100.0, 130.5), (200.0, 260.0)]
        );
        assert!(parse_outage_list("").is_empty());
    }
}
