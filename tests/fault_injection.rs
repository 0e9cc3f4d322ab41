//! Fault-injection replays (issue 8): a simulated capture is damaged in its raw
//! device bytes (`georef::sim::faults`), then decoded and navigated by the real code.
//! Each test states the expected behaviour. Every test also checks the three
//! invariants of any fault:
//!
//! * no NaN in any solution;
//! * no silent jump: a horizontal step between epochs that the velocity does not
//!   explain by more than [`JUMP_M`] must come with a mode change, or fall while the
//!   mode itself declares the solution unconfirmed (`Recovery`, `Degraded`,
//!   `DeadReckoning`: what the outputs show as a non-nominal fix);
//! * σ honest: each position axis within 3σ of the truth for ≥ 99 % of the epochs
//!   after the heading has settled.
//!
//! Run with `cargo test --release --test fault_injection -- --nocapture` to see the
//! figures of each fault (the fault table in docs/reliability.md).

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/cli.rs"]
mod cli;
use cli::figure;

use georef::app::capture_replay::{CaptureRun, capture_aiding, decode, replay_capture};
use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::app::replay::ReplayOptions;
use georef::capture::{TOPIC_DMI, TOPIC_LN200, TOPIC_NMEA};
use georef::fusion::NavMode;
use georef::sim::faults::{Fault, InjectReport, Window, inject};
use georef::sim::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// 35 s at rest (static alignment), away to 15 m/s, a straight, a right curve, a
/// straight: about 150 s, 1 Hz GPS, DMI at 100 Hz, no camera.
const SCENARIO: &str = r#"
name = "faults"
seed = 5
[camera]
enabled = false
[gps]
rate_hz = 1.0
lever_b_m = [0.0, 0.0, -1.5]
[route]
name = "faults"
start_lat_deg = 29.6516
start_lon_deg = -82.3248
start_h_m = 30.0
start_heading_deg = 35.0
[[route.segments]]
kind = "stop"
duration_s = 35.0
[[route.segments]]
kind = "speed"
to_mps = 15.0
accel_mps2 = 1.0
[[route.segments]]
kind = "straight"
length_m = 600.0
[[route.segments]]
kind = "curve"
radius_m = 300.0
direction = "right"
arc_length_m = 400.0
spiral_in_m = 40.0
spiral_out_m = 40.0
superelevation = 0.04
[[route.segments]]
kind = "straight"
length_m = 500.0
"#;

/// Seconds after the first message when the vehicle moves (end of the stop).
const MOTION_S: f64 = 35.0;
/// Epochs before this (after the start) are not scored: the static alignment's
/// heading converges once the vehicle moves with GNSS.
const SCORE_FROM_S: f64 = MOTION_S + 30.0;
/// A horizontal step between 200 Hz epochs that the velocity does not explain by
/// more than this is a jump [m]: at 15 m/s an epoch moves 7.5 cm, and a GNSS update
/// of a consistent fix corrects by a few σ (≈ 0.1–0.5 m). 1 m in 5 ms would be an
/// acceleration of 80 000 m/s².
const JUMP_M: f64 = 1.0;

fn work_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fault_injection");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The clean capture, simulated once per test binary.
fn base() -> &'static Path {
    static BASE: OnceLock<PathBuf> = OnceLock::new();
    BASE.get_or_init(|| {
        let path = work_dir().join("base.mcap");
        let scenario = Scenario::from_toml_str(SCENARIO).unwrap();
        simulate_capture(
            &scenario,
            &CaptureSimOptions {
                no_camera: true,
                ..Default::default()
            },
            &path,
        )
        .unwrap();
        path
    })
}

/// The first truth epoch [s of week]: fault windows count from it.
fn t0(run: &CaptureRun) -> f64 {
    run.decoded.truth[0].t
}

/// Injects `faults` into the base capture and replays the result (DMI aiding when
/// `dmi`).
fn replay_with(name: &str, faults: &[Fault], dmi: bool) -> (InjectReport, CaptureRun) {
    let out = work_dir().join(format!("{name}.mcap"));
    let report = inject(base(), &out, faults, 17).unwrap();
    let d = decode(&out).unwrap();
    let mut opts = ReplayOptions::default();
    capture_aiding(&d, &mut opts, dmi);
    let run = replay_capture(d, None, &opts, |_| Ok(())).unwrap();
    (report, run)
}

/// The invariants' figures of one replay.
#[derive(Debug)]
struct Check {
    epochs: usize,
    /// Fraction of scored epochs with every axis within 3σ.
    within_3sigma: f64,
    /// Largest |error|/σ over the scored epochs and axes.
    max_ratio: f64,
    max_h_error_m: f64,
    /// Unexplained steps > JUMP_M, and those without a mode change.
    jumps: usize,
    silent_jumps: usize,
}

fn check(run: &CaptureRun) -> Check {
    check_with(run, &[])
}

/// As [`check`], leaving the epochs inside `exclude` [s after the start] out of the
/// σ figures.
fn check_with(run: &CaptureRun, exclude: &[(f64, f64)]) -> Check {
    let sols = &run.solutions;
    assert!(!sols.is_empty(), "no solutions");
    for s in sols {
        let p = &s.nav.pos;
        let finite = [p.lat, p.lon, p.h]
            .iter()
            .chain(s.nav.v_n.iter())
            .chain(s.sigma.pos_ned.iter())
            .chain(s.sigma.att_ned.iter())
            .all(|x| x.is_finite())
            && s.nav.q_nb.coords.iter().all(|x| x.is_finite());
        assert!(finite, "non-finite solution at {}", s.nav.t);
    }
    let mut jumps = 0;
    let mut silent = 0;
    for w in sols.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let dt = b.nav.t - a.nav.t;
        let step = b.nav.pos.ned_from(&a.nav.pos);
        let v = 0.5 * (a.nav.v_n + b.nav.v_n);
        let unexplained = (step - v * dt).xy().norm();
        if unexplained > JUMP_M {
            jumps += 1;
            let declared = |m: NavMode| {
                matches!(
                    m,
                    NavMode::Recovery | NavMode::Degraded | NavMode::DeadReckoning
                )
            };
            if a.mode == b.mode && !declared(b.mode) {
                silent += 1;
                eprintln!(
                    "silent jump of {unexplained:.2} m at {} ({})",
                    b.nav.t,
                    b.mode.as_str()
                );
            }
        }
    }
    let from = t0(run) + SCORE_FROM_S;
    let t_start = t0(run);
    let scored: Vec<_> = run
        .errors
        .iter()
        .filter(|e| e.t >= from)
        .filter(|e| {
            !exclude
                .iter()
                .any(|(a, b)| e.t - t_start >= *a && e.t - t_start < *b)
        })
        .collect();
    let mut inside = 0;
    let mut max_ratio: f64 = 0.0;
    let mut max_h: f64 = 0.0;
    for e in &scored {
        let r = (0..3)
            .map(|k| e.pos_ned[k].abs() / e.sigma_pos_ned[k].max(1e-9))
            .fold(0.0, f64::max);
        inside += usize::from(r <= 3.0);
        max_ratio = max_ratio.max(r);
        max_h = max_h.max(e.horizontal());
    }
    Check {
        epochs: scored.len(),
        within_3sigma: inside as f64 / scored.len().max(1) as f64,
        max_ratio,
        max_h_error_m: max_h,
        jumps,
        silent_jumps: silent,
    }
}

/// The invariants every fault must keep.
fn assert_invariants(name: &str, c: &Check) {
    eprintln!("{name}: {c:?}");
    assert!(c.epochs > 5_000, "{name}: too few scored epochs");
    assert!(c.max_ratio.is_finite());
    assert_eq!(c.silent_jumps, 0, "{name}: silent jumps");
    assert!(
        c.within_3sigma >= 0.99,
        "{name}: only {:.2} % of epochs within 3σ",
        100.0 * c.within_3sigma
    );
}

fn modes_between(run: &CaptureRun, a: f64, b: f64) -> Vec<NavMode> {
    let mut m: Vec<NavMode> = Vec::new();
    for s in run.solutions.iter().filter(|s| s.nav.t >= a && s.nav.t < b) {
        if m.last() != Some(&s.mode) {
            m.push(s.mode);
        }
    }
    m
}

/// Clean capture: the reference figures, and the invariants hold without a fault.
#[test]
fn clean_capture_keeps_the_invariants() {
    let (_, run) = replay_with("clean", &[], false);
    let c = check(&run);
    assert_invariants("clean", &c);
    assert_eq!(run.decoded.ln200.link.fcs_errors, 0);
    assert_eq!(run.report.stats.imu_gaps, 0);
}

/// Bit errors (BER 1e-4) and byte drops (0.1 %) on the LN-200 line for 20 s while
/// moving: damaged frames fail the FCS and are counted, the deframer resyncs on the
/// next flag, the lost frames become short gaps bridged with inflated covariance;
/// the solution continues within its σ.
#[test]
fn imu_bit_errors_and_byte_drops() {
    let (rep, run) = replay_with(
        "imu_bits",
        &[
            Fault::BitErrors {
                topic: TOPIC_LN200,
                window: Window::new(70.0, 20.0),
                bit_error_rate: 1e-4,
            },
            Fault::ByteDrops {
                topic: TOPIC_LN200,
                window: Window::new(100.0, 20.0),
                probability: 1e-3,
            },
        ],
        false,
    );
    let c = check(&run);
    let l = &run.decoded.ln200;
    eprintln!(
        "imu_bits: {} bits flipped, {} bytes dropped; link {:?}; lost frames {}, checksum errors {}, gaps bridged {}",
        rep.bits_flipped,
        rep.bytes_dropped,
        l.link,
        l.lost_frames,
        l.checksum_errors,
        run.report.stats.imu_gaps
    );
    assert!(rep.bits_flipped > 50 && rep.bytes_dropped > 50);
    // Every damaged frame is refused somewhere (FCS, word checksum, abort) and shows
    // up as a lost frame on the MUX count.
    assert!(l.link.fcs_errors + l.checksum_errors > 50, "{l:?}");
    assert!(l.lost_frames > 50);
    assert!(run.report.stats.imu_gaps > 50);
    assert_invariants("imu_bits", &c);
}

/// IMU gaps of 1 sample, 50 ms and 2 s (frames never reach the host): each is
/// bridged (counted, covariance inflated). The 1-sample and 50 ms gaps leave the mode
/// alone; the 2 s one declares the solution `Degraded` until five fixes in a row
/// pass the gate, then it is GNSS-aided again.
#[test]
fn imu_gaps_short_bridged_long_degraded() {
    let period = 1.0 / 200.0;
    let (_, run) = replay_with(
        "imu_gaps",
        &[
            Fault::Silence {
                topic: TOPIC_LN200,
                window: Window::new(70.0, 0.999 * period),
            },
            Fault::Silence {
                topic: TOPIC_LN200,
                window: Window::new(80.0, 0.05),
            },
            Fault::Silence {
                topic: TOPIC_LN200,
                window: Window::new(100.0, 2.0),
            },
        ],
        false,
    );
    let c = check(&run);
    let t0 = t0(&run);
    eprintln!(
        "imu_gaps: lost frames {}, gaps bridged {}; modes around the 2 s gap {:?}",
        run.decoded.ln200.lost_frames,
        run.report.stats.imu_gaps,
        modes_between(&run, t0 + 95.0, t0 + 120.0)
    );
    assert_eq!(run.report.stats.imu_gaps, 3);
    assert!(run.decoded.ln200.lost_frames >= 1 + 10 + 400);
    assert_eq!(
        modes_between(&run, t0 + 65.0, t0 + 99.0),
        vec![NavMode::GnssAided],
        "short gaps change nothing but σ"
    );
    let around = modes_between(&run, t0 + 99.0, t0 + 130.0);
    assert_eq!(
        around,
        vec![NavMode::GnssAided, NavMode::Degraded, NavMode::GnssAided]
    );
    let degraded: Vec<f64> = run
        .solutions
        .iter()
        .filter(|s| s.mode == NavMode::Degraded)
        .map(|s| s.nav.t - t0)
        .collect();
    let (first, last) = (degraded[0], *degraded.last().unwrap());
    eprintln!("imu_gaps: degraded from {first:.2} s to {last:.2} s");
    assert!((first - 102.0).abs() < 0.1, "{first}");
    // Five fixes at 1 Hz.
    assert!(last - first > 3.5 && last - first < 8.0, "{last}");
    assert_invariants("imu_gaps", &c);
}

/// A repeated LN-200 read (same bytes twice) and a host clock stepping back 30 ms for
/// 1 s: frames whose time is not after the previous one are refused and counted,
/// never integrated with dt ≤ 0; the replay completes.
#[test]
fn imu_duplicate_and_backward_timestamps() {
    let (_, run) = replay_with(
        "imu_time",
        &[
            Fault::Repeat {
                topic: TOPIC_LN200,
                at_s: 70.0,
            },
            Fault::ClockStepBack {
                topic: TOPIC_LN200,
                window: Window::new(90.0, 1.0),
                back_s: 0.03,
            },
        ],
        false,
    );
    let c = check(&run);
    let l = &run.decoded.ln200;
    eprintln!(
        "imu_time: refused {}, clock restarts {}, lost {}, gaps bridged {}",
        run.decoded.imu_refused, l.clock_restarts, l.lost_frames, run.report.stats.imu_gaps
    );
    assert!(
        run.decoded.imu_refused >= 1,
        "the repeated frame is refused"
    );
    for w in run.decoded.imu.windows(2) {
        assert!(w[1].t > w[0].t && w[1].dt > 0.0);
    }
    assert_invariants("imu_time", &c);
}

/// A repeated NMEA epoch (a whole epoch's bytes sent twice) and a stale epoch (the
/// epoch of 5 s earlier re-sent): both refused by time (`NotAfterPrevious`),
/// counted; the solution is unaffected.
#[test]
fn gps_duplicate_and_backward_timestamps() {
    let (_, run) = replay_with(
        "gps_time",
        &[
            Fault::Resend {
                topic: TOPIC_NMEA,
                from: Window::new(69.5, 1.0),
                at_s: 70.5,
            },
            Fault::Resend {
                topic: TOPIC_NMEA,
                from: Window::new(79.5, 1.0),
                at_s: 85.5,
            },
        ],
        false,
    );
    let c = check(&run);
    let refused = run.decoded.gnss_refused_time;
    eprintln!(
        "gps_time: refused by time {refused}; rejections {:?}",
        run.decoded.fix_rejections
    );
    assert!(refused >= 2, "{refused}");
    for w in run.decoded.gnss.windows(2) {
        assert!(w[1].t > w[0].t);
    }
    assert_invariants("gps_time", &c);
}

/// GPS position jumps of 10, 30 and 100 m, each for 3 s (3 fixes): all refused by
/// the innovation gate (logged, counted) and the solution does not follow.
#[test]
fn gps_position_jumps_are_gated() {
    let (_, run) = replay_with(
        "gps_jumps",
        &[
            Fault::GpsOffset {
                window: Window::new(69.9, 3.0),
                offset_ne_m: [10.0, 0.0],
                ramp_s: 0.0,
            },
            Fault::GpsOffset {
                window: Window::new(79.9, 3.0),
                offset_ne_m: [0.0, 30.0],
                ramp_s: 0.0,
            },
            Fault::GpsOffset {
                window: Window::new(89.9, 3.0),
                offset_ne_m: [-70.7, 70.7],
                ramp_s: 0.0,
            },
        ],
        false,
    );
    let c = check(&run);
    let st = &run.report.stats;
    eprintln!(
        "gps_jumps: rejected {}, recoveries {}, max horizontal error {:.2} m",
        st.gnss_rejected, st.gnss_recoveries, c.max_h_error_m
    );
    assert!(st.gnss_rejected >= 9, "{}", st.gnss_rejected);
    assert_eq!(st.gnss_recoveries, 0);
    assert!(c.max_h_error_m < 2.0, "the solution followed a jump");
    assert_invariants("gps_jumps", &c);
}

/// A persistent 30 m step in the GPS positions (a receiver that re-acquired wrongly
/// and stays wrong): five fixes are refused, then the gate opens with inflated
/// covariance (`gnss.max_consecutive_rejections`: the state, not the receiver, is
/// then the suspect) and the solution moves to the receiver's position — declared by
/// the mode `Recovery` at that epoch and logged, never silently. Against the truth
/// the solution is then 30 m off: GNSS alone cannot tell, so no σ claim is made
/// after the step (the share within 3σ is printed).
#[test]
fn gps_persistent_step_is_followed_only_with_a_mode_change() {
    let (_, run) = replay_with(
        "gps_step",
        &[Fault::GpsOffset {
            window: Window::new(99.9, 1000.0),
            offset_ne_m: [0.0, 30.0],
            ramp_s: 0.0,
        }],
        false,
    );
    let before = check_with(&run, &[(99.0, 1000.0)]);
    let all = check(&run);
    let st = &run.report.stats;
    let t0 = t0(&run);
    let modes = modes_between(&run, t0 + 99.0, t0 + 120.0);
    eprintln!(
        "gps_step: rejected {}, recoveries {}, modes {modes:?}, jumps {} (silent {}), within 3σ over the run {:.1} %",
        st.gnss_rejected,
        st.gnss_recoveries,
        all.jumps,
        all.silent_jumps,
        100.0 * all.within_3sigma
    );
    assert_eq!(st.gnss_rejected, 5);
    assert!(st.gnss_recoveries >= 1);
    assert!(modes.contains(&NavMode::Recovery), "{modes:?}");
    assert!(all.jumps >= 1, "the step is followed");
    assert_eq!(all.silent_jumps, 0);
    assert_invariants("gps_step (before the step)", &before);
}

/// A multipath bias of 3 m east, building over 10 s, held 20 s, fading over 10 s:
/// no single fix is far enough off to be gated, so the filter follows it — it
/// cannot be detected from GNSS alone. Expected (and asserted): the error never
/// exceeds the bias plus 3σ, no silent jump, and the σ is honest again 20 s after the
/// bias has gone. Measured (printed): the share of epochs within 3σ *inside* the
/// bias — the filter's σ does not cover a bias the receiver's own σ does not admit
/// (a known limitation: GNSS errors are modelled white).
#[test]
fn gps_multipath_bias_bounded_and_recovers() {
    let bias = 3.0;
    let (_, run) = replay_with(
        "gps_multipath",
        &[Fault::GpsOffset {
            window: Window::new(70.0, 40.0),
            offset_ne_m: [0.0, bias],
            ramp_s: 10.0,
        }],
        false,
    );
    let outside = check_with(&run, &[(70.0, 130.0)]);
    let t_start = t0(&run);
    let inside: Vec<_> = run
        .errors
        .iter()
        .filter(|e| (70.0..110.0).contains(&(e.t - t_start)))
        .collect();
    let within = inside
        .iter()
        .filter(|e| (0..3).all(|k| e.pos_ned[k].abs() <= 3.0 * e.sigma_pos_ned[k]))
        .count() as f64
        / inside.len() as f64;
    let worst = inside
        .iter()
        .map(|e| e.horizontal() - 3.0 * e.sigma_pos_ned.xy().norm())
        .fold(f64::MIN, f64::max);
    eprintln!(
        "gps_multipath: rejected {}, inside the bias {:.1} % within 3σ, worst error − 3σ_h {worst:.2} m (bias {bias} m)",
        run.report.stats.gnss_rejected,
        100.0 * within
    );
    assert!(worst <= bias, "error beyond the bias plus 3σ");
    assert_invariants("gps_multipath (outside the bias)", &outside);
}

/// DMI wheel slip (counts 30 % fast for 3 s) and a stuck counter (no ticks for 3 s
/// while moving at 15 m/s): the distance increments that disagree with the INS are
/// refused by the DMI gate and counted; the solution keeps its σ.
#[test]
fn dmi_slip_and_stuck_counter_are_rejected() {
    let (_, clean) = replay_with("dmi_clean", &[], true);
    let (_, run) = replay_with(
        "dmi_faults",
        &[
            Fault::DmiSlip {
                window: Window::new(75.0, 3.0),
                factor: 1.3,
            },
            Fault::DmiStuck {
                window: Window::new(95.0, 3.0),
            },
        ],
        true,
    );
    let c = check(&run);
    let (s0, s) = (&clean.report.stats, &run.report.stats);
    eprintln!(
        "dmi: clean used {} rejected {}; faulty used {} rejected {}",
        s0.dmi_used, s0.dmi_rejected, s.dmi_used, s.dmi_rejected
    );
    assert!(s0.dmi_used > 100);
    assert!(
        s.dmi_rejected >= s0.dmi_rejected + 4,
        "slip and stuck spans refused"
    );
    assert_invariants("dmi_faults", &c);
}

/// The DMI on its own: an extra reference row for the table (DMI aiding with no
/// fault keeps the invariants).
#[test]
fn dmi_clean_keeps_the_invariants() {
    let (_, run) = replay_with("dmi_clean2", &[], true);
    assert_invariants("dmi_clean", &check(&run));
}

/// Silence on the DMI channel (CAN unplugged for 5 s) and on the GPS (receiver
/// unplugged 10 s): the filter carries on; GPS silence is dead reckoning, then a
/// recovery. (The PTY unplug/replug of the live daemon is `tests/daemon_e2e.rs`.)
#[test]
fn device_silence_dmi_and_gps() {
    let (_, run) = replay_with(
        "silence",
        &[
            Fault::Silence {
                topic: TOPIC_DMI,
                window: Window::new(70.0, 5.0),
            },
            Fault::Silence {
                topic: TOPIC_NMEA,
                window: Window::new(90.0, 10.0),
            },
        ],
        true,
    );
    let c = check(&run);
    let t0 = t0(&run);
    let m = modes_between(&run, t0 + 85.0, t0 + 120.0);
    eprintln!("silence: modes {m:?}");
    assert!(m.contains(&NavMode::DeadReckoning) && m.contains(&NavMode::Recovery));
    assert_eq!(m.last(), Some(&NavMode::GnssAided));
    assert_invariants("silence", &c);
}

/// Camera faults on an 8 s rendered drive (`tests/fixtures/vo-short-drive.toml`,
/// ≈ 3.3 frames/s, 15 frames, 14 `ok` pairs when clean): a dark frame (all 0), a
/// stall (two frames never arrive) and a saturated frame (all 255). Expected: every
/// pair that touches a dark or saturated frame is reported without a pose (status
/// not `ok`: the filter skips it), so nothing wrong reaches the filter; the `ok`
/// pairs, the one across the stall included, stay consistent with the renderer's
/// truth (rotation NEES). Measured: the VO also loses the pairs up to three frames
/// before each flat frame (its tracks must live `min_track_len` frames), a loss of
/// availability, not of integrity.
#[test]
fn camera_dark_saturated_and_stalled_frames_give_no_pose() {
    let dir = work_dir();
    let scenario = Scenario::from_toml_str(include_str!("fixtures/vo-short-drive.toml")).unwrap();
    let clean = dir.join("camera.mcap");
    simulate_capture(
        &scenario,
        &CaptureSimOptions {
            duration_s: Some(8.0),
            ..Default::default()
        },
        &clean,
    )
    .unwrap();
    let faulty = dir.join("camera-faults.mcap");
    let (dark, stall, bright) = ((4.6, 4.95), (5.6, 6.3), (7.0, 7.3));
    let rep = inject(
        &clean,
        &faulty,
        &[
            Fault::FlatFrames {
                window: Window::new(dark.0, dark.1 - dark.0),
                value: 0,
            },
            Fault::Silence {
                topic: georef::capture::TOPIC_CAMERA,
                window: Window::new(stall.0, stall.1 - stall.0),
            },
            Fault::FlatFrames {
                window: Window::new(bright.0, bright.1 - bright.0),
                value: 255,
            },
        ],
        3,
    )
    .unwrap();
    assert!(
        rep.messages_modified >= 2 && rep.messages_dropped >= 2,
        "{rep:?}"
    );
    let rel = dir.join("camera-rel.csv");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["vo", "--format", "capture", "--no-gyro-prior", "--dataset"])
        .arg(&faulty)
        .arg("--out")
        .arg(&rel)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{report}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    eprintln!("{report}");
    let csv = std::fs::read_to_string(&rel).unwrap();
    // Frame times relative to the capture start (the truth's first epoch).
    let d = decode(&faulty).unwrap();
    let t_start = d.truth[0].t;
    let flat = |t: f64| {
        let s = t - t_start;
        (dark.0..dark.1).contains(&s) || (bright.0..bright.1).contains(&s)
    };
    let mut rows = 0;
    let mut refused = 0;
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (t0, t1): (f64, f64) = (f[2].parse().unwrap(), f[3].parse().unwrap());
        let status = *f.last().unwrap();
        rows += 1;
        if flat(t0) || flat(t1) {
            assert_ne!(status, "ok", "a pose from a flat frame: {line}");
            refused += 1;
        }
    }
    eprintln!("camera: {rows} pairs, {refused} touching flat frames, all without a pose");
    assert!(refused >= 2 && rows > refused + 5, "{csv}");
    assert!(report.contains("against truth"), "{report}");
    // The `ok` pairs only: rotation NEES against the truth (χ²₃ 95 %: 7.81).
    let ok = figure(&report, "rotation NEES (");
    let nees = figure(&report, "pairs): mean");
    eprintln!("camera: {ok} pairs with a pose, rotation NEES mean {nees}");
    assert!(ok >= 3.0, "{report}");
    assert!(nees <= 7.81, "{report}");
}
