//! Aiding inputs from outside the capture: relative poses in the `georef vo` format
//! (`rel.csv`), DMI ticks (`sow,ticks`), and the camera–IMU calibration
//! (`camera_imu.toml`).

use super::text::{LineReader, Sep};
use super::{DatasetError, Problem, check_step};
use crate::filter::measurements::{CameraExtrinsics, RelativePose};
use crate::fusion::DmiReading;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::path::Path;

/// Reads `rel.csv` (header `frame0,frame1,t0,t1,qw,qx,qy,qz,tx,ty,tz,inliers,status`,
/// times in GPS seconds of week). Rows with status `ok` carry the direction; `no
/// translation` rows only the rotation; other statuses (`planar`, `too few inliers`,
/// anything unknown) carry nothing trustworthy and are skipped. Returns the poses and
/// the number of rows skipped. Rows must have `t0 < t1` and increasing `t1`.
pub fn read_rel_poses(path: impl AsRef<Path>) -> Result<(Vec<RelativePose>, usize), DatasetError> {
    let mut rd = LineReader::open(path.as_ref())?;
    let mut out: Vec<RelativePose> = Vec::new();
    let mut skipped = 0;
    let mut prev_t1 = f64::NEG_INFINITY;
    let header: Vec<&str> = crate::app::vo::REL_HEADER.split(',').collect();
    while let Some(line) = rd.next_data()? {
        if line.is_header(Sep::Comma, &header) {
            continue;
        }
        let f = line.fields::<13>(Sep::Comma, &[13])?;
        let [t0, t1, qw, qx, qy, qz, tx, ty, tz] = f.f64s::<9>(2)?;
        if t1 <= t0 {
            return Err(line.err(Problem::Invalid(format!("t1 {t1} is not after t0 {t0}"))));
        }
        if prev_t1.is_finite() {
            check_step(&line, prev_t1, t1)?;
        }
        prev_t1 = t1;
        let q = Quaternion::new(qw, qx, qy, qz);
        let n = q.norm();
        if (n - 1.0).abs() >= 0.01 {
            return Err(line.err(Problem::Invalid(format!("quaternion norm {n} is not 1"))));
        }
        let t = Vector3::new(tx, ty, tz);
        let t_c0 = match f.text(12) {
            "ok" => {
                if (t.norm() - 1.0).abs() >= 0.01 {
                    return Err(line.err(Problem::Invalid(format!(
                        "translation direction norm {} is not 1",
                        t.norm()
                    ))));
                }
                Some(t.normalize())
            }
            "no translation" => None,
            _ => {
                skipped += 1;
                continue;
            }
        };
        out.push(RelativePose {
            t0,
            t1,
            q_c0_c1: UnitQuaternion::new_normalize(q),
            t_c0,
        });
    }
    Ok((out, skipped))
}

/// Reads DMI ticks: `sow,ticks` per line (cumulative, signed; a header line `sow,ticks`
/// is allowed). Times must increase strictly.
pub fn read_dmi_csv(path: impl AsRef<Path>) -> Result<Vec<DmiReading>, DatasetError> {
    let mut rd = LineReader::open(path.as_ref())?;
    let mut out: Vec<DmiReading> = Vec::new();
    while let Some(line) = rd.next_data()? {
        if line.is_header(Sep::Comma, &["sow", "ticks"]) {
            continue;
        }
        let f = line.fields::<2>(Sep::Comma, &[2])?;
        let t = f.f64(0)?;
        let ticks = f.i64(1)?;
        if let Some(prev) = out.last() {
            check_step(&line, prev.t, t)?;
        }
        out.push(DmiReading {
            t,
            ticks,
            fault: false,
        });
    }
    Ok(out)
}

/// `camera_imu.toml`: `R_body_cam` (3×3, row-major) maps camera coordinates (x right,
/// y down, z forward) into IMU body coordinates (x forward, y right, z down);
/// `lever_body_m` is the optical centre in the body frame.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct CameraImuCalibration {
    pub R_body_cam: [[f64; 3]; 3],
    pub lever_body_m: [f64; 3],
}

impl CameraImuCalibration {
    pub fn extrinsics(&self) -> CameraExtrinsics {
        let r = &self.R_body_cam;
        CameraExtrinsics {
            c_bc: Matrix3::new(
                r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            ),
            lever_b: Vector3::from(self.lever_body_m),
            // The file holds the mounting only; the time offset is configured.
            time_offset: 0.0,
        }
    }
}

/// Reads and checks `camera_imu.toml` (the rotation must be orthonormal with
/// determinant +1 to 1e-6).
pub fn read_camera_imu(path: impl AsRef<Path>) -> Result<CameraImuCalibration, DatasetError> {
    let path = path.as_ref();
    let text =
        std::fs::read_to_string(path).map_err(|e| DatasetError::new(path, None, Problem::Io(e)))?;
    let c: CameraImuCalibration = toml::from_str(&text)
        .map_err(|e| DatasetError::new(path, None, Problem::Invalid(e.to_string())))?;
    let m = c.extrinsics();
    let ortho = (m.c_bc.transpose() * m.c_bc - Matrix3::identity()).norm();
    let all_finite = m.c_bc.iter().chain(m.lever_b.iter()).all(|v| v.is_finite());
    if !all_finite || ortho > 1e-6 || (m.c_bc.determinant() - 1.0).abs() > 1e-6 {
        return Err(DatasetError::new(
            path,
            None,
            Problem::Invalid(format!(
                "R_body_cam is not a rotation (|RᵀR − I| = {ortho:.2e}, det = {:.6})",
                m.c_bc.determinant()
            )),
        ));
    }
    Ok(c)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::test_util::temp_file;
    use super::*;

    #[test]
    fn rel_csv_rows_by_status() {
        let f = temp_file(
            b"frame0,frame1,t0,t1,qw,qx,qy,qz,tx,ty,tz,inliers,status\n\
              0,1,100.0,100.3,1,0,0,0,0,0,1,200,ok\n\
              1,2,100.3,100.6,1,0,0,0,0,0,1,200,no translation\n\
              2,3,100.6,100.9,1,0,0,0,0,0,1,3,too few inliers\n\
              3,4,100.9,101.2,0.7071068,0,0.7071068,0,0.6,0,0.8,150,ok\n",
        );
        let (rows, skipped) = read_rel_poses(f.path()).unwrap();
        assert_eq!((rows.len(), skipped), (3, 1));
        assert!(rows[0].t_c0.is_some() && rows[1].t_c0.is_none());
        assert!((rows[2].q_c0_c1.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        let bad = temp_file(b"0,1,100.3,100.0,1,0,0,0,0,0,1,200,ok\n");
        assert_eq!(read_rel_poses(bad.path()).unwrap_err().line, Some(1));
        let bad = temp_file(b"0,1,100,100.3,2,0,0,0,0,0,1,200,ok\n");
        assert!(
            read_rel_poses(bad.path())
                .unwrap_err()
                .to_string()
                .contains("quaternion")
        );
    }

    #[test]
    fn dmi_csv() {
        let f = temp_file(b"sow,ticks\n100.0,0\n100.01,-270\n100.02,-540\n");
        let d = read_dmi_csv(f.path()).unwrap();
        assert_eq!(d.len(), 3);
        assert_eq!(d[2].ticks, -540);
        let bad = temp_file(b"100.0,0\n99.0,5\n");
        assert_eq!(read_dmi_csv(bad.path()).unwrap_err().line, Some(2));
        let bad = temp_file(b"100.0,1.5\n");
        assert!(read_dmi_csv(bad.path()).is_err());
    }

    #[test]
    fn camera_imu_toml() {
        let f = temp_file(
            b"R_body_cam = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]\nlever_body_m = [1.5, 0.2, -1.0]\n",
        );
        let c = read_camera_imu(f.path()).unwrap().extrinsics();
        // Camera z (forward) is body x (forward).
        assert_eq!(c.c_bc * Vector3::z(), Vector3::x());
        let f = temp_file(b"R_body_cam = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]\nlever_body_m = [0, 0, 0]\n");
        assert!(read_camera_imu(f.path()).is_err());
    }
}
