//! TUM trajectory text, `t x y z qx qy qz qw`, for evo and similar tools.
//!
//! * **Frame**: a fixed local ENU Cartesian frame tangent to the ellipsoid at the
//!   first record's position, or at an origin given up front (`TumWriter::with_origin`)
//!   (x east, y north, z up). Positions are the exact ECEF
//!   difference to the origin rotated into that frame (no small-area
//!   approximation). The origin is printed in the first line, a `#` comment:
//!   `# origin lat_deg=… lon_deg=… h_m=… (WGS-84) …`, then a `# t x y z qx qy qz qw`
//!   column line.
//! * **Attitude**: `q = q_enu_b`, the Hamilton quaternion rotating *our* body axes
//!   (x forward, y right, z down: FRD) into that ENU frame, `v_enu = q · v_b`,
//!   including the small rotation between the local NED at the record and at the
//!   origin (`C_enu_b = C_enu_e · C_en(record) · C_nb`). A level vehicle heading
//!   north therefore has `q = (x, y, z, w) = (0.7071, 0.7071, 0, 0)`, not identity;
//!   for a FLU body (ROS convention) post-multiply by a 180° roll.
//! * The quaternion sign is chosen continuous from record to record (the first has
//!   `w ≥ 0`), so interpolating tools do not see spurious flips.
//! * Decimals: t 9, positions 4 (0.1 mm), quaternion components 9.

use super::fixed::push_fixed;
use super::{LineOut, SolutionRecord, SolutionWriter};
use crate::earth::{Geodetic, c_ne, geodetic_to_ecef};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::io::{self, Write};

#[derive(Debug, Clone, Copy)]
struct Origin {
    ecef: Vector3<f64>,
    /// C_enu,e: ECEF → ENU at the origin.
    c_enu_e: Matrix3<f64>,
}

/// C_enu,ned: NED → ENU (swap the horizontal axes, flip the vertical).
fn c_enu_ned() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

impl Origin {
    fn at(p: &Geodetic) -> Self {
        Self {
            ecef: geodetic_to_ecef(p),
            c_enu_e: c_enu_ned() * c_ne(p.lat, p.lon).transpose(),
        }
    }
}

/// Writes a TUM trajectory in a local ENU frame; see the module docs.
#[derive(Debug)]
pub struct TumWriter<W: Write> {
    sink: LineOut<W>,
    origin: Option<Origin>,
    /// The frame's origin when given up front (else the first record's position).
    origin_pos: Option<Geodetic>,
    prev_q: Option<UnitQuaternion<f64>>,
}

impl<W: Write> TumWriter<W> {
    pub fn new(out: W) -> Self {
        Self {
            sink: LineOut::new(out, 256),
            origin: None,
            origin_pos: None,
            prev_q: None,
        }
    }

    /// A writer whose frame is tangent at `origin` instead of the first record, so
    /// several trajectories share one frame (the origin comment line is still written
    /// with the first record).
    pub fn with_origin(out: W, origin: &Geodetic) -> Self {
        let mut w = Self::new(out);
        w.origin_pos = Some(*origin);
        w
    }
}

fn push_sep_fixed(line: &mut Vec<u8>, x: f64, decimals: usize) {
    line.push(b' ');
    push_fixed(line, x, decimals);
}

impl<W: Write> SolutionWriter for TumWriter<W> {
    fn write(&mut self, rec: &SolutionRecord) -> io::Result<()> {
        self.sink.check_open()?;
        let nav = &rec.nav;
        let origin = match self.origin {
            Some(o) => o,
            None => {
                let at = self.origin_pos.unwrap_or(nav.pos);
                let o = Origin::at(&at);
                let l = &mut self.sink.line;
                l.extend_from_slice(b"# origin lat_deg=");
                push_fixed(l, at.lat.to_degrees(), 10);
                l.extend_from_slice(b" lon_deg=");
                push_fixed(l, at.lon.to_degrees(), 10);
                l.extend_from_slice(b" h_m=");
                push_fixed(l, at.h, 4);
                l.extend_from_slice(
                    b" (WGS-84); frame: local ENU tangent at the origin (x east, y north, z up) [m]; \
                      q = q_enu_b (Hamilton), body FRD (x forward, y right, z down) -> ENU\n\
                      # t x y z qx qy qz qw\n",
                );
                self.origin = Some(o);
                o
            }
        };
        let p = origin.c_enu_e * (geodetic_to_ecef(&nav.pos) - origin.ecef);
        let c = origin.c_enu_e
            * c_ne(nav.pos.lat, nav.pos.lon)
            * nav.q_nb.to_rotation_matrix().matrix();
        let q = UnitQuaternion::new_normalize(
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c)).into_inner(),
        );
        let flip = match self.prev_q {
            Some(prev) => prev.coords.dot(&q.coords) < 0.0,
            None => q.w < 0.0,
        };
        let q = if flip {
            UnitQuaternion::new_unchecked(-q.into_inner())
        } else {
            q
        };
        self.prev_q = Some(q);

        let l = &mut self.sink.line;
        push_fixed(l, nav.t, 9);
        for v in [p.x, p.y, p.z] {
            push_sep_fixed(l, v, 4);
        }
        for v in [q.i, q.j, q.k, q.w] {
            push_sep_fixed(l, v, 9);
        }
        l.push(b'\n');
        self.sink.commit()
    }

    fn finish(&mut self) -> io::Result<()> {
        self.sink.close()
    }
}

impl<W: Write> Drop for TumWriter<W> {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::tests::record;
    use super::*;
    use crate::datasets::read_tum;
    use crate::earth::Geodetic;

    #[test]
    fn origin_positions_and_attitude() {
        let f = tempfile::NamedTempFile::new().unwrap();
        let o = Geodetic::from_degrees(48.9825, 8.3904, 114.0);
        let east_1km = Geodetic {
            lon: o.lon + 1000.0 / (6_378_137.0 * o.lat.cos()),
            ..o
        };
        {
            let mut w = TumWriter::new(f.reopen().unwrap());
            // Level, heading north at the origin.
            w.write(&record(10.0, 48.9825, 8.3904, 114.0, [0.0, 0.0, 0.0]))
                .unwrap();
            // Heading east, ~1 km east of the origin.
            let mut r = record(11.0, 0.0, 0.0, 0.0, [0.0, 0.0, 90.0]);
            r.nav.pos = east_1km;
            w.write(&r).unwrap();
            w.finish().unwrap();
        }
        let text = std::fs::read_to_string(f.path()).unwrap();
        let first = text.lines().next().unwrap();
        assert!(
            first.starts_with("# origin lat_deg=48.9825000000 lon_deg=8.3904000000 h_m=114.0000"),
            "{first}"
        );
        let poses = read_tum(f.path()).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].0, 10.0);
        assert!(poses[0].1.translation.vector.norm() < 1e-4);
        // Body forward → north = ENU y; body down → ENU −z.
        let r0 = poses[0].1.rotation;
        assert!((r0 * Vector3::x() - Vector3::y()).norm() < 1e-8);
        assert!((r0 * Vector3::z() + Vector3::z()).norm() < 1e-8);
        // 1 km east along the parallel: x ≈ 1000 m, z < 0 by the Earth's curvature.
        let p1 = poses[1].1.translation.vector;
        let n = crate::earth::Radii::at(o.lat).prime_vertical;
        assert!(
            (p1.x - 1000.0 * (n + 114.0) / 6_378_137.0).abs() < 0.01,
            "{p1}"
        );
        assert!(p1.z < -0.05 && p1.z > -0.1, "curvature drop {p1}");
        // Heading east at the second point: forward is the local east, which in the
        // origin's ENU is east tilted down by the meridian convergence (~1e-4 rad).
        let fwd = poses[1].1.rotation * Vector3::x();
        assert!((fwd - Vector3::x()).norm() < 3e-4, "{fwd}");
        assert!(fwd.z < 0.0);
    }

    #[test]
    fn quaternion_sign_is_continuous() {
        let mut buf = Vec::new();
        {
            let mut w = TumWriter::new(&mut buf);
            for (k, yaw) in [170.0, 179.0, -179.0, -170.0, -100.0].iter().enumerate() {
                w.write(&record(k as f64, 30.0, 114.0, 0.0, [0.0, 0.0, *yaw]))
                    .unwrap();
            }
        }
        let text = String::from_utf8(buf).unwrap();
        let qs: Vec<Vec<f64>> = text
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split(' ').skip(4).map(|x| x.parse().unwrap()).collect())
            .collect();
        assert_eq!(qs.len(), 5);
        for w in qs.windows(2) {
            let dot: f64 = w[0].iter().zip(&w[1]).map(|(a, b)| a * b).sum();
            assert!(dot > 0.0, "{text}");
        }
    }
}
