//! A size-rotated solution log: [`RotatingFile`] is a buffered [`Write`] that starts
//! a new file before a write would take the current one past its size limit, so a
//! day of 200 Hz solutions does not become one unbounded file.
//!
//! Rotation happens only between `write` calls that end a line, and the solution
//! writers hand over each record as one `write_all` of complete lines
//! ([`LineOut::commit`](super::LineOut)), so no record is split across files. Old
//! files are shifted like logrotate's: `path` → `path.1` → `path.2` …, keeping
//! `keep` of them. Every file starts with the header, if there is one (CSV), and the
//! CSV writer is then made without its own header ([`CsvWriter::headerless`]).

use super::{CSV_HEADER, CsvWriter, KfGinsNavWriter, OutputFormat, SolutionWriter};
use serde::{Deserialize, Serialize};
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

const BUFFER: usize = 256 * 1024;

/// Settings of the solution log (`[output.solution_log]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolutionLogConfig {
    /// Log file; no log without one.
    pub path: Option<PathBuf>,
    /// `kf-gins` or `csv` (the line formats; the others cannot be cut into files).
    pub format: OutputFormat,
    /// A file is rotated before it would exceed this size [bytes].
    pub max_bytes: u64,
    /// Rotated files kept (`path.1` … `path.keep`); older ones are deleted.
    pub keep: usize,
}

impl Default for SolutionLogConfig {
    fn default() -> Self {
        Self {
            path: None,
            format: OutputFormat::Csv,
            max_bytes: 64 * 1024 * 1024,
            keep: 8,
        }
    }
}

impl SolutionLogConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !matches!(self.format, OutputFormat::KfGins | OutputFormat::Csv) {
            return Err(format!(
                "solution_log format must be kf-gins or csv, got {}",
                self.format
            ));
        }
        // Below a few records per file rotation would dominate.
        if self.max_bytes < 4096 {
            return Err(format!(
                "solution_log max_bytes must be at least 4096, got {}",
                self.max_bytes
            ));
        }
        if self.keep > 1000 {
            return Err(format!(
                "solution_log keep must be at most 1000, got {}",
                self.keep
            ));
        }
        Ok(())
    }

    /// Opens the configured log (`None` without a path).
    pub fn open(&self) -> io::Result<Option<Box<dyn SolutionWriter + Send>>> {
        self.validate().map_err(io::Error::other)?;
        let Some(path) = &self.path else {
            return Ok(None);
        };
        let w: Box<dyn SolutionWriter + Send> = match self.format {
            OutputFormat::Csv => {
                let f = RotatingFile::with_header(path, self.max_bytes, self.keep, CSV_HEADER)?;
                Box::new(CsvWriter::headerless(f))
            }
            _ => Box::new(KfGinsNavWriter::new(RotatingFile::create(
                path,
                self.max_bytes,
                self.keep,
            )?)),
        };
        Ok(Some(w))
    }
}

/// A file that rotates by size; see the module docs.
#[derive(Debug)]
pub struct RotatingFile {
    path: PathBuf,
    max_bytes: u64,
    keep: usize,
    /// Written at the start of every file, newline included.
    header: Vec<u8>,
    /// `None` after a failed rotation: the next write reopens `path`.
    out: Option<BufWriter<File>>,
    /// Bytes in the current file.
    len: u64,
    /// Whether the last byte written ended a line (rotation waits for that).
    at_line_start: bool,
    rotations: u64,
}

impl RotatingFile {
    /// Opens `path` for a new log. An existing non-empty file is rotated away first
    /// (it becomes `path.1`): a restart never overwrites the previous log.
    pub fn create(path: impl AsRef<Path>, max_bytes: u64, keep: usize) -> io::Result<Self> {
        Self::open(path.as_ref(), max_bytes, keep, Vec::new())
    }

    /// [`create`](Self::create) with a header line (without newline) at the start of
    /// every file.
    pub fn with_header(
        path: impl AsRef<Path>,
        max_bytes: u64,
        keep: usize,
        header: &str,
    ) -> io::Result<Self> {
        let mut h = header.as_bytes().to_vec();
        if !h.ends_with(b"\n") {
            h.push(b'\n');
        }
        Self::open(path.as_ref(), max_bytes, keep, h)
    }

    fn open(path: &Path, max_bytes: u64, keep: usize, header: Vec<u8>) -> io::Result<Self> {
        let mut f = Self {
            path: path.to_path_buf(),
            max_bytes,
            keep,
            header,
            out: None,
            len: 0,
            at_line_start: true,
            rotations: 0,
        };
        if fs::metadata(path).is_ok_and(|m| m.len() > 0) {
            f.shift()?;
        }
        f.ensure_open()?;
        Ok(f)
    }

    /// The live file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rotations done since opening.
    pub fn rotations(&self) -> u64 {
        self.rotations
    }

    /// `path.k`.
    pub fn rotated_path(&self, k: usize) -> PathBuf {
        rotated_path(&self.path, k)
    }

    /// Opens the live file for appending (creating it with the header).
    fn ensure_open(&mut self) -> io::Result<&mut BufWriter<File>> {
        if self.out.is_none() {
            let file = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.path)?;
            self.len = file.metadata()?.len();
            let mut out = BufWriter::with_capacity(BUFFER, file);
            if self.len == 0 && !self.header.is_empty() {
                out.write_all(&self.header)?;
                self.len = self.header.len() as u64;
            }
            self.at_line_start = true;
            self.out = Some(out);
        }
        self.out
            .as_mut()
            .ok_or_else(|| io::Error::other("rotating file not open"))
    }

    /// Moves `path.{k}` to `path.{k+1}` (deleting `path.{keep}`) and `path` to
    /// `path.1`; with `keep == 0` the old file is deleted.
    fn shift(&mut self) -> io::Result<()> {
        if let Some(mut out) = self.out.take() {
            out.flush()?;
        }
        let ignore_missing = |r: io::Result<()>| match r {
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
            r => r,
        };
        if self.keep == 0 {
            return ignore_missing(fs::remove_file(&self.path));
        }
        ignore_missing(fs::remove_file(self.rotated_path(self.keep)))?;
        for k in (1..self.keep).rev() {
            ignore_missing(fs::rename(self.rotated_path(k), self.rotated_path(k + 1)))?;
        }
        ignore_missing(fs::rename(&self.path, self.rotated_path(1)))
    }

    fn rotate(&mut self) -> io::Result<()> {
        self.shift()?;
        self.rotations += 1;
        self.ensure_open().map(|_| ())
    }
}

/// `path.k`, the k-th newest rotated file of `path`.
pub fn rotated_path(path: &Path, k: usize) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(format!(".{k}"));
    PathBuf::from(s)
}

impl Write for RotatingFile {
    /// Takes all of `buf` (one record from the solution writers). Rotates first when
    /// the current file holds a record, ends a line, and would grow past the limit;
    /// a record larger than the limit gets a file of its own.
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Ok(0);
        }
        self.ensure_open()?;
        let has_record = self.len > self.header.len() as u64;
        if has_record && self.at_line_start && self.len + buf.len() as u64 > self.max_bytes {
            self.rotate()?;
        }
        let out = self.ensure_open()?;
        out.write_all(buf)?;
        self.len += buf.len() as u64;
        self.at_line_start = buf.ends_with(b"\n");
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        match &mut self.out {
            Some(out) => out.flush(),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::tests::record;
    use super::*;

    /// Content of the live file and up to `keep` rotated ones, oldest first.
    fn kept_text(path: &Path, keep: usize) -> Vec<String> {
        let mut v: Vec<String> = std::iter::once(path.to_path_buf())
            .chain((1..=keep).map(|k| rotated_path(path, k)))
            .filter(|p| p.exists())
            .map(|p| fs::read_to_string(p).unwrap())
            .collect();
        v.reverse();
        v
    }

    fn all_text(f: &RotatingFile) -> Vec<String> {
        kept_text(f.path(), f.keep)
    }

    #[test]
    fn rotates_at_line_boundaries_and_keeps_everything() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sol.txt");
        // Lines of varying length; 30 lines of ≤ 20 bytes with a 100-byte limit
        // rotate several times; keep enough files that nothing is deleted.
        let lines: Vec<String> = (0..30)
            .map(|k| format!("line {k} {}\n", "x".repeat(k % 7)))
            .collect();
        let mut f = RotatingFile::create(&path, 100, 50).unwrap();
        for l in &lines {
            f.write_all(l.as_bytes()).unwrap();
        }
        f.flush().unwrap();
        assert!(f.rotations() >= 3, "{}", f.rotations());
        let texts = all_text(&f);
        assert_eq!(texts.len() as u64, f.rotations() + 1);
        for t in &texts {
            assert!(t.len() <= 100, "{} bytes", t.len());
            assert!(t.ends_with('\n'));
        }
        assert_eq!(texts.concat(), lines.concat(), "nothing lost or reordered");
        // Each file is filled as far as the next line allows.
        for (t, next) in texts.iter().zip(texts.iter().skip(1)) {
            let first_next = next.lines().next().unwrap().len() + 1;
            assert!(t.len() + first_next > 100);
        }
    }

    #[test]
    fn keeps_only_keep_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sol.txt");
        let mut f = RotatingFile::create(&path, 10, 3).unwrap();
        for k in 0..20 {
            // Every 8-byte line fills a file: each write after the first rotates.
            f.write_all(format!("rec {k:03}\n").as_bytes()).unwrap();
        }
        f.flush().unwrap();
        assert_eq!(f.rotations(), 19);
        assert!(!f.rotated_path(4).exists());
        assert_eq!(
            all_text(&f),
            ["rec 016\n", "rec 017\n", "rec 018\n", "rec 019\n"],
            "the newest four: live file and three rotated"
        );
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 4);
    }

    #[test]
    fn oversized_record_gets_its_own_file_and_partial_lines_stay_together() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sol.txt");
        let mut f = RotatingFile::create(&path, 10, 10).unwrap();
        f.write_all(b"a\n").unwrap();
        f.write_all(b"this record is longer than the limit\n")
            .unwrap();
        // A line written in pieces is never cut, even past the limit.
        f.write_all(b"part one ").unwrap();
        f.write_all(b"part two\n").unwrap();
        f.write_all(b"b\n").unwrap();
        f.flush().unwrap();
        assert_eq!(
            all_text(&f),
            [
                "a\n",
                "this record is longer than the limit\n",
                "part one part two\n",
                "b\n"
            ]
        );
    }

    #[test]
    fn csv_header_in_every_file_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sol.csv");
        let cfg = SolutionLogConfig {
            path: Some(path.clone()),
            format: OutputFormat::Csv,
            max_bytes: 4096,
            keep: 20,
        };
        let mut w = cfg.open().unwrap().unwrap();
        let n = 100;
        for k in 0..n {
            w.write(&record(
                456_300.0 + k as f64 * 0.005,
                30.5,
                114.25,
                21.5,
                [0.5, -1.0, 10.0],
            ))
            .unwrap();
        }
        w.finish().unwrap();
        let texts = kept_text(&path, 20);
        assert!(texts.len() >= 3, "{} files", texts.len());
        let mut rows = 0;
        for t in &texts {
            let lines: Vec<&str> = t.lines().collect();
            assert_eq!(lines[0], CSV_HEADER);
            assert_eq!(lines.iter().filter(|l| **l == CSV_HEADER).count(), 1);
            assert!(t.len() <= 4096);
            for l in &lines[1..] {
                assert_eq!(l.split(',').count(), 19, "{l}");
            }
            rows += lines.len() - 1;
        }
        assert_eq!(rows, n);
        // The rows are in order across files.
        let sows: Vec<f64> = texts
            .iter()
            .flat_map(|t| {
                t.lines()
                    .skip(1)
                    .map(|l| l.split(',').next().unwrap().parse::<f64>().unwrap())
                    .collect::<Vec<_>>()
            })
            .collect();
        assert!(sows.windows(2).all(|w| w[1] > w[0]));
    }

    #[test]
    fn restart_keeps_the_previous_log_and_empty_csv_has_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sol.nav");
        {
            let mut f = RotatingFile::create(&path, 1000, 2).unwrap();
            f.write_all(b"first run\n").unwrap();
        }
        {
            let mut f = RotatingFile::create(&path, 1000, 2).unwrap();
            f.write_all(b"second run\n").unwrap();
        }
        assert_eq!(fs::read_to_string(&path).unwrap(), "second run\n");
        assert_eq!(
            fs::read_to_string(rotated_path(&path, 1)).unwrap(),
            "first run\n"
        );

        let csv = dir.path().join("empty.csv");
        let cfg = SolutionLogConfig {
            path: Some(csv.clone()),
            ..Default::default()
        };
        cfg.open().unwrap().unwrap().finish().unwrap();
        assert_eq!(fs::read_to_string(&csv).unwrap(), format!("{CSV_HEADER}\n"));
    }

    #[test]
    fn config_defaults_and_validation() {
        let c: SolutionLogConfig = toml::from_str("").unwrap();
        assert_eq!(c, SolutionLogConfig::default());
        assert_eq!(
            (c.max_bytes, c.keep, c.format),
            (64 << 20, 8, OutputFormat::Csv)
        );
        assert!(c.open().unwrap().is_none());
        let c: SolutionLogConfig =
            toml::from_str("path = \"/tmp/x.nav\"\nformat = \"kf-gins\"\nmax_bytes = 1048576")
                .unwrap();
        assert_eq!(c.format, OutputFormat::KfGins);
        c.validate().unwrap();
        assert!(toml::from_str::<SolutionLogConfig>("format = \"kml\"").is_err());
        assert!(toml::from_str::<SolutionLogConfig>("size = 1").is_err());
        for bad in [
            SolutionLogConfig {
                format: OutputFormat::Geojson,
                ..Default::default()
            },
            SolutionLogConfig {
                max_bytes: 100,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err());
        }
    }

    #[test]
    fn unwritable_path_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missing-dir").join("sol.csv");
        assert!(RotatingFile::create(&path, 4096, 2).is_err());
    }
}
