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
    // Before the alignment every fix is taken (the static alignment averages them);
    // once aligned, one fix in ten is used and rolled back for.
    let before = fusion.nav_stats().gnss_before_alignment;
    assert!(
        decimated > 7 * (applied - before.min(applied)),
        "{applied} applied ({before} before the alignment), {decimated} decimated"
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
    let cfg = FusionConfig {
        history_s: 1.0,
        ..FusionConfig::default()
    };
    let mut fusion = Fusion::new(params, cfg);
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

// ---- DMI, camera epochs and relative poses -------------------------------------

use crate::bus::{DmiMsg, RelPoseMsg, rel_status};
use crate::filter::measurements::RelativePose;
use crate::fusion::DmiReading;
use crate::gpstime::GpsTime;
use nalgebra::{Matrix3, UnitQuaternion};

const LEAP: i32 = crate::gpstime::LEAP_SECONDS_2017;
const M_PER_TICK: f64 = 0.02;

/// highway-a with a camera mount and DMI, its truth, IMU, GNSS.
fn aided_run() -> (
    Vec<crate::ins::NavState>,
    Vec<ImuSample>,
    Vec<GnssFix>,
    FilterParams,
) {
    let route = Route::shipped("highway-a").unwrap().unwrap();
    let sim = simulate(&route, &SimOptions::default()).unwrap();
    let end = sim.imu[0].t + 150.0;
    let imu: Vec<_> = sim.imu.iter().copied().filter(|s| s.t <= end).collect();
    let gnss: Vec<_> = sim.gnss.iter().copied().filter(|f| f.t <= end).collect();
    let mut cfg = installation_config(&sim);
    cfg.dmi.m_per_tick = M_PER_TICK;
    cfg.vision_aiding.mount_rpy_deg = Some([0.5, -1.0, -4.7]);
    cfg.vision_aiding.lever_arm_m = [1.8, 0.0, -1.3];
    (sim.truth, imu, gnss, cfg.params().unwrap())
}

/// The truth state nearest `t`.
fn truth_at(truth: &[crate::ins::NavState], t: f64) -> crate::ins::NavState {
    let i = truth.partition_point(|s| s.t < t).min(truth.len() - 1);
    truth[i]
}

/// One aiding message as it arrives, with the time of validity it carries.
#[derive(Debug, Clone, Copy)]
enum Aid {
    Dmi(DmiMsg),
    Rel(RelPoseMsg),
}

impl Aid {
    fn arrival(&self) -> i64 {
        match self {
            Aid::Dmi(m) => m.arrival_ns,
            Aid::Rel(m) => m.arrival_ns,
        }
    }
    /// Time of validity.
    fn t(&self) -> f64 {
        match self {
            Aid::Dmi(m) => GpsTime::from_unix_ns(m.t_unix_ns, LEAP).sow,
            Aid::Rel(m) => m.t1,
        }
    }
}

/// DMI readings at 50 Hz (from the truth's speed) arriving 4 ms after their latch;
/// camera frames every 0.33 s inside `windows`, the relative pose of frames
/// (j, j+1) arriving 60 ms after frame j+5 (the VO's lookahead of 4 frames); every
/// 9th pair is unusable (too few inliers), so its frame gets no clone.
fn aiding(
    truth: &[crate::ins::NavState],
    params: &FilterParams,
    windows: &[(f64, f64)],
) -> Vec<Aid> {
    let mut out = Vec::new();
    let (t_start, t_end) = (truth[0].t, truth[truth.len() - 1].t);
    let mut dist = 0.0;
    let mut prev_t = t_start;
    let mut k = 0u64;
    let mut next = t_start + 0.013;
    for s in truth {
        dist += s.v_n.norm() * (s.t - prev_t);
        prev_t = s.t;
        if s.t >= next && s.t < t_end - 1.0 {
            let t_unix_ns = GpsTime {
                week: 2390,
                sow: s.t,
            }
            .to_unix_ns(LEAP);
            out.push(Aid::Dmi(DmiMsg {
                seq: k,
                arrival_ns: ns(s.t + 0.004),
                t_unix_ns,
                ticks: (dist / M_PER_TICK).floor() as i64,
                ..Default::default()
            }));
            k += 1;
            next += 0.02;
        }
    }
    let v = params.vision.as_ref().unwrap();
    let c_bc: Matrix3<f64> = v.c_bc.unwrap();
    let mut fseq = 0u64;
    for &(a, b) in windows {
        let frames: Vec<f64> = (0..)
            .map(|j| a + 0.0071 + 0.33 * j as f64)
            .take_while(|t| *t < b)
            .collect();
        for (j, &t) in frames.iter().enumerate() {
            let frame = fseq + j as u64;
            if j + 1 == frames.len() {
                continue;
            }
            let (s0, s1) = (truth_at(truth, t), truth_at(truth, frames[j + 1]));
            let c_nc0 = s0.q_nb.to_rotation_matrix().into_inner() * c_bc;
            let c_nc1 = s1.q_nb.to_rotation_matrix().into_inner() * c_bc;
            let r = UnitQuaternion::from_matrix(&(c_nc0.transpose() * c_nc1));
            let p0 = s0.q_nb * v.lever_b;
            let p1 = s1.pos.ned_from(&s0.pos) + s1.q_nb * v.lever_b;
            let d = c_nc0.transpose() * (p1 - p0);
            let status = if frame % 9 == 4 {
                rel_status::TOO_FEW_INLIERS
            } else if d.norm() < 0.5 {
                rel_status::NO_TRANSLATION
            } else {
                rel_status::OK
            };
            let q = r.quaternion();
            let done = frames.get(j + 5).copied().unwrap_or(b) + 0.06;
            out.push(Aid::Rel(RelPoseMsg {
                seq: frame,
                arrival_ns: ns(done),
                t0: t,
                t1: frames[j + 1],
                q_c0_c1: [q.w, q.i, q.j, q.k],
                t_c0: if d.norm() > 0.0 {
                    d.normalize().into()
                } else {
                    [0.0, 0.0, 1.0]
                },
                status,
                frame0: frame,
                frame1: frame + 1,
                ..Default::default()
            }));
        }
        fseq += frames.len() as u64;
    }
    out
}

/// The measurements the offline replay gets for the same aiding.
fn offline_aiding(aid: &[Aid]) -> (Vec<DmiReading>, Vec<RelativePose>) {
    let mut dmi = Vec::new();
    let mut vo = Vec::new();
    for a in aid {
        match a {
            Aid::Dmi(m) => dmi.push(DmiReading {
                t: a.t(),
                ticks: m.ticks,
                fault: false,
            }),
            Aid::Rel(m) => vo.extend(m.relative_pose()),
        }
    }
    dmi.sort_by(|a, b| a.t.total_cmp(&b.t));
    vo.sort_by(|a, b| a.t1.total_cmp(&b.t1));
    (dmi, vo)
}

#[test]
fn late_dmi_and_relative_poses_out_of_order_reach_the_offline_state_bit_for_bit() {
    let (truth, imu, gnss, params) = aided_run();
    let t0 = imu[0].t;
    // GNSS out for the second camera window, as in an outage.
    let windows = [(t0 + 75.0, t0 + 88.0), (t0 + 100.0, t0 + 125.0)];
    let gnss: Vec<_> = gnss
        .into_iter()
        .filter(|f| !(f.t > t0 + 98.0 && f.t < t0 + 126.0))
        .collect();
    let aid = aiding(&truth, &params, &windows);
    let (dmi, vo) = offline_aiding(&aid);
    let opts = ReplayOptions {
        dmi,
        vo,
        ..Default::default()
    };
    let mut reference = Vec::new();
    let offline_report = replay(&imu, &gnss, &params, &opts, |s| {
        reference.push(*s);
        Ok(())
    })
    .unwrap();
    let st = &offline_report.stats;
    assert!(st.vision_used > 40 && st.dmi_used > 200, "{st:?}");

    // Arrival order: IMU and GNSS as in the tests above, the aiding as above.
    let msgs = messages(&imu, &gnss, nmea_latency);
    let mut order: Vec<(i64, usize)> = aid
        .iter()
        .enumerate()
        .map(|(i, a)| (a.arrival(), i))
        .collect();
    order.sort();
    // The loop drains whole queues before an IMU message, so the core sees aiding
    // early (up to 40 IMU epochs before its arrival) and topics interleaved in any
    // order: relative poses first, then DMI, here.
    let mut fusion = Fusion::new(params.clone(), FusionConfig::default());
    let mut out = Vec::new();
    let mut next_aid = 0;
    let imu_arrivals: Vec<i64> = msgs
        .iter()
        .filter_map(|(a, m)| m.is_ok().then_some(*a))
        .collect();
    let mut imu_k = 0;
    for (_, m) in &msgs {
        match m {
            Ok(i) => {
                // Everything arriving before the IMU message 40 epochs on.
                let horizon = imu_arrivals[(imu_k + 40).min(imu_arrivals.len() - 1)];
                let first = next_aid;
                while next_aid < order.len() && order[next_aid].0 < horizon {
                    next_aid += 1;
                }
                let mut batch: Vec<&Aid> = order[first..next_aid]
                    .iter()
                    .map(|(_, i)| &aid[*i])
                    .collect();
                batch.sort_by_key(|a| match a {
                    Aid::Rel(_) => 0,
                    Aid::Dmi(_) => 1,
                });
                for a in batch {
                    match a {
                        Aid::Dmi(m) => fusion.on_dmi(m),
                        Aid::Rel(m) => fusion.on_relpose(m),
                    }
                }
                imu_k += 1;
                out.extend(fusion.on_imu(i));
            }
            Err(g) => fusion.on_gnss(g),
        }
    }
    let fs = fusion.stats;
    assert_eq!(
        fs.late_dropped + fs.aiding_late_dropped + fs.history_overflow,
        0,
        "{fs:?}"
    );
    assert!(
        fs.aiding_late_applied > 100,
        "relative poses come late: {fs:?}"
    );
    assert!(fs.relposes_unusable > 3, "{fs:?}");
    let skip = reference
        .iter()
        .position(|r| r.nav.t.to_bits() == out[0].t.to_bits())
        .expect("the first real-time epoch is an offline epoch");
    let reference = &reference[skip..];
    assert_eq!(out.len(), reference.len());
    // Epochs with nothing in flight are the offline ones exactly; those with a
    // relative pose or fix in flight lack only that.
    let mut checked = 0;
    let mut checked_after_vision = 0;
    let mut differ_in_flight = 0;
    let first_rel = windows[0].0 + 0.4;
    for (a, b) in out.iter().zip(reference) {
        // A relative pose changes the state from its clone epoch t0 on.
        let since = |m: &Aid| match m {
            Aid::Rel(r) => r.t0,
            other => other.t(),
        };
        let in_flight = gnss
            .iter()
            .enumerate()
            .any(|(k, f)| f.t <= a.t && ns(f.t + nmea_latency(k)) >= a.imu_arrival_ns)
            || aid
                .iter()
                .any(|m| since(m) <= a.t && m.arrival() >= a.imu_arrival_ns);
        if in_flight {
            differ_in_flight += usize::from(!same(a, b));
        } else {
            assert!(same(a, b), "epoch {} differs from the offline pass", a.t);
            checked += 1;
            checked_after_vision += usize::from(a.t > first_rel);
        }
    }
    assert!(checked > out.len() / 3, "{checked} of {}", out.len());
    // 15 s of epochs after vision and DMI came in, outside the camera windows.
    assert!(checked_after_vision > 3000, "{checked_after_vision}");
    assert!(
        differ_in_flight > 0,
        "measurements in flight change the real-time solution"
    );
    // The counters are those of the offline pass over what had arrived by the last
    // IMU sample (all aiding; the last fix may still be in flight).
    let last_arrival = ns(imu[imu.len() - 1].t + 1e-3);
    let received: Vec<_> = (0..gnss.len())
        .filter(|&k| ns(gnss[k].t + nmea_latency(k)) < last_arrival)
        .map(|k| gnss[k])
        .collect();
    let offline_stats = replay(&imu, &received, &params, &opts, |_| Ok(()))
        .unwrap()
        .stats;
    assert_eq!(fusion.nav_stats(), &offline_stats);
}
