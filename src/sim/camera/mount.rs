//! Where the camera sits on the vehicle, the local Cartesian scene frame, and the
//! camera pose in it.
//!
//! Frames:
//! * `b` — IMU body: x forward, y right, z down.
//! * `v` — Randeniya's "vision" frame: the camera's attitude expressed with body-like
//!   axes (x along the optical axis, y right, z down); Table 8 is the rotation
//!   between `v` and `b`.
//! * `c` — camera (optical) frame: x right, y down, z along the optical axis.
//! * `l` — local scene frame: the NED frame of a fixed origin, positions are the
//!   ECEF offset from the origin rotated into it (exact, no flat-earth step).

use crate::earth::{self, Geodetic};
use crate::ins::NavState;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Table 8 of Randeniya (2007): optimized roll, pitch, yaw between the vision and
/// inertial frames [rad].
pub const TABLE8_RPY_RAD: (f64, f64, f64) = (-0.03304, 0.01108, -0.08258);

/// Height of the camera's optical centre above the road (7.5 ft, Section 7.3) [m].
pub const CAMERA_HEIGHT_M: f64 = 2.29;

/// Default height of the IMU's navigation centre above the road surface [m]: an IMU
/// on a plate above the van floor. The scene places the road this far below the IMU
/// along the body z axis.
pub const DEFAULT_IMU_HEIGHT_M: f64 = 1.0;

/// Default forward offset of the camera from the IMU (front of the roof) [m].
pub const DEFAULT_CAMERA_FORWARD_M: f64 = 1.8;

/// `C_vc`: camera optical axes → vision (body-like) axes. v_x = c_z (optical axis
/// forward), v_y = c_x (right), v_z = c_y (down).
pub fn c_vc_axes() -> Matrix3<f64> {
    Matrix3::new(
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0, //
        0.0, 1.0, 0.0,
    )
}

/// The rigid camera installation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraMount {
    /// Camera optical centre in the IMU body frame [m].
    pub lever_b: Vector3<f64>,
    /// `C_bc`: camera → body, `p_b = C_bc · p_c` (+ lever).
    pub c_bc: Matrix3<f64>,
}

impl CameraMount {
    /// From the Table 8 angles and a lever arm.
    ///
    /// Direction: the thesis defines `R_vi` by `P_i = R_vi · P_v` (Eq. 6-4), i.e. it
    /// maps vision-frame coordinates into the inertial (body) frame, and builds it
    /// from (α, β, γ) = (roll, pitch, yaw) in the 'zyx' sequence:
    /// `C_bv = R_vi = Rz(yaw)·Ry(pitch)·Rx(roll)` — the camera is yawed 4.7° left,
    /// pitched 0.6° up and rolled 1.9° left relative to the body. Then
    /// `C_bc = C_bv · C_vc` with the fixed axis change [`c_vc_axes`].
    pub fn from_table8(roll: f64, pitch: f64, yaw: f64, lever_b: Vector3<f64>) -> Self {
        let c_bv = *Rotation3::from_euler_angles(roll, pitch, yaw).matrix();
        Self {
            lever_b,
            c_bc: c_bv * c_vc_axes(),
        }
    }

    /// The survey van: Table 8 rotation, camera [`DEFAULT_CAMERA_FORWARD_M`] ahead of
    /// the IMU on the centreline, its optical centre [`CAMERA_HEIGHT_M`] above the road
    /// when the IMU is `imu_height_m` above it (on level road: lever z = −(2.29 − h)).
    pub fn survey_van(imu_height_m: f64) -> Self {
        let (r, p, y) = TABLE8_RPY_RAD;
        Self::from_table8(
            r,
            p,
            y,
            Vector3::new(
                DEFAULT_CAMERA_FORWARD_M,
                0.0,
                -(CAMERA_HEIGHT_M - imu_height_m),
            ),
        )
    }
}

impl Default for CameraMount {
    fn default() -> Self {
        Self::survey_van(DEFAULT_IMU_HEIGHT_M)
    }
}

/// The local Cartesian scene frame `l`: origin's NED axes, exact ECEF offsets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    /// Geodetic origin.
    pub origin: Geodetic,
    /// Origin in ECEF [m].
    pub origin_e: Vector3<f64>,
    /// `C_le`: ECEF → local (= `C_ne(origin)ᵀ`).
    pub c_le: Matrix3<f64>,
}

impl LocalFrame {
    pub fn new(origin: Geodetic) -> Self {
        Self {
            origin,
            origin_e: earth::geodetic_to_ecef(&origin),
            c_le: earth::c_ne(origin.lat, origin.lon).transpose(),
        }
    }

    /// Position of a geodetic point in `l` [m]: `C_le (p_e − p_e,0)`.
    pub fn to_local(&self, p: &Geodetic) -> Vector3<f64> {
        self.c_le * (earth::geodetic_to_ecef(p) - self.origin_e)
    }

    /// Geodetic position of a point given in `l`.
    pub fn to_geodetic(&self, p_l: &Vector3<f64>) -> Geodetic {
        earth::ecef_to_geodetic(&(self.origin_e + self.c_le.transpose() * p_l))
    }

    /// `C_ln` at `p`: that point's NED → local, `C_le · C_ne(p)`.
    pub fn c_ln(&self, p: &Geodetic) -> Matrix3<f64> {
        self.c_le * earth::c_ne(p.lat, p.lon)
    }

    /// `C_lb` of a navigation state: body → local.
    pub fn c_lb(&self, state: &NavState) -> Matrix3<f64> {
        self.c_ln(&state.pos) * *state.q_nb.to_rotation_matrix().matrix()
    }
}

/// Camera pose in the scene frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Optical centre in `l` [m].
    pub p_l: Vector3<f64>,
    /// `C_lc`: camera → local.
    pub c_lc: Matrix3<f64>,
}

impl CameraPose {
    /// A scene point `p_l` in camera coordinates: `C_lcᵀ (p_l − p_l,cam)`.
    pub fn to_camera(&self, p_l: &Vector3<f64>) -> Vector3<f64> {
        self.c_lc.transpose() * (p_l - self.p_l)
    }
}

/// Camera pose for an IMU navigation state: `p_l = p_l,imu + C_lb·lever_b`,
/// `C_lc = C_lb · C_bc`.
pub fn camera_pose(state: &NavState, mount: &CameraMount, frame: &LocalFrame) -> CameraPose {
    let c_lb = frame.c_lb(state);
    CameraPose {
        p_l: frame.to_local(&state.pos) + c_lb * mount.lever_b,
        c_lc: c_lb * mount.c_bc,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::camera::CameraModel;
    use nalgebra::{UnitQuaternion, Vector2};

    #[test]
    fn straight_ahead_projects_near_the_principal_point_shifted_by_table8() {
        let m = CameraMount::default();
        let cam = CameraModel::dvc1310c();
        let p_c = m.c_bc.transpose() * Vector3::new(100.0, 0.0, 0.0);
        // Hand-derived: Rx(−φ)Ry(−θ)Rz(−ψ)[1,0,0] in camera axes.
        let (ideal_x, ideal_y) = (p_c.x / p_c.z, p_c.y / p_c.z);
        assert!((ideal_x - 0.0824).abs() < 5e-4, "{ideal_x}");
        assert!((ideal_y - 0.0138).abs() < 5e-4, "{ideal_y}");
        let px = cam.project(&p_c).unwrap();
        // Yawed left → the forward point is right of the principal point; pitched up →
        // below it. Near the axis the lens changes the offset by only a few per cent.
        let (du, dv) = (px.x - cam.cx, px.y - cam.cy);
        assert!((du / (cam.fx * ideal_x) - 1.0).abs() < 0.05, "{px}");
        assert!((dv / (cam.fy * ideal_y) - 1.0).abs() < 0.15, "{px}");
        assert!(du > 200.0 && dv > 30.0, "{px}");
        // Without the Table 8 rotation it is exactly the principal point.
        let m0 = CameraMount::from_table8(0.0, 0.0, 0.0, Vector3::zeros());
        let px0 = cam.project(&(m0.c_bc.transpose() * Vector3::new(100.0, 0.0, 0.0)));
        assert!((px0.unwrap() - Vector2::new(cam.cx, cam.cy)).norm() < 1e-9);
        // Body down is image down, body right is image right.
        let c_cb = m0.c_bc.transpose();
        assert_eq!(c_cb * Vector3::y(), Vector3::x());
        assert_eq!(c_cb * Vector3::z(), Vector3::y());
    }

    #[test]
    fn camera_is_2_29_m_above_the_road() {
        let m = CameraMount::survey_van(1.0);
        // Road is 1.0 m below the IMU along body z; camera height above it:
        assert!((1.0 - m.lever_b.z - CAMERA_HEIGHT_M).abs() < 1e-12);
    }

    #[test]
    fn local_frame_is_exact_over_20_km() {
        let o = Geodetic::from_degrees(29.65, -82.32, 30.0);
        let f = LocalFrame::new(o);
        let far = Geodetic::from_degrees(29.80, -82.20, 45.0);
        let p_l = f.to_local(&far);
        assert!(p_l.norm() > 19_000.0);
        let back = f.to_geodetic(&p_l);
        let err = (earth::geodetic_to_ecef(&back) - earth::geodetic_to_ecef(&far)).norm();
        assert!(err < 1e-6, "{err}");
        // Camera pose: the lever arm rotates with the attitude, distances are kept.
        let st = NavState {
            t: 0.0,
            pos: far,
            v_n: Vector3::zeros(),
            q_nb: UnitQuaternion::from_euler_angles(0.05, -0.02, 1.0),
        };
        let mount = CameraMount::default();
        let pose = camera_pose(&st, &mount, &f);
        assert!(((pose.p_l - p_l).norm() - mount.lever_b.norm()).abs() < 1e-6);
        let o_err = (pose.c_lc.transpose() * pose.c_lc - Matrix3::identity()).norm();
        assert!(o_err < 1e-12);
        // The IMU position seen from the camera is −lever in camera axes.
        let imu_c = pose.to_camera(&p_l);
        assert!((imu_c + mount.c_bc.transpose() * mount.lever_b).norm() < 1e-6);
    }
}
