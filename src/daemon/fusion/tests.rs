//! The buffered-state fusion against the offline pass over time-sorted data.

use super::*;
use crate::app::replay::{ReplayOptions, replay};
use crate::app::simulate::{SimOptions, installation_config, simulate};
use crate::fusion::Solution;
use crate::sim::Route;

/// 150 s of highway-a (60 s static alignment, then driving), its IMU and GNSS.
fn run() -> (Vec<ImuSample>, Vec<GnssFix>, FilterParams) {
    run_at(1.0)
}

/// As [`run`], with GNSS fixes at `gnss_hz`.
fn run_at(gnss_hz: f64) -> (Vec<ImuSample>, Vec<GnssFix>, FilterParams) {
    let route = Route::shipped("highway-a").unwrap().unwrap();
    let mut opts = SimOptions::default();
    opts.gnss.rate_hz = gnss_hz;
    let sim = simulate(&route, &opts).unwrap();
    let end = sim.imu[0].t + 150.0;
    let imu: Vec<_> = sim.imu.iter().copied().filter(|s| s.t <= end).collect();
    let gnss: Vec<_> = sim.gnss.iter().copied().filter(|f| f.t <= end).collect();
    let params = installation_config(&sim).params().unwrap();
    (imu, gnss, params)
}

fn ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

/// Bus messages in arrival order: IMU 1 ms after its epoch, each fix `latency(k)`
/// after its time of validity.
fn messages(
    imu: &[ImuSample],
    gnss: &[GnssFix],
    latency: impl Fn(usize) -> f64,
) -> Vec<(i64, Result<ImuMsg, GnssMsg>)> {
    let mut out: Vec<(i64, Result<ImuMsg, GnssMsg>)> = Vec::new();
    for (k, s) in imu.iter().enumerate() {
        let a = ns(s.t + 1e-3);
        out.push((
            a,
            Ok(ImuMsg {
                seq: k as u64,
                arrival_ns: a,
                t: s.t,
                dt: s.dt,
                dtheta: s.dtheta_b.into(),
                dvel: s.dvel_b.into(),
                ..Default::default()
            }),
        ));
    }
    for (k, f) in gnss.iter().enumerate() {
        let a = ns(f.t + latency(k));
        let mut m = GnssMsg::from_fix(f, 2390);
        m.seq = k as u64;
        m.arrival_ns = a;
        out.push((a, Err(m)));
    }
    out.sort_by_key(|(a, _)| *a);
    out
}

fn offline(imu: &[ImuSample], gnss: &[GnssFix], params: &FilterParams) -> Vec<Solution> {
    let mut sols = Vec::new();
    replay(imu, gnss, params, &ReplayOptions::default(), |s| {
        sols.push(*s);
        Ok(())
    })
    .unwrap();
    sols
}

fn same(a: &NavMsg, b: &Solution) -> bool {
    a.t.to_bits() == b.nav.t.to_bits()
        && a.lat.to_bits() == b.nav.pos.lat.to_bits()
        && a.lon.to_bits() == b.nav.pos.lon.to_bits()
        && a.h.to_bits() == b.nav.pos.h.to_bits()
        && a.v_n == <[f64; 3]>::from(b.nav.v_n)
        && a.pos_cov_ned[0].to_bits() == b.pos_cov_ned[(0, 0)].to_bits()
}

/// 80–330 ms latency: up to 66 IMU epochs behind.
fn nmea_latency(k: usize) -> f64 {
    0.08 + 0.25 * ((k * 37) % 11) as f64 / 10.0
}

#[test]
fn late_fixes_reach_the_offline_state_bit_for_bit() {
    let (imu, gnss, params) = run();
    let fusion = check_against_offline(&imu, &gnss, &params, nmea_latency);
    assert!(
        fusion.stats.late_applied as usize >= gnss.len() - 2,
        "every fix arrived after its epoch had been integrated: {} of {}",
        fusion.stats.late_applied,
        gnss.len()
    );
}

#[test]
fn late_fixes_at_10_hz_skip_the_rollback_for_decimated_ones_and_stay_exact() {
    let (imu, gnss, params) = run_at(10.0);
    assert!(params.gnss_update_interval > 0.5);
    // 20–90 ms latency, below the 100 ms spacing, so that some epochs have no fix in
    // flight to compare with the offline pass; still 4–18 epochs behind.
    let latency = |k: usize| 0.02 + 0.07 * ((k * 37) % 11) as f64 / 10.0;
    let fusion = check_against_offline(&imu, &gnss, &params, latency);
    let (applied, decimated) = (fusion.stats.late_applied, fusion.stats.late_decimated);
    // Once aligned, one fix in ten is used and rolled back for.
    assert!(
        decimated > 7 * applied,
        "{applied} applied, {decimated} decimated"
    );
    assert!(applied > 0);
}

/// Runs `Fusion` on the messages in arrival order and checks every epoch with no fix
/// in flight against the offline pass, bit for bit, and the counters at the end.
fn check_against_offline(
    imu: &[ImuSample],
    gnss: &[GnssFix],
    params: &FilterParams,
    latency: impl Fn(usize) -> f64 + Copy,
) -> Fusion {
    let reference = offline(imu, gnss, params);
    let msgs = messages(imu, gnss, latency);
    let mut fusion = Fusion::new(params.clone(), FusionConfig::default());
    let mut out = Vec::new();
    for (_, m) in &msgs {
        match m {
            Ok(i) => out.extend(fusion.on_imu(i)),
            Err(g) => fusion.on_gnss(g),
        }
    }
    assert_eq!(fusion.stats.late_dropped, 0);
    // A solution for every epoch once aligned. Alignment that waits for a fix comes
    // up to one fix latency later in real time than offline.
    let skip = reference
        .iter()
        .position(|r| r.nav.t.to_bits() == out[0].t.to_bits())
        .expect("the first real-time epoch is an offline epoch");
    assert!(
        skip <= 70,
        "real time aligned {skip} epochs after the offline pass"
    );
    let reference = &reference[skip..];
    assert_eq!(out.len(), reference.len());
    // Epochs with no fix in flight (every fix up to the epoch has arrived) are the
    // offline ones exactly; the others lack only the fixes not yet received.
    let mut checked = 0;
    let mut differ_in_flight = 0;
    for (a, b) in out.iter().zip(reference) {
        assert_eq!(a.t.to_bits(), b.nav.t.to_bits());
        let in_flight = gnss
            .iter()
            .enumerate()
            .any(|(k, f)| f.t <= a.t && ns(f.t + latency(k)) >= a.imu_arrival_ns);
        if in_flight {
            differ_in_flight += usize::from(!same(a, b));
        } else {
            assert!(same(a, b), "epoch {} differs from the offline pass", a.t);
            checked += 1;
        }
    }
    assert!(checked > out.len() / 3, "{checked} of {}", out.len());
    assert!(
        differ_in_flight > 0,
        "fixes in flight do change the real-time solution"
    );
    // The navigator's counters are the offline pass's.
    let last_arrival = ns(imu[imu.len() - 1].t + 1e-3);
    let received: Vec<_> = (0..gnss.len())
        .filter(|&k| ns(gnss[k].t + latency(k)) < last_arrival)
        .map(|k| gnss[k])
        .collect();
    let offline_stats = replay(
        imu,
        &received,
        params,
        &ReplayOptions::default(),
        |_| Ok(()),
    )
    .unwrap()
    .stats;
    assert_eq!(fusion.nav_stats(), &offline_stats);
    fusion
}

#[test]
fn fixes_older_than_the_history_are_dropped_and_counted() {
    let (imu, gnss, params) = run();
    let imu = &imu[..imu.len() / 2];
    let gnss: Vec<_> = gnss
        .iter()
        .copied()
        .filter(|f| f.t < imu[imu.len() - 1].t)
        .collect();
    let msgs = messages(imu, &gnss, |_| 1.5);
    let mut fusion = Fusion::new(params, FusionConfig::default());
    for (_, m) in &msgs {
        match m {
            Ok(i) => {
                fusion.on_imu(i);
            }
            Err(g) => fusion.on_gnss(g),
        }
    }
    assert_eq!(fusion.stats.late_applied, 0);
    assert!(fusion.stats.late_dropped as usize >= gnss.len() - 2);
}

#[test]
fn duplicate_backward_and_non_finite_imu_is_refused() {
    let (imu, _, params) = run();
    let mut fusion = Fusion::new(params, FusionConfig::default());
    let msgs = messages(&imu[..100], &[], |_| 0.0);
    for (_, m) in &msgs {
        if let Ok(i) = m {
            fusion.on_imu(i);
            fusion.on_imu(i); // duplicate
        }
    }
    let Ok(mut bad) = msgs[50].1 else {
        unreachable!()
    };
    fusion.on_imu(&bad); // backwards
    bad.t = imu[100].t;
    bad.dvel[0] = f64::NAN;
    fusion.on_imu(&bad);
    assert_eq!(fusion.stats.imu_refused, 100 + 2);
    assert_eq!(fusion.navigator().stats.imu_samples, 100);
}

#[test]
fn a_gap_in_the_imu_stream_is_bridged_and_counted() {
    let (mut imu, gnss, params) = run();
    let mut fusion = Fusion::new(params, FusionConfig::default());
    // Once aligned and moving, 50 ms missing with no loss reported by the
    // link (its clock restarted).
    imu.truncate(18_000);
    imu.drain(16_000..16_010);
    let gnss: Vec<_> = gnss
        .into_iter()
        .filter(|f| f.t < imu[imu.len() - 1].t)
        .collect();
    let msgs = messages(&imu, &gnss, |_| 0.1);
    for (_, m) in &msgs {
        match m {
            Ok(i) => {
                fusion.on_imu(i);
            }
            Err(g) => fusion.on_gnss(g),
        }
    }
    assert_eq!(fusion.stats.imu_missed, 10);
    assert_eq!(fusion.navigator().stats.imu_gaps, 1);
}
