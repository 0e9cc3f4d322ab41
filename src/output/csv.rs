//! CSV with standard deviations, one header line:
//!
//! `sow,lat_deg,lon_deg,h_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,sn_m,se_m,sd_m,svn_mps,sve_mps,svd_mps,sroll_deg,spitch_deg,syaw_deg`
//!
//! Decimals: sow 9; lat/lon 10 (≈ 0.01 mm); h, velocities and their σ 4; angles and
//! angle σ 8 (deg). Yaw in [0, 360). Records without σ leave the σ fields empty.
//! The header is written with the first record (or by `finish` for an empty file),
//! unless the writer is [`CsvWriter::headerless`].

use super::fixed::push_fixed;
use super::{LineOut, SolutionRecord, SolutionWriter, rpy_deg};
use std::io::{self, Write};

/// The CSV header line (without newline).
pub const CSV_HEADER: &str = "sow,lat_deg,lon_deg,h_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,\
sn_m,se_m,sd_m,svn_mps,sve_mps,svd_mps,sroll_deg,spitch_deg,syaw_deg";

/// Writes the CSV solution format; see the module docs.
#[derive(Debug)]
pub struct CsvWriter<W: Write> {
    sink: LineOut<W>,
    header_done: bool,
}

impl<W: Write> CsvWriter<W> {
    pub fn new(out: W) -> Self {
        Self {
            sink: LineOut::new(out, 512),
            header_done: false,
        }
    }

    /// A writer that leaves the header to its sink, e.g. a
    /// [`RotatingFile`](super::rotating::RotatingFile) that starts every file with it.
    pub fn headerless(out: W) -> Self {
        Self {
            sink: LineOut::new(out, 512),
            header_done: true,
        }
    }

    fn header(&mut self) {
        if !self.header_done {
            self.sink.line.extend_from_slice(CSV_HEADER.as_bytes());
            self.sink.line.push(b'\n');
            self.header_done = true;
        }
    }
}

impl<W: Write> SolutionWriter for CsvWriter<W> {
    fn write(&mut self, rec: &SolutionRecord) -> io::Result<()> {
        self.sink.check_open()?;
        self.header();
        let n = &rec.nav;
        let [roll, pitch, yaw] = rpy_deg(n);
        let l = &mut self.sink.line;
        let cols: [(f64, usize); 10] = [
            (n.t, 9),
            (n.pos.lat.to_degrees(), 10),
            (n.pos.lon.to_degrees(), 10),
            (n.pos.h, 4),
            (n.v_n.x, 4),
            (n.v_n.y, 4),
            (n.v_n.z, 4),
            (roll, 8),
            (pitch, 8),
            (yaw, 8),
        ];
        for (k, (v, d)) in cols.into_iter().enumerate() {
            if k > 0 {
                l.push(b',');
            }
            push_fixed(l, v, d);
        }
        match &rec.sigma {
            Some(s) => {
                let a = s.att_rpy_rad.map(f64::to_degrees);
                let sig: [(f64, usize); 9] = [
                    (s.pos_ned_m.x, 4),
                    (s.pos_ned_m.y, 4),
                    (s.pos_ned_m.z, 4),
                    (s.vel_ned_mps.x, 4),
                    (s.vel_ned_mps.y, 4),
                    (s.vel_ned_mps.z, 4),
                    (a.x, 8),
                    (a.y, 8),
                    (a.z, 8),
                ];
                for (v, d) in sig {
                    l.push(b',');
                    push_fixed(l, v, d);
                }
            }
            None => l.extend_from_slice(b",,,,,,,,,"),
        }
        l.push(b'\n');
        self.sink.commit()
    }

    fn finish(&mut self) -> io::Result<()> {
        if self.sink.is_finished() {
            return Ok(());
        }
        self.header();
        self.sink.close()
    }
}

impl<W: Write> Drop for CsvWriter<W> {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::SolutionSigma;
    use super::super::tests::record;
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn header_rows_and_sigma() {
        let mut buf = Vec::new();
        {
            let mut w = CsvWriter::new(&mut buf);
            let mut r = record(456_300.0, 30.5, 114.25, 21.5, [0.5, -1.25, -90.0]);
            w.write(&r).unwrap();
            r.sigma = Some(SolutionSigma {
                pos_ned_m: Vector3::new(0.01, 0.02, 0.03),
                vel_ned_mps: Vector3::new(0.001, 0.002, 0.003),
                att_rpy_rad: Vector3::new(
                    0.01f64.to_radians(),
                    0.02f64.to_radians(),
                    0.1f64.to_radians(),
                ),
            });
            w.write(&r).unwrap();
            w.finish().unwrap();
        }
        let s = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], CSV_HEADER);
        assert_eq!(lines[0].split(',').count(), 19);
        assert_eq!(
            lines[1],
            "456300.000000000,30.5000000000,114.2500000000,21.5000,1.2500,-0.5000,0.1250,\
             0.50000000,-1.25000000,270.00000000,,,,,,,,,"
        );
        assert_eq!(lines[1].split(',').count(), 19);
        assert!(
            lines[2].ends_with(
                ",0.0100,0.0200,0.0300,0.0010,0.0020,0.0030,0.01000000,0.02000000,0.10000000"
            ),
            "{}",
            lines[2]
        );
    }

    #[test]
    fn empty_file_has_the_header() {
        let mut buf = Vec::new();
        {
            let mut w = CsvWriter::new(&mut buf);
            w.finish().unwrap();
        }
        assert_eq!(String::from_utf8(buf).unwrap(), format!("{CSV_HEADER}\n"));
    }
}
