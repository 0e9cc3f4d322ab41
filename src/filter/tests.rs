//! The linearised models are checked against the non-linear ones they approximate:
//! perturb the nominal state by each error state in turn, run the full mechanization
//! (or measurement function), and compare with Φ (or H) column by column. The
//! measurement checks run in the full layout (every block), so every block a model
//! names is checked, and every block it does not name must stay zero.

use super::layout::*;
use super::measurements;
use super::process::error_dynamics;
use super::*;
use crate::attitude::{Euler, quat_from_rotvec, rotvec_from_quat};
use crate::config::Config;
use crate::earth::Geodetic;
use crate::ins::{ImuSample, NavState, Strapdown};
use nalgebra::{DMatrix, Matrix3, SMatrix, Vector2, Vector3};

fn params() -> crate::config::FilterParams {
    Config::default().params().expect("default config")
}

fn moving_state() -> NavState {
    NavState {
        t: 0.0,
        pos: Geodetic::from_degrees(29.65, -82.32, 40.0),
        v_n: Vector3::new(20.0, -12.0, 0.4),
        q_nb: Euler::from_degrees(2.0, -3.0, 301.0).to_quaternion(),
    }
}

fn full() -> Layout {
    Layout::full()
}

/// The offset of `b` in the full layout.
fn at(b: Block) -> usize {
    full().offset(b).unwrap_or(usize::MAX)
}

/// Which block the full layout's state `i` belongs to.
fn block_of(i: usize) -> Block {
    full()
        .blocks()
        .find(|(b, o)| (*o..o + b.dim()).contains(&i))
        .map_or(Block::Pos, |(b, _)| b)
}

/// Everything the error state describes, true or estimated.
#[derive(Debug, Clone, Copy)]
struct World {
    nav: NavState,
    imu: ImuErrors,
    inst: Installation,
    clone: PoseClone,
    cam: measurements::CameraExtrinsics,
    dmi_scale: f64,
    g: Vector3<f64>,
}

impl World {
    /// The estimate that differs from `self` (the truth) by the error `dx`
    /// (estimated − true) of the full layout: attitude-type blocks as
    /// `C(est) = (I − [φ×]) C(true)` (the camera mount `Exp(−ψ)`), the rest additive.
    fn perturbed(&self, dx: &StateVector) -> World {
        let v = |b: Block| dx.fixed_rows::<3>(at(b)).into_owned();
        let s = |b: Block| dx[at(b)];
        let rot = |phi: Vector3<f64>| quat_from_rotvec(&phi).to_rotation_matrix().into_inner();
        let mut w = *self;
        w.nav.pos = self.nav.pos.offset_ned(&v(Block::Pos));
        w.nav.v_n += v(Block::Vel);
        w.nav.q_nb = quat_from_rotvec(&(-v(Block::Att))) * self.nav.q_nb;
        w.imu.b_g += v(Block::GyroBias);
        w.imu.b_a += v(Block::AccelBias);
        w.imu.s_g += v(Block::GyroScale);
        w.imu.s_a += v(Block::AccelScale);
        w.inst.c_vb = rot(-v(Block::Mount)) * self.inst.c_vb;
        w.inst.nhc_lever_b += v(Block::NhcLever);
        w.inst.antenna.lever_b += v(Block::GnssLever);
        w.inst.antenna.latency += s(Block::GnssLatency);
        w.dmi_scale += s(Block::DmiScale);
        w.inst.dmi_lever_b += v(Block::DmiLever);
        w.inst.dmi_latency += s(Block::DmiLatency);
        w.cam.c_bc = rot(-v(Block::CamAtt)) * self.cam.c_bc;
        w.cam.lever_b += v(Block::CamLever);
        w.cam.time_offset += s(Block::CamDt);
        w.g += v(Block::GnssBias);
        w.clone.pos = self.clone.pos.offset_ned(&v(Block::ClonePos));
        w.clone.q_nb = quat_from_rotvec(&(-v(Block::CloneAtt))) * self.clone.q_nb;
        w
    }
}

/// A mounted IMU (a few degrees off the car), lever arms to everything, latencies.
fn world() -> World {
    let truth = moving_state();
    let mount = crate::sim::camera::CameraMount::from_table8(
        1.9f64.to_radians(),
        -0.6f64.to_radians(),
        4.7f64.to_radians(),
        Vector3::new(1.6, 0.3, -1.2),
    );
    World {
        nav: truth,
        imu: ImuErrors::default(),
        inst: Installation {
            c_vb: Euler::from_degrees(0.7, 3.0, -1.2).to_dcm(),
            antenna: measurements::Antenna {
                lever_b: Vector3::new(0.8, -0.3, -1.6),
                latency: 0.08,
            },
            nhc_lever_b: Vector3::new(-1.2, 0.1, 1.0),
            dmi_lever_b: Vector3::new(-1.2, -0.8, 1.0),
            dmi_latency: 0.015,
        },
        // Frame 0 of the relative-pose tests: 0.33 s before, 7 m back along the track,
        // heading 1.5° less, turning and pitching.
        clone: PoseClone {
            t: -0.33,
            pos: truth.pos.offset_ned(&Vector3::new(-4.0, 5.7, -0.1)),
            q_nb: Euler::from_degrees(2.2, -3.1, 299.5).to_quaternion(),
            v_n: Vector3::new(19.0, -12.5, 0.3),
            w_ib_b: Vector3::new(0.01, -0.03, 0.08),
        },
        cam: measurements::CameraExtrinsics {
            c_bc: mount.c_bc,
            lever_b: mount.lever_b,
            time_offset: 0.012,
        },
        dmi_scale: 0.001,
        g: Vector3::new(0.3, -1.1, 0.8),
    }
}

/// Step of the central difference for state `i`: small against its effect, large
/// against round-off.
fn step(i: usize) -> f64 {
    match block_of(i) {
        Block::Pos | Block::ClonePos => 0.05,
        Block::Vel => 0.01,
        Block::Att | Block::CloneAtt | Block::Mount | Block::CamAtt => 1e-5,
        Block::GyroBias => 1e-4,
        Block::AccelBias => 1e-4,
        Block::GyroScale | Block::AccelScale | Block::DmiScale => 1e-5,
        Block::NhcLever | Block::GnssLever | Block::DmiLever | Block::CamLever => 1e-3,
        Block::GnssLatency | Block::DmiLatency | Block::CamDt => 1e-4,
        Block::GnssBias => 1e-3,
    }
}

/// Every column of `h` (full layout) against central differences of `eval`, a
/// function of the error state.
fn check_full_jacobian<const M: usize>(
    name: &str,
    eval: impl Fn(&StateVector) -> SMatrix<f64, M, 1>,
    h: &Jacobian<M>,
) {
    let hd = h.dense(&full());
    for i in 0..full().n() {
        let eps = step(i);
        let mut dx = StateVector::zeros();
        dx[i] = eps;
        let fp = eval(&dx);
        dx[i] = -eps;
        let fm = eval(&dx);
        let num = (fp - fm) / (2.0 * eps);
        let col = hd.column(i);
        let tol = 2e-4 * col.norm().max(num.norm()) + 1e-7;
        assert!(
            (0..M).all(|r| (num[r] - col[r]).abs() <= tol),
            "{name}: column {i} ({}) numeric {} vs H {}",
            block_of(i).name(),
            num.transpose(),
            col.transpose()
        );
    }
}

/// Raw samples of a vehicle turning and accelerating (no sensor errors).
fn samples(n: usize, dt: f64) -> Vec<ImuSample> {
    (1..=n)
        .map(|k| {
            let t = k as f64 * dt;
            ImuSample {
                t,
                dt,
                dtheta_b: Vector3::new(0.02, -0.01, 0.15 + 0.05 * t) * dt,
                dvel_b: Vector3::new(1.5, 2.0, -9.7) * dt,
            }
        })
        .collect()
}

#[test]
fn transition_matrix_matches_perturbed_mechanization() {
    let p = params();
    // The strapdown blocks with the scale factors: the only ones with dynamics here.
    let layout = Layout::with(|b| matches!(b, Block::GyroScale | Block::AccelScale));
    let n = layout.n();
    assert_eq!(n, 21);
    // 400 Hz keeps the O(dt) discretisation of the comparison below the tolerance.
    let dt = 0.0025;
    let imu = samples(400, dt);
    let truth0 = moving_state();

    // Nominal run and the product of the discrete transitions along it.
    let mut ins = Strapdown::new(truth0);
    let mut phi = DMatrix::identity(n, n);
    for s in &imu {
        ins.step(s);
        let (w_b, f_b) = (s.rate_b(), s.specific_force_b());
        // Second-order transition so the check is on F, not on the first-order
        // discretisation the filter uses (0.5 % at this rate, far below the noise).
        let fdt = error_dynamics(ins.nav(), &w_b, &f_b, &p).to_dense(&layout) * dt;
        phi = (DMatrix::identity(n, n) + &fdt + &fdt * &fdt * 0.5) * phi;
    }
    let truth_t = *ins.nav();

    // Large enough that position round-off (1e-8 m) stays below 0.1 % of each effect.
    let scales = [1.0, 0.05, 1e-4, 5e-5, 1e-3, 1e-3, 1e-3];
    let names: Vec<&str> = layout.blocks().map(|(b, _)| b.name()).collect();
    for i in 0..n {
        let eps = scales[i / 3];
        let mut dx = StateVector::zeros();
        dx[i] = eps;
        let w = World {
            nav: truth0,
            ..world()
        }
        .perturbed(&dx);
        let mut est = Strapdown::new(w.nav);
        let mut e = w.imu;
        for s in &imu {
            est.step(&e.correct(s));
            e.b_g *= (-dt / p.gyro_bias_tau).exp();
            e.b_a *= (-dt / p.accel_bias_tau).exp();
            e.s_g *= (-dt / p.scale_tau).exp();
            e.s_a *= (-dt / p.scale_tau).exp();
        }
        let est = est.nav();
        let numeric = [
            est.pos.ned_from(&truth_t.pos),
            est.v_n - truth_t.v_n,
            -rotvec_from_quat(&(est.q_nb * truth_t.q_nb.inverse())),
            e.b_g,
            e.b_a,
            e.s_g,
            e.s_a,
        ];
        // Compare each block relative to its own magnitude in the linear prediction.
        for (b, nb) in numeric.iter().enumerate() {
            let lb = phi.fixed_view::<3, 1>(3 * b, i) * eps;
            let tol = 3e-3 * lb.norm() + 1e-9 * eps.max(1e-6) + 1e-12;
            assert!(
                (nb - lb).norm() <= tol,
                "state {i} ({}) → block {}: numeric {} vs linear {}",
                names[i / 3],
                names[b],
                nb.transpose(),
                lb.transpose()
            );
        }
    }
}

#[test]
fn gnss_jacobians_match_finite_differences() {
    let w0 = world();
    let w_b = Vector3::new(0.01, -0.02, 0.2);
    let f_b = Vector3::new(1.5, 2.0, -9.7);
    let fix = crate::measurement::GnssFix {
        v_n: Some(Vector3::new(20.2, -11.9, 0.3)),
        ..crate::measurement::GnssFix::position(
            0.0,
            w0.nav.pos.offset_ned(&Vector3::new(0.4, -0.2, 0.7)),
            Vector3::new(0.6, 0.5, 1.4),
        )
    };
    let floor = Vector3::zeros();
    let pos = |w: &World, model: Option<&measurements::GnssCorrelatedError>| {
        measurements::gnss_position(
            &w.nav,
            &(w_b - w.imu.b_g),
            &w.inst.antenna,
            &fix,
            &floor,
            model,
        )
    };
    let m = pos(&w0, None);
    check_full_jacobian("gnss position", |dx| pos(&w0.perturbed(dx), None).dz, &m.h);
    assert!(m.h.block(Block::GnssBias).is_none());

    // With the receiver's correlated error modelled (δg = ĝ − g).
    let model = |g_hat: Vector3<f64>| measurements::GnssCorrelatedError {
        fraction: 0.5,
        g_hat,
    };
    let m = pos(&w0, Some(&model(w0.g)));
    check_full_jacobian(
        "gnss position (correlated)",
        |dx| {
            let w = w0.perturbed(dx);
            pos(&w, Some(&model(w.g))).dz
        },
        &m.h,
    );
    for i in 0..3 {
        // √c·σ on its own axis: 0.5^½ · (0.6, 0.5, 1.4).
        let col = m.h.column(Block::GnssBias, i);
        assert!((col[i] - 0.5f64.sqrt() * fix.sigma_ned[i]).abs() < 1e-12);
    }
    // The white part carries (1 − c) of the reported variance.
    assert!((m.r[(2, 2)] - 0.5 * 1.4 * 1.4).abs() < 1e-12);

    // Velocity: the latency term uses the corrected specific force.
    let vel = |w: &World| {
        measurements::gnss_velocity(
            &w.nav,
            &(w_b - w.imu.b_g),
            &(f_b - w.imu.b_a),
            &w.inst.antenna,
            &fix,
        )
        .map(|m| m.dz)
        .unwrap_or_default()
    };
    let m = measurements::gnss_velocity(&w0.nav, &w_b, &f_b, &w0.inst.antenna, &fix)
        .expect("has velocity");
    check_full_jacobian("gnss velocity", |dx| vel(&w0.perturbed(dx)), &m.h);

    // Without latency the position is the antenna's at the tag: the lever arm only.
    let at_tag = measurements::gnss_position(
        &w0.nav,
        &w_b,
        &measurements::Antenna::at(w0.inst.antenna.lever_b),
        &fix,
        &floor,
        None,
    );
    let lever_n = w0.nav.q_nb * w0.inst.antenna.lever_b;
    assert!((at_tag.dz - (w0.nav.pos.offset_ned(&lever_n).ned_from(&fix.pos))).norm() < 1e-6);
}

#[test]
fn vehicle_frame_jacobians_match_finite_differences() {
    let w0 = world();
    let w_b = Vector3::new(0.01, -0.02, 0.2);
    let sigma = Vector2::new(0.1, 0.1);
    let nhc = |w: &World| {
        measurements::non_holonomic(
            &w.nav,
            &(w_b - w.imu.b_g),
            &w.inst.c_vb,
            &w.inst.nhc_lever_b,
            &sigma,
        )
    };
    let m = nhc(&w0);
    check_full_jacobian("non-holonomic", |dx| nhc(&w0.perturbed(dx)).dz, &m.h);
    // A 3° pitched mount shows as vertical velocity: what the mounting states see.
    let square = measurements::non_holonomic(
        &w0.nav,
        &w_b,
        &Matrix3::identity(),
        &w0.inst.nhc_lever_b,
        &sigma,
    );
    assert!((square.dz - m.dz).norm() > 0.5, "{} vs {}", square.dz, m.dz);

    let m = measurements::zero_velocity(&w0.nav, 0.01);
    check_full_jacobian(
        "zupt",
        |dx| measurements::zero_velocity(&w0.perturbed(dx).nav, 0.01).dz,
        &m.h,
    );

    let dt = 0.2;
    let raw = 4.7;
    let speed_change = 0.35;
    let inc = |ins: f64, w: &World| measurements::DmiIncrement {
        ins_distance: ins,
        raw_distance: raw,
        k_hat: w.dmi_scale,
        dt,
        speed_change,
        latency: w.inst.dmi_latency,
        sigma: 0.01,
    };
    let dmi = |w: &World, ins: f64| {
        measurements::dmi_distance(
            &w.nav,
            &w_b,
            &w.inst.c_vb,
            &w.inst.dmi_lever_b,
            &inc(ins, w),
        )
    };
    let m = dmi(&w0, 4.71);
    assert!((m.dz[0] - (4.71 - 0.015 * speed_change - raw * 1.001)).abs() < 1e-12);
    check_full_jacobian(
        "dmi distance",
        |dx| {
            let w = w0.perturbed(dx);
            // The INS distance over the span from the (perturbed) forward speed.
            let ins = dt
                * measurements::dmi_forward_speed(
                    &w.nav,
                    &(w_b - w.imu.b_g),
                    &w.inst.c_vb,
                    &w.inst.dmi_lever_b,
                );
            dmi(&w, ins).dz
        },
        &m.h,
    );
}

#[test]
fn feedback_removes_the_estimated_error() {
    let mut cfg = Config::default();
    cfg.gnss.estimate_lever_arm = true;
    cfg.gnss.estimate_latency = true;
    cfg.nhc.estimate_lever_arm = true;
    cfg.dmi.m_per_tick = 1e-3;
    cfg.dmi.estimate_lever_arm = true;
    cfg.dmi.estimate_latency = true;
    cfg.installation.imu_to_vehicle_rpy_deg = [0.7, 3.0, -1.2];
    let p = cfg.params().expect("valid");
    let layout = Layout::for_params(&p);
    let truth = world();
    let mut dx = StateVector::zeros();
    for (b, o) in layout.blocks() {
        for k in 0..b.dim() {
            dx[o + k] = step(o + k) * 30.0 * (1.0 + k as f64 * 0.1);
        }
    }
    let est = truth.perturbed(&StateVector::from_fn(|i, _| {
        // The full layout's vector of the same errors.
        full()
            .blocks()
            .find(|(b, o)| (*o..o + b.dim()).contains(&i))
            .and_then(|(b, o)| layout.offset(b).map(|lo| dx[lo + i - o]))
            .unwrap_or(0.0)
    }));
    let cov = NavFilter::initial_covariance(
        &p,
        &Vector3::repeat(1.0),
        &Vector3::repeat(0.1),
        &Vector3::repeat(0.01),
    );
    let mut f = NavFilter::new(est.nav, est.imu, cov, p);
    f.installation = est.inst;
    f.dmi_scale = est.dmi_scale;
    f.feed_back(&dx);
    let (nav, t) = (f.nav(), &truth.nav);
    assert!(nav.pos.ned_from(&t.pos).norm() < 1e-6);
    assert!((nav.v_n - t.v_n).norm() < 1e-12);
    assert!(nav.q_nb.angle_to(&t.q_nb) < 1e-9);
    assert!(f.imu_errors().b_g.norm() < 1e-18 && f.imu_errors().s_a.norm() < 1e-18);
    let (i, ti) = (f.installation(), &truth.inst);
    assert!((i.c_vb - ti.c_vb).norm() < 1e-8, "{}", i.c_vb - ti.c_vb);
    assert!((i.nhc_lever_b - ti.nhc_lever_b).norm() < 1e-15);
    assert!((i.antenna.lever_b - ti.antenna.lever_b).norm() < 1e-15);
    assert!((i.antenna.latency - ti.antenna.latency).abs() < 1e-15);
    assert!((i.dmi_lever_b - ti.dmi_lever_b).norm() < 1e-15);
    assert!((i.dmi_latency - ti.dmi_latency).abs() < 1e-15);
    assert!((f.dmi_scale() - truth.dmi_scale).abs() < 1e-15);
}

#[test]
fn chi2_gates_are_the_textbook_quantiles() {
    assert!((measurements::chi2_gate(1, 0.99) - 6.635).abs() < 1e-3);
    assert!((measurements::chi2_gate(2, 0.95) - 5.991).abs() < 1e-3);
    assert!((measurements::chi2_gate(3, 0.9999) - 21.108).abs() < 1e-3);
}

/// Relative-pose noise: 1e-4 rad rotation, the given direction 1σ and baseline.
fn noise(direction_sigma: f64, min_baseline: f64) -> measurements::VisionNoise {
    measurements::VisionNoise {
        rotation_sigma: 1e-4,
        direction_sigma,
        min_baseline,
    }
}

fn camera() -> measurements::CameraExtrinsics {
    measurements::CameraExtrinsics {
        time_offset: 0.0,
        ..world().cam
    }
}

#[test]
fn vision_relative_pose_jacobian_matches_finite_differences() {
    let w0 = world();
    let truth = w0.nav;
    let w1 = Vector3::new(-0.02, 0.015, 0.12);
    let now_truth = PoseClone::of(&truth, &w1);
    let clone_truth = w0.clone;
    // A camera 12 ms late, so that the time-offset terms are exercised.
    let cam = w0.cam;
    // A measurement 0.01° and 0.3° off the truth, so the residual is not zero.
    let (r_true, d_true) = measurements::predicted_relative_pose(&clone_truth, &now_truth, &cam);
    let q_meas = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(1e-4, -2e-4, 1e-4))
        * nalgebra::UnitQuaternion::from_matrix(&r_true);
    let t_meas = (d_true.normalize() + Vector3::new(0.004, -0.003, 0.0)).normalize();
    let rel = measurements::RelativePose {
        t0: clone_truth.t,
        t1: truth.t,
        q_c0_c1: q_meas,
        t_c0: Some(t_meas),
    };
    let measure = |w: &World, est| {
        measurements::vision_relative_pose(
            &w.clone,
            &PoseClone::of(&w.nav, &w1),
            &w.cam,
            &rel,
            &noise(1e-2, 0.5),
            est,
        )
        .expect("baseline is long enough")
    };
    let m = measure(&w0, true);
    check_full_jacobian(
        "vision relative pose",
        |dx| measure(&w0.perturbed(dx), true).dz,
        &m.h,
    );
    // Without the camera states: the same model, their columns empty.
    let fixed = measure(&w0, false);
    assert_eq!(fixed.dz, m.dz);
    let (hf, hm) = (fixed.h.dense(&full()), m.h.dense(&full()));
    for i in 0..full().n() {
        if matches!(block_of(i), Block::CamAtt | Block::CamLever | Block::CamDt) {
            assert!(hf.column(i).iter().all(|v| *v == 0.0), "column {i}");
        } else {
            assert_eq!(hf.column(i), hm.column(i), "column {i}");
        }
    }
    // The rotation-only model is the first three rows.
    let rot = measurements::vision_rotation(&clone_truth, &now_truth, &cam, &rel, 1e-4, true);
    assert_eq!(rot.h.dense(&full()), hm.rows(0, 3).into_owned());
    // Perfect measurement: zero residual.
    let exact = measurements::RelativePose {
        q_c0_c1: nalgebra::UnitQuaternion::from_matrix(&r_true),
        t_c0: Some(d_true.normalize()),
        ..rel
    };
    let m = measurements::vision_relative_pose(
        &clone_truth,
        &now_truth,
        &cam,
        &exact,
        &noise(1e-2, 0.5),
        true,
    )
    .expect("baseline");
    assert!(m.dz.norm() < 1e-12, "{}", m.dz);
    // Too short a baseline: no direction update.
    assert!(
        measurements::vision_relative_pose(
            &clone_truth,
            &now_truth,
            &cam,
            &rel,
            &noise(1e-2, 100.0),
            true
        )
        .is_none()
    );
}

#[test]
fn the_time_offset_carries_each_pose_along_its_own_motion() {
    // The relative pose predicted with a time offset τ is, to first order in τ, the
    // one between the poses the vehicle actually had τ later at both epochs.
    let truth = moving_state();
    let w1 = Vector3::new(-0.02, 0.015, 0.12);
    let clone = world().clone;
    let tau = 0.004;
    let later = |p: &PoseClone| PoseClone {
        pos: p.pos.offset_ned(&(p.v_n * tau)),
        q_nb: p.q_nb * nalgebra::UnitQuaternion::from_scaled_axis(p.w_ib_b * tau),
        ..*p
    };
    let now = PoseClone::of(&truth, &w1);
    let cam = camera();
    let shifted = measurements::CameraExtrinsics {
        time_offset: tau,
        ..cam
    };
    let (r_a, d_a) = measurements::predicted_relative_pose(&clone, &now, &shifted);
    let (r_b, d_b) = measurements::predicted_relative_pose(&later(&clone), &later(&now), &cam);
    assert!((r_a - r_b).norm() < 1e-12, "{}", r_a - r_b);
    assert!((d_a - d_b).norm() < 1e-7, "{}", d_a - d_b);
    // And it matters: 4 ms at these rates moves the prediction measurably.
    let (r_0, _) = measurements::predicted_relative_pose(&clone, &now, &cam);
    assert!((r_a - r_0).norm() > 1e-4);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 64, ..Default::default() })]
    /// For any two poses, the measurement that the geometry itself produces has zero
    /// residual, and a small rotation of the measured direction shows up as that
    /// angle in the two direction rows.
    #[test]
    fn relative_pose_of_the_true_geometry_has_zero_residual(
        roll0 in -0.2f64..0.2, pitch0 in -0.2f64..0.2, yaw0 in -3.1f64..3.1,
        droll in -0.05f64..0.05, dpitch in -0.05f64..0.05, dyaw in -0.3f64..0.3,
        north in -15.0f64..15.0, east in -15.0f64..15.0, down in -1.0f64..1.0,
        tilt in -0.01f64..0.01,
    ) {
        let truth = moving_state();
        let clone = PoseClone {
            t: -0.3,
            pos: truth.pos.offset_ned(&Vector3::new(north, east, down)),
            q_nb: Euler::new(roll0, pitch0, yaw0).to_quaternion(),
            v_n: truth.v_n,
            w_ib_b: Vector3::new(0.0, 0.01, droll),
        };
        let nav = PoseClone::of(&NavState {
            q_nb: Euler::new(roll0 + droll, pitch0 + dpitch, yaw0 + dyaw).to_quaternion(),
            ..truth
        }, &Vector3::new(dpitch, 0.0, dyaw));
        let cam = camera();
        let (r, d) = measurements::predicted_relative_pose(&clone, &nav, &cam);
        proptest::prop_assume!(d.norm() > 1.0);
        let rel = measurements::RelativePose {
            t0: clone.t,
            t1: nav.t,
            q_c0_c1: nalgebra::UnitQuaternion::from_matrix(&r),
            t_c0: Some(d.normalize()),
        };
        let m = measurements::vision_relative_pose(&clone, &nav, &cam, &rel, &noise(1e-3, 0.5), true)
            .expect("baseline");
        proptest::prop_assert!(m.dz.norm() < 1e-9, "{}", m.dz);
        // Tilt the measured direction by `tilt` rad about an axis ⟂ to it.
        let axis = d.normalize().cross(&Vector3::z()).normalize();
        let tilted = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), tilt)
            * d.normalize();
        let rel2 = measurements::RelativePose { t_c0: Some(tilted), ..rel };
        let m2 = measurements::vision_relative_pose(&clone, &nav, &cam, &rel2, &noise(1e-3, 0.5), true)
            .expect("baseline");
        let angle = (m2.dz[3].powi(2) + m2.dz[4].powi(2)).sqrt();
        proptest::prop_assert!((angle - tilt.abs()).abs() < 1e-6 + 1e-3 * tilt.abs(), "{angle} vs {tilt}");
        proptest::prop_assert!(m2.dz.fixed_rows::<3>(0).norm() < 1e-9);
    }
}

#[test]
fn a_non_finite_innovation_is_refused_not_applied() {
    let p = params();
    let truth = moving_state();
    let cov = NavFilter::initial_covariance(
        &p,
        &Vector3::repeat(1.0),
        &Vector3::repeat(0.1),
        &Vector3::repeat(0.01),
    );
    let mut f = NavFilter::new(truth, ImuErrors::default(), cov, p);
    let mut m = measurements::zero_velocity(&truth, 0.01);
    m.dz[1] = f64::NAN;
    let r = f.apply(&m, None).expect("no fault");
    assert!(r.dx.is_none());
    assert_eq!(f.nav(), &truth);
    assert!(f.check().is_ok());
}

/// The receiver's correlated-error block without measurements: its variance follows the
/// first-order Gauss–Markov solution P(t) = σ² + (P0 − σ²)·e^{−2t/τ} (σ² = 1, the block
/// being normalised) over many 5 ms steps of the filter's own propagation, and the
/// estimate ĝ decays as e^{−t/τ}.
#[test]
fn receiver_error_variance_follows_the_gauss_markov_solution() {
    let mut cfg = Config::default();
    cfg.gnss.correlated_fraction = 0.5;
    cfg.gnss.correlation_time_s = 60.0;
    let p = cfg.params().expect("valid");
    let layout = Layout::for_params(&p);
    let tau = 60.0;
    let nav = moving_state();
    let mut sig = StateVector::from_element(1e-3);
    sig.fixed_rows_mut::<3>(POS).fill(1.0);
    let gb = layout.offset(Block::GnssBias).expect("modelled");
    sig.fixed_rows_mut::<3>(gb)
        .copy_from(&Vector3::new(0.04f64.sqrt(), 0.1, 2.0));
    let mut f = NavFilter::new(
        nav,
        ImuErrors::default(),
        Covariance::from_sigmas(layout, &sig),
        p,
    );
    f.gnss_bias = Vector3::new(1.0, -2.0, 0.5);
    let dt = 0.005;
    for k in 1..=36_000 {
        f.propagate(&ImuSample {
            t: k as f64 * dt,
            dt,
            dtheta_b: Vector3::new(0.0, 0.0, 1e-3) * dt,
            dvel_b: Vector3::new(0.0, 0.0, -9.79) * dt,
        });
        if k % 6000 == 0 {
            let t = k as f64 * dt;
            let blk = f.covariance().block3(Block::GnssBias, Block::GnssBias);
            let e = (-2.0 * t / tau).exp();
            for (i, p0) in [0.04, 0.01, 4.0].into_iter().enumerate() {
                let expect = 1.0 + (p0 - 1.0) * e;
                // First-order Φ = 1 − Δt/τ over each 10 ms covariance step: the discrete
                // steady state is 1/(1 − Δt/2τ), 8e-5 above 1.
                assert!(
                    (blk[(i, i)] - expect).abs() < 2e-4 * expect,
                    "t = {t} axis {i}: P = {} vs {expect}",
                    blk[(i, i)]
                );
            }
            assert!(blk[(0, 1)].abs() < 1e-15 && blk[(1, 2)].abs() < 1e-15);
            let decay = (-t / tau).exp();
            assert!(
                (f.gnss_bias - Vector3::new(1.0, -2.0, 0.5) * decay).norm() < 1e-12,
                "{t}: {}",
                f.gnss_bias
            );
        }
    }
    // Off: no block at all.
    assert!(!Layout::for_params(&params()).has(Block::GnssBias));
}

/// After an alignment from one fix the position error is the receiver's correlated
/// error plus the rest: the covariance gets the cross terms and stays positive definite.
#[test]
fn alignment_couples_the_position_to_the_receiver_error() {
    let mut cfg = Config::default();
    cfg.gnss.correlated_fraction = 0.5;
    let p = cfg.params().expect("valid");
    let cov = NavFilter::initial_covariance(
        &p,
        &Vector3::repeat(0.5),
        &Vector3::repeat(0.1),
        &Vector3::repeat(0.01),
    );
    let mut f = NavFilter::new(moving_state(), ImuErrors::default(), cov, p);
    let s = Vector3::new(0.6, 0.6, 1.4);
    f.couple_alignment_to_receiver_error(&s, 0.0);
    let c = f.covariance();
    let gb = c.layout().offset(Block::GnssBias).expect("modelled");
    for i in 0..3 {
        let k = 0.5f64.sqrt() * s[i];
        assert!((c.matrix()[(POS + i, POS + i)] - (0.25 + k * k)).abs() < 1e-12);
        assert!((c.matrix()[(POS + i, gb + i)] + k).abs() < 1e-12);
    }
    assert!(f.check().is_ok(), "{:?}", f.check());
    // Averaged over a window the cross term shrinks (var ḡ ≥ cov² keeps P definite).
    let mut g = f.clone();
    g.couple_alignment_to_receiver_error(&s, 60.0);
    let r = g.covariance().matrix()[(POS, gb)] / f.covariance().matrix()[(POS, gb)];
    assert!((r - (1.0 - (-1f64).exp())).abs() < 1e-12, "{r}");
    assert!(g.check().is_ok());
}
