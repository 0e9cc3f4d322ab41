//! Behaviour of the navigator on bad input: interpolated IMU data, a GNSS jump, the
//! recovery after a run of rejections.

use super::*;
use crate::attitude::Euler;
use crate::config::Config;
use crate::earth::Geodetic;

fn start() -> NavState {
    NavState {
        t: 0.0,
        pos: Geodetic::from_degrees(29.65, -82.32, 30.0),
        v_n: Vector3::new(20.0, 0.0, 0.0),
        q_nb: Euler::new(0.0, 0.0, 0.0).to_quaternion(),
    }
}

/// Straight-line constant-speed increments for `start`, with a deterministic jitter
/// (a real sensor is never exactly linear) unless `linear`.
fn sample(k: usize, linear: bool) -> ImuSample {
    let dt = 0.005;
    let p = start().pos;
    let w = crate::earth::omega_ie_n(p.lat) + crate::earth::omega_en_n(&p, &start().v_n);
    let f = -crate::earth::gravity_n(&p);
    let jitter = if linear {
        0.0
    } else {
        ((k * 7919) % 13) as f64 * 1e-7 - 6e-7
    };
    ImuSample {
        t: (k + 1) as f64 * dt,
        dt,
        dtheta_b: (w + Vector3::repeat(jitter)) * dt,
        dvel_b: (f + Vector3::repeat(10.0 * jitter)) * dt,
    }
}

/// Feeds the straight-line samples up to time `t` (`k`: the next sample's index).
fn run_imu_to(nav: &mut Navigator, k: &mut usize, t: f64) {
    while sample(*k, false).t <= t + 1e-9 {
        nav.push_imu(&sample(*k, false));
        *k += 1;
    }
}

/// A fix at the solution's antenna (1.5 m above the IMU), `offset_m` north of it,
/// with the given horizontal and vertical 1σ.
fn fix_on_track(nav: &Navigator, offset_m: f64, sigma_h: f64, sigma_v: f64) -> GnssFix {
    let s = nav.solution().expect("navigating").nav;
    let lever_n = s.q_nb * Vector3::new(0.0, 0.0, -1.5);
    GnssFix::position(
        s.t,
        s.pos
            .offset_ned(&(lever_n + Vector3::new(offset_m, 0.0, 0.0))),
        Vector3::new(sigma_h, sigma_h, sigma_v),
    )
}

#[test]
fn exactly_linear_imu_data_is_not_trusted() {
    let params = Config::default().params().expect("defaults");
    let mut nav = Navigator::with_initial_state(params, start());
    for k in 0..200 {
        nav.push_imu(&sample(k, false));
    }
    assert_eq!(nav.stats.imu_untrusted, 0, "noisy data flagged");
    let att_before = nav
        .filter()
        .map(|f| f.sigma().att_ned.z)
        .unwrap_or_default();
    for k in 200..400 {
        nav.push_imu(&sample(k, true));
    }
    // The first SYNTHETIC_RUN + 2 samples establish the run.
    assert_eq!(nav.stats.imu_untrusted, 200 - u64::from(SYNTHETIC_RUN) - 1);
    let att_after = nav
        .filter()
        .map(|f| f.sigma().att_ned.z)
        .unwrap_or_default();
    // About 1 s of untrusted data at UNTRUSTED_RATE_SIGMA: heading σ grows to about
    // that many radians.
    assert!(
        att_after > 0.5 * UNTRUSTED_RATE_SIGMA && att_before < 0.01,
        "σ_yaw {att_before} → {att_after}"
    );
}

#[test]
fn gnss_jump_is_gated_then_recovered_with_inflated_covariance() {
    let params = Config::default().params().expect("defaults");
    let max = params.gnss_max_rejections;
    let mut nav = Navigator::with_initial_state(params, start());
    let mut k = 0;
    let mut run_to = |nav: &mut Navigator, t: f64| run_imu_to(nav, &mut k, t);
    let fix_at = |nav: &Navigator, offset_m: f64| fix_on_track(nav, offset_m, 0.6, 1.0);
    for i in 1..=3 {
        run_to(&mut nav, f64::from(i));
        let f = fix_at(&nav, 0.0);
        nav.push_gnss(&f);
    }
    assert_eq!(nav.stats.gnss_used, 3);
    // The receiver jumps by 30 m and stays there: gated max times, then accepted after
    // the covariance was inflated to match.
    let mut last = None;
    for i in 4..(4 + max + 1) {
        run_to(&mut nav, f64::from(i));
        let f = fix_at(&nav, 30.0);
        nav.push_gnss(&f);
        last = Some(f);
    }
    assert_eq!(nav.stats.gnss_rejected, u64::from(max));
    assert_eq!(nav.stats.gnss_recoveries, 1);
    assert_eq!(nav.stats.gnss_used, 4);
    // With the covariance inflated first, the accepted fix moves the solution most of
    // the way (an uninflated update would have moved it by ~1 m).
    let s = nav.solution().expect("navigating");
    let lever_n = s.nav.q_nb * Vector3::new(0.0, 0.0, -1.5);
    let antenna = s.nav.pos.offset_ned(&lever_n);
    let gap = antenna.ned_from(&last.expect("fixes").pos).norm();
    assert!(gap < 5.0, "solution still {gap} m from the accepted fix");
}

#[test]
fn frozen_scale_factors_keep_the_covariance_healthy() {
    let mut cfg = Config::default();
    cfg.imu.estimate_scale_factors = false;
    let params = cfg.params().expect("valid");
    let mut nav = Navigator::with_initial_state(params, start());
    for k in 0..1000 {
        nav.push_imu(&sample(k, false));
    }
    let f = nav.filter().expect("navigating");
    assert!(f.check().is_ok(), "{:?}", f.check());
    assert_eq!(nav.stats.covariance_faults, 0);
    // Frozen scale factors are not in the state at all.
    assert!(!f.layout().has(crate::filter::Block::GyroScale));
    assert_eq!(f.imu_errors().s_g, Vector3::zeros());
}

#[test]
fn outage_then_recovery_modes_and_a_jumping_fix_is_gated() {
    let params = Config::default().params().expect("defaults");
    let mut nav = Navigator::with_initial_state(params, start());
    let mut k = 0;
    let mut run_to = |nav: &mut Navigator, t: f64| run_imu_to(nav, &mut k, t);
    let fix_at = |nav: &Navigator, offset_m: f64| fix_on_track(nav, offset_m, 0.3, 0.6);
    for i in 1..=3 {
        run_to(&mut nav, f64::from(i));
        nav.push_gnss(&fix_at(&nav, 0.0));
    }
    assert_eq!(nav.mode(), NavMode::GnssAided);
    // 10 s without GNSS: dead reckoning.
    run_to(&mut nav, 13.0);
    assert_eq!(nav.mode(), NavMode::DeadReckoning);
    // GNSS comes back 40 m off (a re-acquiring receiver): refused, still dead reckoning.
    nav.push_gnss(&fix_at(&nav, 40.0));
    assert_eq!(nav.stats.gnss_rejected, 1);
    run_to(&mut nav, 13.5);
    assert_eq!(nav.mode(), NavMode::DeadReckoning);
    // Good fixes: recovery, then after RECOVERY_FIXES of them, GNSS-aided.
    for i in 0..RECOVERY_FIXES {
        run_to(&mut nav, 14.0 + f64::from(i));
        nav.push_gnss(&fix_at(&nav, 0.0));
        run_to(&mut nav, 14.01 + f64::from(i));
        let expect = if i + 1 < RECOVERY_FIXES {
            NavMode::Recovery
        } else {
            NavMode::GnssAided
        };
        assert_eq!(nav.mode(), expect, "after {} good fixes", i + 1);
    }
}

/// Position NEES of a Monte Carlo of GNSS/INS runs on the straight line whose fixes
/// carry the receiver model of `sim::nmea` (per NED axis a white part (1 − c)σ² and a
/// unit Gauss–Markov part scaled by √c·σ, τ = 60 s), c = 0.5; IMU errors drawn from the
/// filter's own model (turn-on biases, white ARW/VRW), initial errors from the initial
/// σ. Returns, per fix epoch after the first minute, the NEES averaged over the runs.
fn correlated_gnss_monte_carlo(
    model_fraction: f64,
    model_tau: f64,
    fix_interval: f64,
    update_interval: f64,
    runs: u64,
) -> Vec<f64> {
    use crate::attitude::quat_from_rotvec;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let (c, tau, duration): (f64, f64, f64) = (0.5, 60.0, 400.0);
    let mut cfg = Config::default();
    cfg.nhc.enabled = false;
    cfg.gnss.correlated_fraction = model_fraction;
    cfg.gnss.correlation_time_s = model_tau;
    cfg.gnss.update_interval_s = update_interval;
    let params = cfg.params().expect("valid");
    let sigma = Vector3::new(0.6, 0.6, 1.0);
    let dt = 0.005;
    let per_fix = (fix_interval / dt).round() as usize;
    let mut sums: Vec<f64> = Vec::new();
    for seed in 0..runs {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1000 + seed);
        let mut n3 = || {
            Vector3::from_fn(|_, _| {
                <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)
            })
        };
        let truth0 = start();
        let mut est0 = truth0;
        est0.pos = truth0
            .pos
            .offset_ned(&n3().component_mul(&params.init_sigma_pos));
        est0.v_n += n3().component_mul(&params.init_sigma_vel);
        est0.q_nb = quat_from_rotvec(&n3().component_mul(&params.init_sigma_att)) * truth0.q_nb;
        let b_g = n3() * params.gyro_bias_sigma;
        let b_a = n3() * params.accel_bias_sigma;
        let mut nav = Navigator::with_initial_state(params.clone(), est0);
        let mut truth = crate::ins::Strapdown::new(truth0);
        let mut g = n3();
        let phi = (-fix_interval / tau).exp();
        let mut epoch = 0;
        let steps = (duration / dt) as usize;
        for k in 0..steps {
            let perfect = sample(k, true);
            truth.step(&perfect);
            let noisy = ImuSample {
                dtheta_b: perfect.dtheta_b + b_g * dt + n3() * (params.arw * dt.sqrt()),
                dvel_b: perfect.dvel_b + b_a * dt + n3() * (params.vrw * dt.sqrt()),
                ..perfect
            };
            nav.push_imu(&noisy);
            if (k + 1) % per_fix != 0 {
                continue;
            }
            g = g * phi + n3() * (1.0 - phi * phi).sqrt();
            let err = (n3() * (1.0 - c).sqrt() + g * c.sqrt()).component_mul(&sigma);
            let t = truth.nav().t;
            nav.push_gnss(&GnssFix::position(
                t,
                truth.nav().pos.offset_ned(&err),
                sigma,
            ));
            if t < 60.0 || (k + 1) % (per_fix * (1.0 / fix_interval).round() as usize) != 0 {
                continue;
            }
            let s = nav.solution().expect("navigating");
            let e = s.nav.pos.ned_from(&truth.nav().pos);
            let nees = e.dot(&(s.pos_cov_ned.try_inverse().expect("P definite") * e));
            if sums.len() <= epoch {
                sums.push(0.0);
            }
            sums[epoch] += nees;
            epoch += 1;
        }
        assert_eq!(nav.stats.covariance_faults, 0);
    }
    sums.iter().map(|s| s / runs as f64).collect()
}

/// Share of epochs whose run-averaged NEES is inside the 95 % band of χ²(3R)/R, and the
/// mean over the epochs.
fn nees_summary(avg: &[f64], runs: u64) -> (f64, f64, (f64, f64)) {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    let dof = 3.0 * runs as f64;
    let chi = ChiSquared::new(dof).expect("dof");
    let band = (
        chi.inverse_cdf(0.025) / runs as f64,
        chi.inverse_cdf(0.975) / runs as f64,
    );
    let inside = avg
        .iter()
        .filter(|v| **v >= band.0 && **v <= band.1)
        .count();
    let mean = avg.iter().sum::<f64>() / avg.len() as f64;
    (inside as f64 / avg.len() as f64, mean, band)
}

/// With half the receiver's error variance correlated over 60 s, a filter that treats
/// it as white is overconfident (its NEES far above 3); with the `GNSS_BIAS` states it
/// is consistent, at 1 fix/s and with every fix of a 10 Hz receiver.
#[test]
fn correlated_receiver_error_states_make_the_position_nees_consistent() {
    let runs = 12;
    let off = nees_summary(
        &correlated_gnss_monte_carlo(0.0, 60.0, 1.0, 0.95, runs),
        runs,
    );
    let on = nees_summary(
        &correlated_gnss_monte_carlo(0.5, 60.0, 1.0, 0.95, runs),
        runs,
    );
    let on10 = nees_summary(
        &correlated_gnss_monte_carlo(0.5, 60.0, 0.1, 0.0, runs),
        runs,
    );
    eprintln!(
        "position NEES over {runs} runs (band {:.2}–{:.2}): white model mean {:.2} ({:.0} % in band); \
         GM states 1 Hz mean {:.2} ({:.0} %); GM states 10 Hz mean {:.2} ({:.0} %)",
        on.2.0,
        on.2.1,
        off.1,
        off.0 * 100.0,
        on.1,
        on.0 * 100.0,
        on10.1,
        on10.0 * 100.0
    );
    assert!(off.1 > 2.0 * off.2.1 && off.0 < 0.2, "white model: {off:?}");
    for (name, r) in [("1 Hz", on), ("10 Hz", on10)] {
        assert!(
            r.0 >= 0.8 && (2.4..=3.6).contains(&r.1),
            "GM states {name}: {r:?}"
        );
    }
}
