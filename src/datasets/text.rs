//! Line-oriented text reading shared by all readers: streaming, comment skipping,
//! tokenising and number parsing, every failure turned into a [`DatasetError`]
//! that carries the file path and the 1-based physical line number.

use super::{DatasetError, Problem};
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

/// Longest accepted line in bytes. Real lines are < 300 bytes; the cap keeps memory
/// bounded when a binary or otherwise wrong file is passed.
pub(crate) const MAX_LINE_BYTES: usize = 64 * 1024;

/// How a line splits into fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sep {
    /// Runs of ASCII whitespace.
    Whitespace,
    /// Runs of whitespace and/or commas (empty fields skipped), as KF-GINS reads.
    WhitespaceOrComma,
    /// Exactly one comma between fields; fields are trimmed; an empty field is kept
    /// (and fails to parse).
    Comma,
}

/// Streams a text file line by line with one reused buffer.
pub(crate) struct LineReader<R> {
    reader: R,
    path: PathBuf,
    buf: Vec<u8>,
    line_no: usize,
}

/// One data line (not blank, not a comment).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Line<'a> {
    /// 1-based physical line number.
    pub no: usize,
    /// The line without surrounding whitespace and line terminator.
    pub text: &'a str,
    pub path: &'a Path,
}

impl LineReader<BufReader<File>> {
    pub(crate) fn open(path: &Path) -> Result<Self, DatasetError> {
        let file = File::open(path).map_err(|e| DatasetError::new(path, None, Problem::Io(e)))?;
        Ok(Self::new(BufReader::with_capacity(64 * 1024, file), path))
    }
}

impl<R: BufRead> LineReader<R> {
    pub(crate) fn new(reader: R, path: &Path) -> Self {
        Self {
            reader,
            path: path.to_path_buf(),
            buf: Vec::with_capacity(256),
            line_no: 0,
        }
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// The number of the last line read (0 before the first).
    pub(crate) fn line_no(&self) -> usize {
        self.line_no
    }

    /// The next line that is neither blank nor a comment (`#` or `%` first), or
    /// `None` at the end of the file. A missing final newline is fine.
    pub(crate) fn next_data(&mut self) -> Result<Option<Line<'_>>, DatasetError> {
        let (start, end) = loop {
            self.buf.clear();
            self.line_no += 1;
            let n = (&mut self.reader)
                .take(MAX_LINE_BYTES as u64 + 2)
                .read_until(b'\n', &mut self.buf)
                .map_err(|e| DatasetError::new(&self.path, Some(self.line_no), Problem::Io(e)))?;
            if n == 0 {
                self.line_no -= 1;
                return Ok(None);
            }
            let mut content = &self.buf[..];
            if let Some(rest) = content.strip_suffix(b"\n") {
                content = rest;
            }
            if let Some(rest) = content.strip_suffix(b"\r") {
                content = rest;
            }
            if content.len() > MAX_LINE_BYTES {
                return Err(DatasetError::new(
                    &self.path,
                    Some(self.line_no),
                    Problem::LineTooLong {
                        max: MAX_LINE_BYTES,
                    },
                ));
            }
            let text = std::str::from_utf8(content)
                .map_err(|_| DatasetError::new(&self.path, Some(self.line_no), Problem::NotUtf8))?;
            let trimmed = text.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') || trimmed.starts_with('%') {
                continue;
            }
            // Offsets of the trimmed text inside the buffer.
            let start = trimmed.as_ptr() as usize - self.buf.as_ptr() as usize;
            break (start, start + trimmed.len());
        };
        let text = std::str::from_utf8(&self.buf[start..end])
            .map_err(|_| DatasetError::new(&self.path, Some(self.line_no), Problem::NotUtf8))?;
        Ok(Some(Line {
            no: self.line_no,
            text,
            path: &self.path,
        }))
    }
}

/// Iterator over the fields of a line.
pub(crate) struct Tokens<'a> {
    rest: Option<&'a str>,
    sep: Sep,
}

impl<'a> Tokens<'a> {
    pub(crate) fn new(text: &'a str, sep: Sep) -> Self {
        Self {
            rest: Some(text),
            sep,
        }
    }
}

impl<'a> Iterator for Tokens<'a> {
    type Item = &'a str;

    fn next(&mut self) -> Option<&'a str> {
        let rest = self.rest?;
        match self.sep {
            Sep::Whitespace | Sep::WhitespaceOrComma => {
                let is_sep = |c: char| {
                    c.is_ascii_whitespace() || (self.sep == Sep::WhitespaceOrComma && c == ',')
                };
                let s = rest.trim_start_matches(is_sep);
                if s.is_empty() {
                    self.rest = None;
                    return None;
                }
                let end = s.find(is_sep).unwrap_or(s.len());
                self.rest = Some(&s[end..]);
                Some(&s[..end])
            }
            Sep::Comma => match rest.find(',') {
                Some(i) => {
                    self.rest = Some(&rest[i + 1..]);
                    Some(rest[..i].trim())
                }
                None => {
                    self.rest = None;
                    Some(rest.trim())
                }
            },
        }
    }
}

impl<'a> Line<'a> {
    pub(crate) fn err(&self, problem: Problem) -> DatasetError {
        DatasetError::new(self.path, Some(self.no), problem)
    }

    /// Splits the line; fails unless the number of fields is one of `allowed`.
    /// At most `MAX` fields are kept (more are counted for the error message).
    pub(crate) fn fields<const MAX: usize>(
        &self,
        sep: Sep,
        allowed: &'static [usize],
    ) -> Result<Fields<'a, MAX>, DatasetError> {
        let mut toks = [""; MAX];
        let mut n = 0usize;
        for tok in Tokens::new(self.text, sep) {
            if n < MAX {
                toks[n] = tok;
            }
            n += 1;
        }
        if !allowed.contains(&n) || n > MAX {
            return Err(self.err(Problem::ColumnCount {
                expected: allowed,
                found: n,
            }));
        }
        Ok(Fields {
            line: *self,
            toks,
            n,
        })
    }

    /// The line's fields, compared case-insensitively with `expected` (a header).
    pub(crate) fn is_header(&self, sep: Sep, expected: &[&str]) -> bool {
        let mut it = Tokens::new(self.text, sep);
        expected
            .iter()
            .all(|e| it.next().is_some_and(|t| t.eq_ignore_ascii_case(e)))
            && it.next().is_none()
    }
}

/// The fields of one line, parsed on demand.
#[derive(Debug)]
pub(crate) struct Fields<'a, const MAX: usize> {
    line: Line<'a>,
    toks: [&'a str; MAX],
    n: usize,
}

/// Shortens field text quoted in error messages.
fn excerpt(s: &str) -> String {
    const KEEP: usize = 40;
    if s.len() <= KEEP {
        return s.to_string();
    }
    let mut end = KEEP;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}

impl<const MAX: usize> Fields<'_, MAX> {
    pub(crate) fn len(&self) -> usize {
        self.n
    }

    /// Field `i` (0-based) as a finite `f64`.
    pub(crate) fn f64(&self, i: usize) -> Result<f64, DatasetError> {
        let tok = self.toks.get(i).copied().unwrap_or("");
        match tok.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.line.err(Problem::NotFinite {
                column: i + 1,
                text: excerpt(tok),
            })),
            Err(_) => Err(self.line.err(Problem::BadNumber {
                column: i + 1,
                text: excerpt(tok),
            })),
        }
    }

    /// `N` consecutive fields starting at `start` as finite `f64`s.
    pub(crate) fn f64s<const N: usize>(&self, start: usize) -> Result<[f64; N], DatasetError> {
        let mut v = [0.0; N];
        for (k, slot) in v.iter_mut().enumerate() {
            *slot = self.f64(start + k)?;
        }
        Ok(v)
    }

    /// Field `i` as text.
    pub(crate) fn text(&self, i: usize) -> &str {
        self.toks.get(i).copied().unwrap_or("")
    }

    /// Field `i` as a signed integer (e.g. cumulative encoder ticks).
    pub(crate) fn i64(&self, i: usize) -> Result<i64, DatasetError> {
        let tok = self.text(i);
        tok.parse::<i64>().map_err(|_| {
            self.line.err(Problem::BadNumber {
                column: i + 1,
                text: excerpt(tok),
            })
        })
    }

    /// Field `i` as an unsigned integer (e.g. nanosecond timestamps).
    pub(crate) fn u64(&self, i: usize) -> Result<u64, DatasetError> {
        let tok = self.toks.get(i).copied().unwrap_or("");
        tok.parse::<u64>().map_err(|_| {
            self.line.err(Problem::BadNumber {
                column: i + 1,
                text: excerpt(tok),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toks(s: &str, sep: Sep) -> Vec<&str> {
        Tokens::new(s, sep).collect()
    }

    #[test]
    fn tokenising() {
        assert_eq!(toks("1  2\t3", Sep::Whitespace), ["1", "2", "3"]);
        assert_eq!(
            toks("1, 2,,3 ,4", Sep::WhitespaceOrComma),
            ["1", "2", "3", "4"]
        );
        assert_eq!(toks("1, 2,,3 ", Sep::Comma), ["1", "2", "", "3"]);
        assert_eq!(toks("1,", Sep::Comma), ["1", ""]);
        assert!(toks("   ", Sep::Whitespace).is_empty());
    }

    #[test]
    fn reader_skips_comments_and_counts_lines() {
        let data = b"# header\n\n% matlab comment\r\n 1 2 \r\n3 4";
        let mut r = LineReader::new(&data[..], Path::new("mem"));
        let l = r
            .next_data()
            .ok()
            .flatten()
            .map(|l| (l.no, l.text.to_string()));
        assert_eq!(l, Some((4, "1 2".to_string())));
        let l = r
            .next_data()
            .ok()
            .flatten()
            .map(|l| (l.no, l.text.to_string()));
        assert_eq!(l, Some((5, "3 4".to_string())));
        assert!(matches!(r.next_data(), Ok(None)));
    }

    #[test]
    fn reader_rejects_binary_and_huge_lines() {
        let data = [b'1', 0xff, 0xfe, b'\n'];
        let mut r = LineReader::new(&data[..], Path::new("bin"));
        let e = r
            .next_data()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("bin:1") && e.contains("UTF-8"), "{e}");
        let big = vec![b'1'; MAX_LINE_BYTES + 10];
        let mut r = LineReader::new(&big[..], Path::new("big"));
        assert!(matches!(
            r.next_data(),
            Err(DatasetError { line: Some(1), .. })
        ));
        // Exactly the limit plus CRLF is accepted.
        let mut ok = vec![b'1'; MAX_LINE_BYTES];
        ok.extend_from_slice(b"\r\n2\n");
        let mut r = LineReader::new(&ok[..], Path::new("ok"));
        assert!(matches!(r.next_data(), Ok(Some(_))));
        assert!(matches!(r.next_data(), Ok(Some(Line { no: 2, .. }))));
    }
}
