//! Vision and DMI aiding in the daemon path: a short rendered `seed-sr26` capture
//! (camera frames only around one GPS outage, DMI, NMEA) replayed through the bus,
//! the fusion loop and the VO worker. With aiding the end-of-outage error is smaller
//! than without, and two replays give the same solutions bit for bit.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a panic is the failure report

use georef::app::capture_replay::evaluate;
use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::bus::NavMsg;
use georef::daemon::replay::{BusReplayOptions, BusRun, replay};
use georef::sim::scenario::{OutageSpec, Scenario};
use std::path::PathBuf;
use std::sync::OnceLock;

/// The capture, generated once per test binary: 130 s of `seed-sr26` (static
/// alignment, the taped section, then the straight), one 20 s outage on the
/// straight from 105 s, with frames at up to 2.5 per second from 1.5 s before it to
/// 1.5 s after (~55 frames, ~0.7 s each to render).
fn capture() -> &'static PathBuf {
    static CAPTURE: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &CAPTURE
        .get_or_init(|| {
            let mut sc = match Scenario::shipped("seed-sr26") {
                Some(Ok(s)) => s,
                other => panic!("seed-sr26: {other:?}"),
            };
            sc.outages = vec![OutageSpec {
                start_s: 105.0,
                duration_s: 20.0,
            }];
            sc.camera.max_rate_hz = 2.5;
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("aided.mcap");
            let opts = CaptureSimOptions {
                duration_s: Some(130.0),
                camera_around_outages_s: Some(1.5),
                ..Default::default()
            };
            let r = simulate_capture(&sc, &opts, &path).unwrap();
            assert!(
                (30..=60).contains(&r.camera_frames),
                "{} frames",
                r.camera_frames
            );
            (dir, path)
        })
        .1
}

/// Replays the capture with its own configuration, NHC off (so that the
/// comparison is the INS alone against the INS with DMI and vision).
fn run(no_aiding: bool) -> (BusRun, Vec<NavMsg>) {
    let opts = BusReplayOptions {
        no_aiding,
        ..Default::default()
    };
    let toml = georef::app::capture_replay::decode(capture())
        .unwrap()
        .config_toml
        .expect("the simulator writes its configuration");
    let mut config = georef::config::Config::from_toml(&toml).unwrap();
    config.nhc.enabled = false;
    let sols = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = sols.clone();
    let (run, _) = replay(capture(), Some(config), &opts, move |m: &NavMsg| {
        sink.lock().unwrap().push(*m)
    })
    .unwrap();
    let sols = std::mem::take(&mut *sols.lock().unwrap());
    (run, sols)
}

/// The horizontal error at the end of the outage [m].
fn end_error(run: &BusRun, sols: &[NavMsg]) -> f64 {
    let s: Vec<_> = sols.iter().map(NavMsg::solution).collect();
    let (_, acc) = evaluate(&run.truth, &run.simulator, &s).unwrap();
    let acc = acc.expect("a simulated capture has truth");
    assert_eq!(acc.outages.len(), 1, "{:?}", acc.outages);
    acc.outages[0].2
}

#[test]
fn aiding_in_the_daemon_path_shortens_the_outage_error_and_replays_exactly() {
    let (plain_run, plain) = run(true);
    let (aided_run, aided) = run(false);
    let s = &aided_run.summary;
    assert!(aided_run.aiding.dmi && aided_run.aiding.vision);
    let vo = aided_run.vo.as_ref().expect("the VO worker ran");
    let frames = vo.frames_done.load(std::sync::atomic::Ordering::Relaxed);
    assert!(frames >= 30, "{}", vo.describe());
    // Every frame but the last (lookahead + 1) completes a pair; most are usable.
    assert!(
        s.fusion.relposes_received + 5 >= frames && s.nav.vision_used > frames / 2,
        "{} · {:?}",
        vo.describe(),
        s.nav
    );
    assert!(
        s.nav.dmi_used > 100 && s.nav.nhc_updates == 0,
        "{:?}",
        s.nav
    );
    assert_eq!(s.fusion.aiding_late_dropped + s.fusion.history_overflow, 0);
    assert!(s.fusion.aiding_late_applied > 0);
    assert_eq!(
        plain_run.summary.nav.dmi_used + plain_run.summary.nav.vision_used,
        0
    );

    let (e_plain, e_aided) = (end_error(&plain_run, &plain), end_error(&aided_run, &aided));
    eprintln!("end-of-outage horizontal error: without aiding {e_plain:.3} m, with {e_aided:.3} m");
    assert!(
        e_aided < 0.7 * e_plain,
        "aided {e_aided:.3} m, plain {e_plain:.3} m"
    );

    // Deterministic: the VO worker runs in lockstep with the producer.
    let (_, again) = run(false);
    assert_eq!(aided.len(), again.len());
    let bits = |m: &NavMsg| {
        (
            m.t.to_bits(),
            m.lat.to_bits(),
            m.lon.to_bits(),
            m.h.to_bits(),
            m.v_n.map(f64::to_bits),
            m.q_nb.map(f64::to_bits),
            m.pos_cov_ned.map(f64::to_bits),
        )
    };
    let first_diff = aided
        .iter()
        .zip(&again)
        .position(|(a, b)| bits(a) != bits(b));
    assert_eq!(first_diff, None, "two replays differ");
}
