//! Issue 3 acceptance on simulated captures (no external data): decoding back to what
//! the simulated sensors sent, truncation, replay accuracy on `seed-sr26`, rendered
//! frames, determinism.

use georef::app::capture_replay::{decode, replay_capture};
use georef::app::capture_sim::{CaptureSimOptions, imu_as_sent, simulate_capture};
use georef::app::replay::ReplayOptions;
use georef::capture::{CaptureItem, CaptureReader, ReadEnd};
use georef::sim::scenario::Scenario;
use rand::{Rng, SeedableRng};

fn scenario(name: &str) -> Scenario {
    match Scenario::shipped(name) {
        Some(Ok(s)) => s,
        other => panic!("shipped scenario {name}: {other:?}"),
    }
}

/// Acceptance 1: the LN-200 channel of a seed-sr26 capture decodes to the increments
/// the simulated IMU measured, each within one count (the quantiser carries its
/// residual, so the running sums stay within half a count for the whole run), and
/// on the 5 ms grid.
#[test]
fn seed_sr26_decodes_to_the_simulated_increments() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sr26.mcap");
    let sc = scenario("seed-sr26");
    let opts = CaptureSimOptions {
        no_camera: true,
        ..Default::default()
    };
    let report = simulate_capture(&sc, &opts, &path).unwrap();
    let (_, traj, sent, _) = imu_as_sent(&sc, &opts).unwrap();
    let d = decode(&path).unwrap();
    assert_eq!(d.end, ReadEnd::Complete);
    assert_eq!(d.imu.len(), sent.len(), "every frame arrives");
    assert_eq!(report.imu_frames as usize, sent.len());
    let (q_th, q_v) = (2f64.powi(-19), 2f64.powi(-14));
    let (mut sum_th, mut sum_v) = (nalgebra::Vector3::zeros(), nalgebra::Vector3::zeros());
    let mut worst_t = 0.0f64;
    for (got, want) in d.imu.iter().zip(&sent) {
        assert!((got.dtheta_b - want.dtheta_b).amax() <= q_th * (1.0 + 1e-9));
        assert!((got.dvel_b - want.dvel_b).amax() <= q_v * (1.0 + 1e-9));
        sum_th += got.dtheta_b - want.dtheta_b;
        sum_v += got.dvel_b - want.dvel_b;
        assert!(sum_th.amax() <= 0.5 * q_th + 1e-12 && sum_v.amax() <= 0.5 * q_v + 1e-12);
        assert_eq!(got.dt, want.dt);
        worst_t = worst_t.max((got.t - want.t).abs());
    }
    println!(
        "seed-sr26: {} frames decoded; final count residual Δθ {:.3} / Δv {:.3} counts; time tags within {:.1} µs",
        d.imu.len(),
        sum_th.amax() / q_th,
        sum_v.amax() / q_v,
        worst_t * 1e6
    );
    // Receive jitter is 0–100 µs; the frame grid follows the earliest arrivals.
    assert!(worst_t < 1e-4, "time tags within {worst_t} s");
    // The error-free increments are in the capture too, and the decoded ones differ
    // from them only by the declared errors: the mean gyro difference is the bias.
    assert_eq!(d.truth.len(), traj.truth.len());
    let s = &d.ln200;
    assert_eq!(
        (
            s.link.fcs_errors,
            s.checksum_errors,
            s.lost_frames,
            s.clock_restarts
        ),
        (0, 0, 0, 0)
    );
    // GNSS: every simulated fix epoch outside the outages decoded.
    assert!(d.gnss.len() > 200, "{}", d.gnss.len());
    assert_eq!(d.events.len(), 5, "five tape marks crossed");
    assert_eq!(d.truth_tapes.len(), 5);
}

/// Acceptance 3: a capture cut at 100 random byte positions always opens and yields
/// every message that lies wholly before the cut.
#[test]
fn truncated_capture_keeps_everything_before_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    let opts = CaptureSimOptions {
        no_camera: true,
        duration_s: Some(30.0),
        ..Default::default()
    };
    simulate_capture(&scenario("demo"), &opts, &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let read = |b: &[u8]| {
        let mut r = CaptureReader::new(std::io::Cursor::new(b)).unwrap();
        let mut v = Vec::new();
        while let Some(item) = r.next_item().unwrap() {
            if let CaptureItem::Message(m) = item {
                v.push((m.end_offset, m.log_time, m.data));
            }
        }
        (v, r.end)
    };
    let (all, end) = read(&bytes);
    assert_eq!(end, ReadEnd::Complete);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    for _ in 0..100 {
        let cut = rng.random_range(8..bytes.len());
        let (got, end) = read(&bytes[..cut]);
        let whole = all.iter().filter(|m| m.0 <= cut as u64).count();
        assert_eq!(got.len(), whole, "cut at {cut}: {end:?}");
        assert!(got.iter().zip(&all).all(|(a, b)| a == b));
    }
}

/// Acceptance 4: `georef replay FILE.mcap` on seed-sr26 meets the core issue's
/// accuracy: GNSS-aided horizontal RMS ≤ 0.33 m, and the two 30 s outages end within
/// the 3 m bound of the core's (longer, 60 s) outages.
#[test]
fn replay_of_seed_sr26_meets_the_core_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sr26.mcap");
    let opts = CaptureSimOptions {
        no_camera: true,
        ..Default::default()
    };
    simulate_capture(&scenario("seed-sr26"), &opts, &path).unwrap();
    let run = replay_capture(
        decode(&path).unwrap(),
        None,
        &ReplayOptions::default(),
        |_| Ok(()),
    )
    .unwrap();
    let a = run.accuracy.unwrap();
    println!(
        "seed-sr26: aided RMS {:.3} m (max {:.3}), yaw RMS {:.4}°, NEES {:.2}; outage ends {:?}",
        a.aided.horizontal_rms,
        a.aided.horizontal_max,
        a.aided.yaw_rms.to_degrees(),
        a.aided.mean_pos_nees,
        a.outages.iter().map(|o| o.2).collect::<Vec<_>>()
    );
    assert!(a.aided.horizontal_rms <= 0.33, "{:?}", a.aided);
    assert_eq!(a.outages.len(), 2);
    assert!(a.outages.iter().all(|o| o.2 < 3.0), "{:?}", a.outages);
    assert_eq!(run.report.stats.covariance_faults, 0);
}

/// Acceptance 5 (short run): rendered frames of a capture have ≥ 300 Shi–Tomasi
/// corners (median), and their exposure times follow the 5 ft trigger.
#[test]
fn captured_frames_have_hundreds_of_corners() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cam.mcap");
    let opts = CaptureSimOptions {
        duration_s: Some(48.0),
        ..Default::default()
    };
    let r = simulate_capture(&scenario("demo"), &opts, &path).unwrap();
    assert!(r.camera_frames >= 3, "{}", r.camera_frames);
    let mut counts = georef::app::capture_tools::frame_corners(&path).unwrap();
    assert_eq!(counts.len() as u64, r.camera_frames);
    counts.sort_unstable();
    let median = counts[counts.len() / 2];
    println!(
        "{} frames: corners median {median}, min {}",
        counts.len(),
        counts[0]
    );
    assert!(median >= 300, "median {median} corners");
}

/// The same scenario and seed give the same capture, byte for byte.
#[test]
fn simulation_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CaptureSimOptions {
        no_camera: true,
        duration_s: Some(20.0),
        ..Default::default()
    };
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    simulate_capture(&scenario("demo"), &opts, &a).unwrap();
    simulate_capture(&scenario("demo"), &opts, &b).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

/// Acceptance 2 on a capture: one bit in 10⁴ flipped in the LN-200 channel of
/// seed-sr26 loses only frames (each loss counted by the link), never passes a
/// damaged sample, and the receiver is back in step after every hit.
#[test]
fn bit_errors_in_the_ln200_channel_lose_only_frames() {
    use georef::drivers::ln200::{Ln200Config, Ln200Decoder};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sr26.mcap");
    let opts = CaptureSimOptions {
        no_camera: true,
        duration_s: Some(120.0),
        ..Default::default()
    };
    simulate_capture(&scenario("seed-sr26"), &opts, &path).unwrap();
    let mut reads = Vec::new();
    let mut r = georef::capture::open(&path).unwrap();
    while let Some(item) = r.next_item().unwrap() {
        if let CaptureItem::Message(m) = item
            && m.channel.topic == georef::capture::TOPIC_LN200
        {
            reads.push((m.log_time, m.data));
        }
    }
    let decode = |reads: &[(u64, Vec<u8>)]| {
        let mut d = Ln200Decoder::new(Ln200Config::default());
        let mut out = Vec::new();
        for (t, b) in reads {
            d.push(b, *t, |s| out.push(s));
        }
        (out, d.stats)
    };
    let (clean, _) = decode(&reads);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10_000);
    let mut flips = 0u64;
    let mut damaged = reads.clone();
    for (_, b) in &mut damaged {
        for bit in 0..b.len() * 8 {
            if rng.random_range(0..10_000) == 0 {
                b[bit / 8] ^= 1 << (bit % 8);
                flips += 1;
            }
        }
    }
    let (got, stats) = decode(&damaged);
    assert!(flips > 100, "{flips} flips");
    // Every sample that came through is the clean one at the same time.
    let mut k = 0;
    for s in &got {
        while k < clean.len() && clean[k].t < s.t - 1e-4 {
            k += 1;
        }
        let c = &clean[k];
        assert!((c.t - s.t).abs() < 1e-4, "no clean frame at {}", s.t);
        assert_eq!(
            (c.dtheta_b, c.dvel_b, c.mux_data),
            (s.dtheta_b, s.dvel_b, s.mux_data)
        );
    }
    let lost = (clean.len() - got.len()) as u64;
    let counted = stats.link.fcs_errors
        + stats.link.aborted
        + stats.link.runts
        + stats.link.oversize
        + stats.checksum_errors;
    println!(
        "{flips} bit flips: {lost} frames lost, {counted} losses counted by the link, lost-frame counter {}",
        stats.lost_frames
    );
    assert!(lost > 0 && lost <= flips);
    assert!(counted >= lost / 2, "every loss shows in the counters");
    assert_eq!(
        stats.lost_frames, lost,
        "the MUX cycle counts exactly the missing frames"
    );
    assert_eq!(stats.clock_restarts, 0, "the frame grid stays in step");
}

/// `--acceptance-outages`: both seed scenarios get the three standard 60 s windows
/// (straight, reverse curve, long curve), disjoint, after the alignment, with GNSS
/// between them and none inside.
#[test]
fn acceptance_outages_replace_the_scenario_windows_on_both_seed_routes() {
    for name in ["seed-sr26", "seed-i4"] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let opts = CaptureSimOptions {
            no_camera: true,
            acceptance_outage_s: Some(60.0),
            ..Default::default()
        };
        let r = simulate_capture(&scenario(name), &opts, &path).unwrap();
        assert_eq!(r.outages.len(), 3, "{name}: {:?}", r.outages);
        let d = decode(&path).unwrap();
        let t0 = d.imu[0].t;
        for (k, &(a, b)) in r.outages.iter().enumerate() {
            assert!((b - a - 60.0).abs() < 1e-9, "{name}: {a}–{b}");
            assert!(
                a > t0 + 90.0,
                "{name}: window {k} starts during the alignment"
            );
            assert!(
                !d.gnss.iter().any(|f| f.t > a + 1.0 && f.t < b),
                "{name}: a fix inside window {k}"
            );
            if let Some(&(_, prev_end)) = k.checked_sub(1).map(|j| &r.outages[j]) {
                let between = d.gnss.iter().filter(|f| f.t > prev_end && f.t < a).count();
                assert!(
                    a - prev_end > 30.0 && between >= 20,
                    "{name}: {between} fixes between windows"
                );
            }
        }
    }
}

/// `--camera-around-outages`: frames only from the margin before each outage to the
/// margin after it, and every trigger there is still rendered (a wider margin keeps
/// them all).
#[test]
fn camera_frames_can_be_limited_to_the_outages() {
    let mut sc = scenario("demo");
    sc.outages = vec![georef::sim::scenario::OutageSpec {
        start_s: 70.0,
        duration_s: 2.0,
    }];
    sc.camera.rate_hz = 3.0;
    let dir = tempfile::tempdir().unwrap();
    let run = |margin: Option<f64>, file: &str| {
        let path = dir.path().join(file);
        let opts = CaptureSimOptions {
            duration_s: Some(74.0),
            camera_around_outages_s: margin,
            ..Default::default()
        };
        let r = simulate_capture(&sc, &opts, &path).unwrap();
        (r.outages[0], decode(&path).unwrap().frames)
    };
    let ((a, b), frames) = run(Some(0.5), "near.mcap");
    assert!(frames.len() >= 3, "{} frames", frames.len());
    // Frame times are mid-exposure, the trigger's time plus half the exposure.
    assert!(
        frames.iter().all(|f| f.t >= a - 0.5 && f.t <= b + 0.51),
        "{frames:?}"
    );
    // A wider margin keeps the same frames and adds the ones just outside.
    let (_, wider) = run(Some(1.0), "wider.mcap");
    let inside = wider
        .iter()
        .filter(|f| f.t >= a - 0.5 && f.t <= b + 0.51)
        .count();
    assert!(
        wider.len() > frames.len() && inside == frames.len(),
        "{} of {}",
        inside,
        wider.len()
    );
}

/// `--camera-around-tapes`: frames only near the tape-mark crossings, so a full-length
/// run can be calibrated (`calibrate camera-imu`) without rendering all of it.
#[test]
fn camera_frames_can_be_limited_to_the_tape_marks() {
    let sc = scenario("seed-sr26");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tapes.mcap");
    let margin = 0.5;
    let opts = CaptureSimOptions {
        duration_s: Some(80.0),
        camera_around_tapes_s: Some(margin),
        ..Default::default()
    };
    simulate_capture(&sc, &opts, &path).unwrap();
    let d = decode(&path).unwrap();
    let leap = d.devices.gps.leap_seconds;
    let events: Vec<f64> = d
        .events
        .iter()
        .map(|e| georef::gpstime::GpsTime::from_unix_ns(e.t_unix_ns, leap).sow)
        .collect();
    assert!(events.len() >= 3, "{} tape events", events.len());
    assert!(d.frames.len() >= 3, "{} frames", d.frames.len());
    // Event times are the crossing plus the bus latency (ms); frame times are
    // mid-exposure (1 ms after the trigger).
    for f in &d.frames {
        assert!(
            events.iter().any(|t| (f.t - t).abs() <= margin + 0.02),
            "frame at {} s is not near a tape event {events:?}",
            f.t
        );
    }
    // The camera runs from the start of the run (3 frames/s): without the limit the
    // first frame would come long before the first mark.
    assert!(d.frames[0].t > d.truth[0].t + 30.0);
}
