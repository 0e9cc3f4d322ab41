//! The installation: where the IMU, the GNSS antenna and the DMI wheel sit on the
//! vehicle, and how the IMU's axes are turned against the vehicle's (a scenario's or
//! a route file's optional `[installation]` section).
//!
//! Frames:
//! * `v`, vehicle: origin at the *reference point* R, the rear-axle centre on the road
//!   surface; x forward along the wheels' rolling direction, y right, z down. The
//!   route's path is R's path and its attitude the route's ([`Profile`]: heading,
//!   grade, bank or road roll), so R's velocity is purely along v_x — the point where
//!   the non-holonomic constraint holds exactly — and the road surface passes through
//!   R (the road-bound sensors hang the road there: tape marks, camera scene, lasers).
//! * `b`, IMU body: the IMU's own axes at its centre, which sits at `imu_v_m` from R.
//!   `C_vb` (b → v, `v_v = C_vb · v_b`) = Rz(yaw)·Ry(pitch)·Rx(roll) of
//!   `imu_to_vehicle_rpy_deg`: an IMU pitched 3° nose-up against the car has
//!   pitch +3°. The same convention as the navigation config's
//!   `installation.imu_to_vehicle_rpy_deg`.
//!
//! Every other point is given from R in vehicle axes; its lever arm from the IMU in IMU
//! axes, what the estimator's config holds, is `C_bv (p_v − imu_v)`.
//!
//! Without an `[installation]` section the IMU *is* the reference point, square to the
//! vehicle, `camera.scene.imu_height_m` above the road: the geometry before this model
//! existed, reproduced bit for bit.
//!
//! [`Profile`]: super::Profile

use crate::attitude::Euler;
use crate::config::LeverArmFrame;
use crate::earth;
use crate::ins::NavState;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// The `[installation]` section. Positions are from the reference point R (rear-axle
/// centre on the road) in vehicle axes (x forward, y right, z down) [m].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InstallationSpec {
    /// `C_vb` as the IMU's roll, pitch, yaw in vehicle axes [deg] (the truth).
    pub imu_to_vehicle_rpy_deg: [f64; 3],
    /// IMU centre [m]: ahead of and above the rear axle.
    pub imu_v_m: [f64; 3],
    /// GNSS antenna phase centre [m] (on the roof).
    pub antenna_v_m: [f64; 3],
    /// Contact point of the wheel the DMI is on [m] (left rear: y < 0, z = 0).
    pub dmi_wheel_v_m: [f64; 3],
    /// 1σ per axis of the crew's tape measure on each lever arm it writes into the
    /// navigation config (antenna, NHC point, DMI wheel) [m]; 0: the true values.
    pub tape_sigma_m: f64,
    /// Axes in which the crew writes those lever arms (`lever_arm_frame` of the
    /// config): `imu` (the default: the true IMU-axis vectors) or `vehicle` (measured
    /// along the car, which the estimator turns with its configured mounting).
    pub crew_lever_arm_frame: LeverArmFrame,
    /// The mounting angles the crew measured and writes into the config [deg];
    /// `None` (the default): not measured, the config keeps 0 for the estimator to find.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crew_imu_to_vehicle_rpy_deg: Option<[f64; 3]>,
}

impl Default for InstallationSpec {
    /// A survey van: IMU on a plate 1.3 m ahead of the rear axle, 1.0 m above the road
    /// (the height the camera and tape geometry assume); antenna on the roof 2.5 m up;
    /// the DMI on the left rear wheel (1.7 m track). Square mount, true lever arms.
    fn default() -> Self {
        Self {
            imu_to_vehicle_rpy_deg: [0.0; 3],
            imu_v_m: [1.3, 0.0, -1.0],
            antenna_v_m: [1.0, 0.0, -2.5],
            dmi_wheel_v_m: [0.0, -0.85, 0.0],
            tape_sigma_m: 0.0,
            crew_lever_arm_frame: LeverArmFrame::Imu,
            crew_imu_to_vehicle_rpy_deg: None,
        }
    }
}

/// The rigid mounting of the IMU on the vehicle, in SI, as the trajectory generator
/// uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// `C_vb`: IMU body → vehicle.
    pub c_vb: Matrix3<f64>,
    /// `q_vb`, the same rotation.
    pub q_vb: UnitQuaternion<f64>,
    /// IMU centre from the reference point, vehicle axes [m].
    pub imu_v: Vector3<f64>,
}

impl Mount {
    /// `C_bv`: vehicle → IMU body.
    pub fn c_bv(&self) -> Matrix3<f64> {
        self.c_vb.transpose()
    }

    /// Lever arm from the IMU to the vehicle point `p_v` (from R, vehicle axes), in
    /// IMU axes [m]: `C_bv (p_v − imu_v)`.
    pub fn lever_b(&self, p_v: &Vector3<f64>) -> Vector3<f64> {
        self.c_bv() * (p_v - self.imu_v)
    }

    /// The IMU's truth from the reference point's: `vehicle` holds R's position, its
    /// velocity and `q_nb` = `q_nv` (vehicle → NED); `omega_ev_v` is the vehicle's
    /// angular rate relative to the Earth in vehicle axes (ω_nv^v + C_vn ω_en^n).
    ///
    /// Exact rigid-body transfer through ECEF (the NED frames at R and at the IMU
    /// differ by the lever arm over the Earth's radius, ~2e-7 rad): position
    /// r_e(imu) = r_e(R) + C_en(R) C_nv l_v, velocity v_e(imu) = v_e(R) + C_ev (ω_ev^v ×
    /// l_v), attitude C_n(imu)b = C_n(imu)e C_en(R) C_nv C_vb.
    pub fn imu_state(&self, vehicle: &NavState, omega_ev_v: &Vector3<f64>) -> NavState {
        let c_nv = vehicle.q_nb.to_rotation_matrix().into_inner();
        let c_en_r = earth::c_ne(vehicle.pos.lat, vehicle.pos.lon);
        let r_e = earth::geodetic_to_ecef(&vehicle.pos) + c_en_r * (c_nv * self.imu_v);
        let pos = earth::ecef_to_geodetic(&r_e);
        // n(R) → n(IMU).
        let c_ni_nr = earth::c_ne(pos.lat, pos.lon).transpose() * c_en_r;
        let q_ni_nr =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_ni_nr));
        let v_nr = vehicle.v_n + c_nv * omega_ev_v.cross(&self.imu_v);
        NavState {
            t: vehicle.t,
            pos,
            v_n: c_ni_nr * v_nr,
            q_nb: q_ni_nr * vehicle.q_nb * self.q_vb,
        }
    }
}

/// First-order change of normal gravity from a point to one displaced by `d_n`
/// (NED at the first point) [m/s²], in that NED frame: the vertical tilts by the
/// horizontal offset over the radius, the magnitude changes with height (∂γ/∂h ≈
/// −3.1e-6 s⁻²) and latitude. For the ~1–2 m lever arms of a van it is ~3e-6 m/s²
/// (0.3 µg); the second-order remainder is ~g(d/R)² ≈ 1e-12 m/s². (Normal
/// gravity includes the centrifugal acceleration; the trajectory adds its change,
/// Ω×(Ω×d) ≈ 1e-8 m/s², to get the gravitation's.)
pub fn gravity_change_n(p: &earth::Geodetic, d_n: &Vector3<f64>) -> Vector3<f64> {
    let r = earth::Radii::at(p.lat);
    let g = earth::normal_gravity(p.lat, p.h);
    let (rm, rn) = (r.meridian + p.h, r.prime_vertical + p.h);
    Vector3::new(
        -g * d_n.x / rm,
        -g * d_n.y / rn,
        earth::normal_gravity_dlat(p.lat, p.h) * d_n.x / rm
            - earth::normal_gravity_dh(p.lat, p.h) * d_n.z,
    )
}

/// The lever arms a survey crew writes into the navigation config, from the IMU's
/// centre, in the axes of `frame` [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrewLevers {
    pub frame: LeverArmFrame,
    pub gnss: [f64; 3],
    pub nhc: [f64; 3],
    pub dmi: [f64; 3],
    /// The mounting the crew writes (`[0; 3]` unless measured) [deg].
    pub imu_to_vehicle_rpy_deg: [f64; 3],
}

impl CrewLevers {
    /// A lever arm of these turned into IMU axes as the estimator would
    /// (with the crew's mounting angles).
    pub fn in_imu_axes(&self, l: [f64; 3]) -> [f64; 3] {
        match self.frame {
            LeverArmFrame::Imu => l,
            LeverArmFrame::Vehicle => {
                let [r, p, y] = self.imu_to_vehicle_rpy_deg;
                let c_bv = Euler::from_degrees(r, p, y).to_dcm().transpose();
                (c_bv * Vector3::from(l)).into()
            }
        }
    }
}

/// The true installation of a simulated run, as recorded with it (the capture's
/// `georef.simulator` metadata entry `installation_truth`, the text run's
/// `truth_installation.toml`) so an estimate can be compared against it. Lever arms
/// are from the IMU's centre; `_b_m` in IMU axes (what `lever_arm_frame = "imu"`
/// holds), `_v_m` in vehicle axes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstallationTruth {
    /// `C_vb` as roll, pitch, yaw [deg] (`installation.imu_to_vehicle_rpy_deg`).
    pub imu_to_vehicle_rpy_deg: [f64; 3],
    /// The points from the reference point (rear-axle centre on the road), vehicle
    /// axes [m].
    pub imu_from_reference_v_m: [f64; 3],
    pub antenna_from_reference_v_m: [f64; 3],
    pub dmi_wheel_from_reference_v_m: [f64; 3],
    /// `gnss.lever_arm_m`, `nhc.lever_arm_m`, `dmi.lever_arm_m` as they truly are.
    pub gnss_lever_b_m: [f64; 3],
    pub nhc_lever_b_m: [f64; 3],
    pub dmi_lever_b_m: [f64; 3],
    pub gnss_lever_v_m: [f64; 3],
    pub nhc_lever_v_m: [f64; 3],
    pub dmi_lever_v_m: [f64; 3],
    /// What the crew wrote into the config (tape-measure errors included), in
    /// `crew_lever_arm_frame` axes.
    pub crew_lever_arm_frame: LeverArmFrame,
    pub crew_gnss_lever_m: [f64; 3],
    pub crew_nhc_lever_m: [f64; 3],
    pub crew_dmi_lever_m: [f64; 3],
    pub crew_imu_to_vehicle_rpy_deg: [f64; 3],
    /// `gnss.latency_s` truth: a fix tagged t is the antenna position at t − this [s].
    pub gnss_latency_s: f64,
    /// `dmi.latency_s` truth: a reading stamped t counts the ticks up to t − this [s].
    pub dmi_latency_s: f64,
    /// The DMI's scale-factor error at the start [ppm] (drift and slip come on top).
    pub dmi_scale_error_ppm: f64,
    /// Distance per tick the DMI is configured with [m].
    pub dmi_m_per_tick: f64,
}

impl InstallationTruth {
    /// Parses the recorded TOML.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| format!("installation truth: {e}"))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// `C_vb` of the truth.
    pub fn c_vb(&self) -> Matrix3<f64> {
        let [r, p, y] = self.imu_to_vehicle_rpy_deg;
        Euler::from_degrees(r, p, y).to_dcm()
    }
}

impl InstallationSpec {
    /// Checks the values (finite, a small mounting, points within a vehicle).
    pub fn validate(&self) -> Result<(), String> {
        let pts = [self.imu_v_m, self.antenna_v_m, self.dmi_wheel_v_m];
        let finite = pts
            .iter()
            .flatten()
            .all(|v| v.is_finite() && v.abs() < 20.0)
            && self
                .imu_to_vehicle_rpy_deg
                .iter()
                .chain(self.crew_imu_to_vehicle_rpy_deg.iter().flatten())
                .all(|a| a.is_finite() && a.abs() <= 45.0);
        let tape = self.tape_sigma_m.is_finite() && (0.0..=0.5).contains(&self.tape_sigma_m);
        if !(finite && tape) {
            return Err(format!(
                "installation: finite positions within 20 m of the reference point, angles within ±45°, tape_sigma_m in [0, 0.5] m required; got {self:?}"
            ));
        }
        if self.dmi_wheel_v_m[2] != 0.0 {
            return Err(format!(
                "installation: the DMI wheel's contact point lies on the road (dmi_wheel_v_m z = 0), got {:?}",
                self.dmi_wheel_v_m
            ));
        }
        Ok(())
    }

    /// The mounting in SI.
    pub fn mount(&self) -> Mount {
        let [r, p, y] = self.imu_to_vehicle_rpy_deg;
        let e = Euler::from_degrees(r, p, y);
        Mount {
            c_vb: e.to_dcm(),
            q_vb: e.to_quaternion(),
            imu_v: Vector3::from(self.imu_v_m),
        }
    }

    /// True lever arms from the IMU in IMU axes: antenna, NHC point (R), DMI wheel.
    pub fn levers_b(&self) -> [Vector3<f64>; 3] {
        let m = self.mount();
        [
            m.lever_b(&Vector3::from(self.antenna_v_m)),
            m.lever_b(&Vector3::zeros()),
            m.lever_b(&Vector3::from(self.dmi_wheel_v_m)),
        ]
    }

    /// True lever arms from the IMU in vehicle axes, in the same order.
    pub fn levers_v(&self) -> [Vector3<f64>; 3] {
        let imu = Vector3::from(self.imu_v_m);
        [
            Vector3::from(self.antenna_v_m) - imu,
            -imu,
            Vector3::from(self.dmi_wheel_v_m) - imu,
        ]
    }

    /// What the crew writes: each lever arm in its frame plus N(0, `tape_sigma_m`²)
    /// per axis, drawn from `seed` (antenna, NHC point, wheel in that order).
    pub fn crew_levers(&self, seed: u64) -> CrewLevers {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(10);
        let levers = match self.crew_lever_arm_frame {
            LeverArmFrame::Imu => self.levers_b(),
            LeverArmFrame::Vehicle => self.levers_v(),
        };
        let sigma = self.tape_sigma_m;
        let measured = levers.map(|l| {
            let noise = Vector3::from_fn(|_, _| {
                sigma * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)
            });
            <[f64; 3]>::from(l + noise)
        });
        CrewLevers {
            frame: self.crew_lever_arm_frame,
            gnss: measured[0],
            nhc: measured[1],
            dmi: measured[2],
            imu_to_vehicle_rpy_deg: self.crew_imu_to_vehicle_rpy_deg.unwrap_or([0.0; 3]),
        }
    }

    /// The truth record of this installation with the devices' latencies and DMI scale.
    pub fn truth(
        &self,
        crew: &CrewLevers,
        gnss_latency_s: f64,
        dmi_latency_s: f64,
        dmi_scale_error_ppm: f64,
        dmi_m_per_tick: f64,
    ) -> InstallationTruth {
        let [gb, nb, db] = self.levers_b().map(<[f64; 3]>::from);
        let [gv, nv, dv] = self.levers_v().map(<[f64; 3]>::from);
        InstallationTruth {
            imu_to_vehicle_rpy_deg: self.imu_to_vehicle_rpy_deg,
            imu_from_reference_v_m: self.imu_v_m,
            antenna_from_reference_v_m: self.antenna_v_m,
            dmi_wheel_from_reference_v_m: self.dmi_wheel_v_m,
            gnss_lever_b_m: gb,
            nhc_lever_b_m: nb,
            dmi_lever_b_m: db,
            gnss_lever_v_m: gv,
            nhc_lever_v_m: nv,
            dmi_lever_v_m: dv,
            crew_lever_arm_frame: crew.frame,
            crew_gnss_lever_m: crew.gnss,
            crew_nhc_lever_m: crew.nhc,
            crew_dmi_lever_m: crew.dmi,
            crew_imu_to_vehicle_rpy_deg: crew.imu_to_vehicle_rpy_deg,
            gnss_latency_s,
            dmi_latency_s,
            dmi_scale_error_ppm,
            dmi_m_per_tick,
        }
    }

    /// Writes the crew's view into a navigation config: the three lever arms, their
    /// frame and (only if measured) the mounting angles. Latencies and unmeasured
    /// angles stay at their defaults: they are what the estimator must find.
    pub fn apply_to_config(&self, crew: &CrewLevers, cfg: &mut crate::config::Config) {
        cfg.gnss.lever_arm_m = crew.gnss;
        cfg.nhc.lever_arm_m = crew.nhc;
        cfg.dmi.lever_arm_m = crew.dmi;
        cfg.installation.lever_arm_frame = crew.frame;
        if let Some(rpy) = self.crew_imu_to_vehicle_rpy_deg {
            cfg.installation.imu_to_vehicle_rpy_deg = rpy;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::earth::Geodetic;

    #[test]
    fn lever_arms_in_both_frames() {
        let s = InstallationSpec {
            imu_to_vehicle_rpy_deg: [1.0, 3.0, 1.0],
            ..InstallationSpec::default()
        };
        let m = s.mount();
        // An IMU pitched 3° nose-up: its x axis points up in the vehicle (−z).
        let x_v = m.c_vb * Vector3::x();
        assert!((x_v.z + 3f64.to_radians().sin() * 1f64.to_radians().cos()).abs() < 1e-3);
        assert!(x_v.z < -0.05);
        let [g_b, n_b, d_b] = s.levers_b();
        let [g_v, n_v, d_v] = s.levers_v();
        for (b, v) in [(g_b, g_v), (n_b, n_v), (d_b, d_v)] {
            assert!((m.c_vb * b - v).norm() < 1e-12);
            assert!((b.norm() - v.norm()).abs() < 1e-12);
        }
        assert!((n_v - Vector3::new(-1.3, 0.0, 1.0)).norm() < 1e-15);
        // True values with no tape error, in the chosen frame.
        let crew = s.crew_levers(1);
        assert_eq!(crew.gnss, <[f64; 3]>::from(g_b));
        let v = InstallationSpec {
            crew_lever_arm_frame: LeverArmFrame::Vehicle,
            tape_sigma_m: 0.01,
            ..s.clone()
        };
        let (a, b) = (v.crew_levers(7), v.crew_levers(7));
        assert_eq!(a, b, "deterministic");
        let err = Vector3::from(a.dmi) - d_v;
        assert!(err.norm() > 0.0 && err.norm() < 0.06, "{err}");
        assert_ne!(v.crew_levers(8), a);
        let t = s.truth(&crew, 0.05, 0.02, 100.0, 1e-3);
        assert_eq!(InstallationTruth::from_toml(&t.to_toml()).unwrap(), t);
    }

    /// The IMU state is the reference point's moved rigidly: at rest the IMU is at
    /// the lever arm (through ECEF) and does not move; on a yaw rate the IMU ahead of
    /// R moves sideways at ω·l_x.
    #[test]
    fn imu_state_is_a_rigid_transfer() {
        let s = InstallationSpec {
            imu_to_vehicle_rpy_deg: [0.5, -2.0, 1.5],
            ..InstallationSpec::default()
        };
        let m = s.mount();
        let e = Euler::from_degrees(2.0, 1.0, 40.0);
        let r = NavState {
            t: 10.0,
            pos: Geodetic::from_degrees(29.65, -82.32, 30.0),
            v_n: e.to_dcm() * Vector3::new(20.0, 0.0, 0.0),
            q_nb: e.to_quaternion(),
        };
        let w = Vector3::new(0.0, 0.0, 0.2);
        let imu = m.imu_state(&r, &w);
        let d = earth::geodetic_to_ecef(&imu.pos) - earth::geodetic_to_ecef(&r.pos);
        let expect = earth::c_ne(r.pos.lat, r.pos.lon) * (e.to_dcm() * m.imu_v);
        assert!((d - expect).norm() < 1e-8, "{d} vs {expect}");
        let c_ni = imu.q_nb.to_rotation_matrix().into_inner();
        // The IMU's velocity in vehicle axes: [20, 0.2·1.3, 0], to the NED rotation
        // between the two points (~2e-7 rad).
        let v_v = s.mount().c_vb * (c_ni.transpose() * imu.v_n);
        assert!((v_v - Vector3::new(20.0, 0.26, 0.0)).norm() < 1e-5, "{v_v}");
        // Attitude: C_nb = C_nv C_vb to the same rotation.
        let c = e.to_dcm() * m.c_vb;
        assert!((c - c_ni).amax() < 1e-6);
    }

    #[test]
    fn gravity_change_matches_the_model() {
        let p = Geodetic::from_degrees(29.65, -82.32, 30.0);
        let d = Vector3::new(1.3, -0.4, -1.0);
        let dg = gravity_change_n(&p, &d);
        // Independent: gravity at the displaced point, rotated into p's NED.
        let q =
            earth::ecef_to_geodetic(&(earth::geodetic_to_ecef(&p) + earth::c_ne(p.lat, p.lon) * d));
        let c = earth::c_ne(p.lat, p.lon).transpose() * earth::c_ne(q.lat, q.lon);
        let expect = c * earth::gravity_n(&q) - earth::gravity_n(&p);
        assert!((dg - expect).norm() < 1e-11, "{dg} vs {expect}");
        assert!(dg.norm() > 1e-6 && dg.norm() < 1e-5);
    }

    #[test]
    fn validation() {
        assert!(InstallationSpec::default().validate().is_ok());
        let bad = InstallationSpec {
            dmi_wheel_v_m: [0.0, -0.8, 0.3],
            ..InstallationSpec::default()
        };
        assert!(bad.validate().unwrap_err().contains("on the road"));
        let bad = InstallationSpec {
            imu_to_vehicle_rpy_deg: [0.0, 60.0, 0.0],
            ..InstallationSpec::default()
        };
        assert!(bad.validate().is_err());
        let t: InstallationSpec = toml::from_str(
            "imu_to_vehicle_rpy_deg = [0.2, 3.0, 1.0]\ncrew_lever_arm_frame = \"vehicle\"",
        )
        .unwrap();
        assert_eq!(t.crew_lever_arm_frame, LeverArmFrame::Vehicle);
        assert!(toml::from_str::<InstallationSpec>("imu_m = [0, 0, 0]").is_err());
    }
}
