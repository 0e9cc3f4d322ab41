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
    // About 1 s of untrusted data at 0.1 rad/s: heading σ grows to ~0.1 rad.
    assert!(
        att_after > 0.05 && att_before < 0.01,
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
    // The frozen states neither move nor gain variance.
    assert!(f.covariance().sigma3(crate::filter::layout::SG).max() <= 1e-9 + 1e-15);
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
