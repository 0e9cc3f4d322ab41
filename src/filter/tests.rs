//! The linearised models are checked against the non-linear ones they approximate:
//! perturb the nominal state by each error state in turn, run the full mechanization
//! (or measurement function), and compare with Φ (or H) column by column.

use super::layout::*;
use super::measurements;
use super::process::error_dynamics;
use super::*;
use crate::attitude::{Euler, rotvec_from_quat};
use crate::config::Config;
use crate::earth::Geodetic;
use crate::ins::{ImuSample, NavState, Strapdown};
use nalgebra::{SMatrix, Vector2, Vector3};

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

/// The estimated state that differs from `truth` by the error `dx` (estimated − true).
fn perturb(truth: &NavState, dx: &StateVector) -> (NavState, ImuErrors) {
    let mut nav = *truth;
    nav.pos = truth.pos.offset_ned(&dx.fixed_rows::<3>(POS).into_owned());
    nav.v_n += dx.fixed_rows::<3>(VEL);
    nav.q_nb =
        crate::attitude::quat_from_rotvec(&(-dx.fixed_rows::<3>(ATT).into_owned())) * truth.q_nb;
    let e = ImuErrors {
        b_g: dx.fixed_rows::<3>(BG).into_owned(),
        b_a: dx.fixed_rows::<3>(BA).into_owned(),
        s_g: dx.fixed_rows::<3>(SG).into_owned(),
        s_a: dx.fixed_rows::<3>(SA).into_owned(),
    };
    (nav, e)
}

/// Navigation error (estimated − true) of `est` against `truth`.
fn nav_error(est: &NavState, truth: &NavState) -> [Vector3<f64>; 3] {
    [
        est.pos.ned_from(&truth.pos),
        est.v_n - truth.v_n,
        -rotvec_from_quat(&(est.q_nb * truth.q_nb.inverse())),
    ]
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
    // 400 Hz keeps the O(dt) discretisation of the comparison below the tolerance.
    let dt = 0.0025;
    let imu = samples(400, dt);
    let truth0 = moving_state();

    // Nominal run and the product of the discrete transitions along it.
    let mut ins = Strapdown::new(truth0);
    let mut phi = StateMatrix::identity();
    for s in &imu {
        ins.step(s);
        let (w_b, f_b) = (s.rate_b(), s.specific_force_b());
        // Second-order transition so the check is on F, not on the first-order
        // discretisation the filter uses (0.5 % at this rate, far below the noise).
        let fdt = error_dynamics(ins.nav(), &w_b, &f_b, &p).to_dense() * dt;
        phi = (StateMatrix::identity() + fdt + fdt * fdt * 0.5) * phi;
    }
    let truth_t = *ins.nav();

    // Large enough that position round-off (1e-8 m) stays below 0.1 % of each effect.
    let scales = [1.0, 0.05, 1e-4, 5e-5, 1e-3, 1e-3, 1e-3];
    for i in 0..NAV_IMU {
        let eps = scales[i / 3];
        let mut dx = StateVector::zeros();
        dx[i] = eps;
        let (nav0, errs) = perturb(&truth0, &dx);
        let mut est = Strapdown::new(nav0);
        let mut e = errs;
        for s in &imu {
            est.step(&e.correct(s));
            e.b_g *= (-dt / p.gyro_bias_tau).exp();
            e.b_a *= (-dt / p.accel_bias_tau).exp();
            e.s_g *= (-dt / p.scale_tau).exp();
            e.s_a *= (-dt / p.scale_tau).exp();
        }
        let [dr, dv, dphi] = nav_error(est.nav(), &truth_t);
        let mut numeric = StateVector::zeros();
        numeric.fixed_rows_mut::<3>(POS).copy_from(&dr);
        numeric.fixed_rows_mut::<3>(VEL).copy_from(&dv);
        numeric.fixed_rows_mut::<3>(ATT).copy_from(&dphi);
        numeric.fixed_rows_mut::<3>(BG).copy_from(&e.b_g);
        numeric.fixed_rows_mut::<3>(BA).copy_from(&e.b_a);
        numeric.fixed_rows_mut::<3>(SG).copy_from(&e.s_g);
        numeric.fixed_rows_mut::<3>(SA).copy_from(&e.s_a);
        let linear = phi.column(i) * eps;
        // Compare each block relative to its own magnitude in the linear prediction.
        for (b, block) in BLOCK_NAMES.iter().enumerate() {
            let (nb, lb) = (
                numeric.fixed_rows::<3>(3 * b),
                linear.fixed_rows::<3>(3 * b),
            );
            let tol = 3e-3 * lb.norm() + 1e-9 * eps.max(1e-6) + 1e-12;
            assert!(
                (nb - lb).norm() <= tol,
                "state {i} ({}) → block {}: numeric {} vs linear {}",
                BLOCK_NAMES[i / 3],
                block,
                nb.transpose(),
                lb.transpose()
            );
        }
    }
}

/// H of a measurement function checked by central differences on the error state.
fn check_jacobian<const M: usize>(
    name: &str,
    truth: &NavState,
    eval: impl Fn(&NavState, &ImuErrors) -> SMatrix<f64, M, 1>,
    h: &SMatrix<f64, M, N>,
) {
    let scales = [0.5, 0.05, 1e-4, 1e-5, 1e-3, 1e-4, 1e-4];
    for i in 0..NAV_IMU {
        let eps = scales[i / 3];
        let mut dx = StateVector::zeros();
        dx[i] = eps;
        let (np, ep) = perturb(truth, &dx);
        dx[i] = -eps;
        let (nm, em) = perturb(truth, &dx);
        let num = (eval(&np, &ep) - eval(&nm, &em)) / (2.0 * eps);
        let col = h.column(i);
        assert!(
            (num - col).norm() <= 1e-4 * col.norm() + 1e-7,
            "{name}: column {i} numeric {} vs H {}",
            num.transpose(),
            col.transpose()
        );
    }
}

#[test]
fn measurement_jacobians_match_finite_differences() {
    let truth = moving_state();
    let lever = Vector3::new(0.8, -0.3, -1.6);
    let w_b = Vector3::new(0.01, -0.02, 0.2);
    let fix = crate::measurement::GnssFix {
        v_n: Some(Vector3::zeros()),
        ..crate::measurement::GnssFix::position(0.0, truth.pos, Vector3::repeat(0.5))
    };
    let floor = Vector3::zeros();

    let m = measurements::gnss_position(&truth, &lever, &fix, &floor, None);
    check_jacobian(
        "gnss position",
        &truth,
        |n, _| measurements::gnss_position(n, &lever, &fix, &floor, None).dz,
        &m.h,
    );
    assert_eq!(m.h.fixed_columns::<3>(GNSS_BIAS).norm(), 0.0);

    // With the receiver's correlated error modelled: the same navigation columns, and
    // the `GNSS_BIAS` columns against central differences in ĝ (δg = ĝ − g).
    let fix_gm = crate::measurement::GnssFix::position(
        0.0,
        truth.pos.offset_ned(&Vector3::new(0.4, -0.2, 0.7)),
        Vector3::new(0.6, 0.5, 1.4),
    );
    let g0 = Vector3::new(0.3, -1.1, 0.8);
    let model = |g_hat: Vector3<f64>| measurements::GnssCorrelatedError {
        fraction: 0.5,
        g_hat,
    };
    let m = measurements::gnss_position(&truth, &lever, &fix_gm, &floor, Some(&model(g0)));
    check_jacobian(
        "gnss position (correlated)",
        &truth,
        |n, _| measurements::gnss_position(n, &lever, &fix_gm, &floor, Some(&model(g0))).dz,
        &m.h,
    );
    for i in 0..3 {
        let eps = 1e-3;
        let mut d = Vector3::zeros();
        d[i] = eps;
        let dz = |g: Vector3<f64>| {
            measurements::gnss_position(&truth, &lever, &fix_gm, &floor, Some(&model(g))).dz
        };
        let num = (dz(g0 + d) - dz(g0 - d)) / (2.0 * eps);
        let col = m.h.column(GNSS_BIAS + i);
        assert!(
            (num - col).norm() <= 1e-9 * col.norm() + 1e-12,
            "gnss position: GNSS_BIAS column {i} numeric {} vs H {}",
            num.transpose(),
            col.transpose()
        );
        // √c·σ on its own axis: 0.5^½ · (0.6, 0.5, 1.4).
        assert!((col[i] - 0.5f64.sqrt() * fix_gm.sigma_ned[i]).abs() < 1e-12);
    }
    // The white part carries (1 − c) of the reported variance.
    assert!((m.r[(2, 2)] - 0.5 * 1.4 * 1.4).abs() < 1e-12);
    // Every other column of H is untouched by the model.
    let white = measurements::gnss_position(&truth, &lever, &fix_gm, &floor, None);
    let mut h_rest = m.h;
    h_rest.fixed_columns_mut::<3>(GNSS_BIAS).fill(0.0);
    assert_eq!(h_rest, white.h);

    // The models neglect the gyro scale factor in the lever-arm rotation terms
    // (ω ≈ 0.2 rad/s, s ≈ 1e-4: below 1e-5 m/s), so the non-linear side sees only biases.
    let corrected_rate = |e: &ImuErrors| w_b - e.b_g;
    let m = measurements::gnss_velocity(&truth, &w_b, &lever, &fix).expect("has velocity");
    check_jacobian(
        "gnss velocity",
        &truth,
        |n, e| {
            measurements::gnss_velocity(n, &corrected_rate(e), &lever, &fix)
                .map(|m| m.dz)
                .unwrap_or_default()
        },
        &m.h,
    );

    let nhc_lever = Vector3::new(-1.2, 0.0, 1.0);
    let sigma = Vector2::new(0.1, 0.1);
    let m = measurements::non_holonomic(&truth, &w_b, &nhc_lever, &sigma);
    check_jacobian(
        "non-holonomic",
        &truth,
        |n, e| measurements::non_holonomic(n, &corrected_rate(e), &nhc_lever, &sigma).dz,
        &m.h,
    );

    let m = measurements::zero_velocity(&truth, 0.01);
    check_jacobian(
        "zupt",
        &truth,
        |n, _| measurements::zero_velocity(n, 0.01).dz,
        &m.h,
    );
}

#[test]
fn feedback_removes_the_estimated_error() {
    let p = params();
    let truth = moving_state();
    let mut dx = StateVector::zeros();
    for i in 0..NAV_IMU {
        dx[i] = [0.3, 0.02, 2e-4, 1e-6, 1e-4, 2e-5, 3e-5][i / 3] * (1.0 + i as f64 * 0.1);
    }
    let (est, errs) = perturb(&truth, &dx);
    let cov = NavFilter::initial_covariance(
        &p,
        &Vector3::repeat(1.0),
        &Vector3::repeat(0.1),
        &Vector3::repeat(0.01),
    );
    let mut f = NavFilter::new(est, errs, cov, p);
    f.feed_back(&dx);
    let [dr, dv, dphi] = nav_error(f.nav(), &truth);
    assert!(dr.norm() < 1e-6, "{dr}");
    assert!(dv.norm() < 1e-12);
    assert!(dphi.norm() < 1e-10, "{dphi}");
    assert!(f.imu_errors().b_g.norm() < 1e-18 && f.imu_errors().s_a.norm() < 1e-18);
}

#[test]
fn chi2_gates_are_the_textbook_quantiles() {
    assert!((measurements::chi2_gate(1, 0.99) - 6.635).abs() < 1e-3);
    assert!((measurements::chi2_gate(2, 0.95) - 5.991).abs() < 1e-3);
    assert!((measurements::chi2_gate(3, 0.9999) - 21.108).abs() < 1e-3);
}

/// The clone and current states of a vehicle that drove `d_n` with a turn between two
/// camera frames, both perturbed by `dx` (all states; the clone's velocity and rate
/// have no error states and stay as they are).
fn perturbed_pair(
    clone_truth: &PoseClone,
    truth: &NavState,
    dx: &StateVector,
) -> (PoseClone, NavState, ImuErrors, f64) {
    let (nav, e) = perturb(truth, dx);
    let clone = PoseClone {
        pos: clone_truth
            .pos
            .offset_ned(&dx.fixed_rows::<3>(CLONE_POS).into_owned()),
        q_nb: crate::attitude::quat_from_rotvec(&(-dx.fixed_rows::<3>(CLONE_ATT).into_owned()))
            * clone_truth.q_nb,
        ..*clone_truth
    };
    (clone, nav, e, dx[DMI_SCALE])
}

/// The camera calibration that differs from `truth` by the error `dx`
/// (`C_bc(est) = Exp(−ψ) C_bc`, lever and time offset estimated − true).
fn perturbed_camera(
    truth: &measurements::CameraExtrinsics,
    dx: &StateVector,
) -> measurements::CameraExtrinsics {
    let psi: Vector3<f64> = dx.fixed_rows::<3>(CAM_ATT).into_owned();
    measurements::CameraExtrinsics {
        c_bc: crate::attitude::quat_from_rotvec(&(-psi))
            .to_rotation_matrix()
            .into_inner()
            * truth.c_bc,
        lever_b: truth.lever_b + dx.fixed_rows::<3>(CAM_LEVER),
        time_offset: truth.time_offset + dx[CAM_DT],
    }
}

/// Every column of `h` (all states, clones and the DMI scale included) against
/// central differences of `eval`.
fn check_full_jacobian<const M: usize>(
    name: &str,
    eval: impl Fn(&StateVector) -> SMatrix<f64, M, 1>,
    h: &SMatrix<f64, M, N>,
) {
    let scales = [0.05, 0.01, 1e-5, 1e-6, 1e-4, 1e-5, 1e-5];
    for i in 0..N {
        let eps = match i {
            DMI_SCALE => 1e-5,
            CAM_ATT..CAM_LEVER => 1e-5,
            CAM_LEVER..CAM_DT => 1e-3,
            CAM_DT => 1e-4,
            GNSS_BIAS..CLONE_POS => 1e-3,
            CLONE_POS..CLONE_ATT => 0.05,
            CLONE_ATT.. => 1e-5,
            _ => scales[i / 3],
        };
        let mut dx = StateVector::zeros();
        dx[i] = eps;
        let fp = eval(&dx);
        dx[i] = -eps;
        let fm = eval(&dx);
        let num = (fp - fm) / (2.0 * eps);
        let col = h.column(i);
        assert!(
            (num - col).norm() <= 2e-4 * col.norm().max(num.norm()) + 1e-7,
            "{name}: column {i} numeric {} vs H {}",
            num.transpose(),
            col.transpose()
        );
    }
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
    let mount = crate::sim::camera::CameraMount::from_table8(
        1.9f64.to_radians(),
        -0.6f64.to_radians(),
        4.7f64.to_radians(),
        Vector3::new(1.6, 0.3, -1.2),
    );
    measurements::CameraExtrinsics {
        c_bc: mount.c_bc,
        lever_b: mount.lever_b,
        time_offset: 0.0,
    }
}

/// Frame 0 of the Jacobian tests: 0.33 s before `moving_state`, 7 m back along the
/// track, heading 1.5° less, turning and pitching.
fn clone_of_moving_state() -> PoseClone {
    let truth = moving_state();
    PoseClone {
        t: -0.33,
        pos: truth.pos.offset_ned(&Vector3::new(-4.0, 5.7, -0.1)),
        q_nb: Euler::from_degrees(2.2, -3.1, 299.5).to_quaternion(),
        v_n: Vector3::new(19.0, -12.5, 0.3),
        w_ib_b: Vector3::new(0.01, -0.03, 0.08),
    }
}

#[test]
fn vision_relative_pose_jacobian_matches_finite_differences() {
    let truth = moving_state();
    let w1 = Vector3::new(-0.02, 0.015, 0.12);
    let now_truth = PoseClone::of(&truth, &w1);
    let clone_truth = clone_of_moving_state();
    // A camera 12 ms late, so that the time-offset terms are exercised.
    let cam = measurements::CameraExtrinsics {
        time_offset: 0.012,
        ..camera()
    };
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
    let measure = |c: &PoseClone, n: &NavState, cam: &measurements::CameraExtrinsics, est| {
        measurements::vision_relative_pose(
            c,
            &PoseClone::of(n, &w1),
            cam,
            &rel,
            &noise(1e-2, 0.5),
            est,
        )
        .expect("baseline is long enough")
    };
    let m = measure(&clone_truth, &truth, &cam, true);
    check_full_jacobian(
        "vision relative pose",
        |dx| {
            let (c, n, _, _) = perturbed_pair(&clone_truth, &truth, dx);
            measure(&c, &n, &perturbed_camera(&cam, dx), true).dz
        },
        &m.h,
    );
    // Without the camera states: the same model, their columns empty.
    let fixed = measure(&clone_truth, &truth, &cam, false);
    assert_eq!(fixed.dz, m.dz);
    for i in 0..N {
        if (CAM_ATT..CLONE_POS).contains(&i) {
            assert!(fixed.h.column(i).iter().all(|v| *v == 0.0), "column {i}");
        } else {
            assert_eq!(fixed.h.column(i), m.h.column(i), "column {i}");
        }
    }
    // The rotation-only model is the first three rows.
    let rot = measurements::vision_rotation(&clone_truth, &now_truth, &cam, &rel, 1e-4, true);
    assert_eq!(rot.h, m.h.fixed_rows::<3>(0).into_owned());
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
    let clone = clone_of_moving_state();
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

#[test]
fn dmi_distance_jacobian_matches_finite_differences() {
    let truth = moving_state();
    let w_b = Vector3::new(0.01, -0.02, 0.2);
    let lever = Vector3::new(-1.2, -0.8, 1.0);
    let dt = 0.2;
    let raw = 4.7;
    let inc = |ins: f64, k_hat: f64| measurements::DmiIncrement {
        ins_distance: ins,
        raw_distance: raw,
        k_hat,
        dt,
        sigma: 0.01,
    };
    let m = measurements::dmi_distance(&truth, &w_b, &lever, &inc(4.71, 0.001));
    assert!((m.dz[0] - (4.71 - raw * 1.001)).abs() < 1e-12);
    check_full_jacobian(
        "dmi distance",
        |dx| {
            let (_, n, e, k_err) = perturbed_pair(&PoseClone::of(&truth, &w_b), &truth, dx);
            // The INS distance over the span from the (perturbed) forward speed; the
            // DMI's own estimate of k is the truth (0.001) plus its error.
            let ins = dt * measurements::dmi_forward_speed(&n, &(w_b - e.b_g), &lever);
            measurements::dmi_distance(&n, &w_b, &lever, &inc(ins, 0.001 + k_err)).dz
        },
        &m.h,
    );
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
/// estimate ĝ decays as e^{−t/τ}; with the model off the block does not move.
#[test]
fn receiver_error_variance_follows_the_gauss_markov_solution() {
    let mut cfg = Config::default();
    cfg.gnss.correlated_fraction = 0.5;
    cfg.gnss.correlation_time_s = 60.0;
    let p = cfg.params().expect("valid");
    let tau = 60.0;
    let nav = moving_state();
    let run = |p: crate::config::FilterParams, p0: f64| {
        let mut sig = StateVector::from_element(1e-3);
        sig.fixed_rows_mut::<3>(POS).fill(1.0);
        sig.fixed_rows_mut::<3>(GNSS_BIAS)
            .copy_from(&Vector3::new(p0.sqrt(), 0.1, 2.0));
        let mut f = NavFilter::new(nav, ImuErrors::default(), Covariance::from_sigmas(&sig), p);
        f.gnss_bias = Vector3::new(1.0, -2.0, 0.5);
        let dt = 0.005;
        let mut out = Vec::new();
        for k in 1..=36_000 {
            f.propagate(&ImuSample {
                t: k as f64 * dt,
                dt,
                dtheta_b: Vector3::new(0.0, 0.0, 1e-3) * dt,
                dvel_b: Vector3::new(0.0, 0.0, -9.79) * dt,
            });
            if k % 6000 == 0 {
                out.push((
                    k as f64 * dt,
                    f.covariance().block3(GNSS_BIAS, GNSS_BIAS),
                    f.gnss_bias,
                ));
            }
        }
        out
    };
    for (t, blk, g) in run(p.clone(), 0.04) {
        let e = (-2.0 * t / tau).exp();
        for (i, p0) in [0.04, 0.01, 4.0].into_iter().enumerate() {
            let expect = 1.0 + (p0 - 1.0) * e;
            // First-order Φ = 1 − dt/τ: the discrete steady state is 1/(1 − dt/2τ).
            assert!(
                (blk[(i, i)] - expect).abs() < 1e-4 * expect,
                "t = {t} axis {i}: P = {} vs {expect}",
                blk[(i, i)]
            );
        }
        assert!(blk[(0, 1)].abs() < 1e-15 && blk[(1, 2)].abs() < 1e-15);
        let decay = (-t / tau).exp();
        assert!(
            (g - Vector3::new(1.0, -2.0, 0.5) * decay).norm() < 1e-12,
            "{t}: {g}"
        );
    }
    // Off: no dynamics, no noise, the estimate stays.
    for (_, blk, g) in run(params(), 0.04) {
        assert_eq!(
            blk.diagonal(),
            Vector3::new(0.04f64, 0.01, 4.0).map(|v| v.sqrt().powi(2))
        );
        assert_eq!(g, Vector3::new(1.0, -2.0, 0.5));
    }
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
    for i in 0..3 {
        let k = 0.5f64.sqrt() * s[i];
        assert!((c.matrix()[(POS + i, POS + i)] - (0.25 + k * k)).abs() < 1e-12);
        assert!((c.matrix()[(POS + i, GNSS_BIAS + i)] + k).abs() < 1e-12);
    }
    assert!(f.check().is_ok(), "{:?}", f.check());
    // Averaged over a window the cross term shrinks (var ḡ ≥ cov² keeps P definite).
    let mut g = f.clone();
    g.couple_alignment_to_receiver_error(&s, 60.0);
    let r = g.covariance().matrix()[(POS, GNSS_BIAS)] / f.covariance().matrix()[(POS, GNSS_BIAS)];
    assert!((r - (1.0 - (-1f64).exp())).abs() < 1e-12, "{r}");
    assert!(g.check().is_ok());
}
