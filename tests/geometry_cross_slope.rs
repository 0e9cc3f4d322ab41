//! Cross-slope (issue 7): the laser profiler's protocol, the fits on closed-form
//! surfaces, and simulate → capture → `geometry cross-slope` against the road.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::app::geometry::cross_slope::{
    CrossSlopeOptions, FitChoice, Region, cross_slope_capture, write_csv,
};
use georef::drivers::laser::{LaserDecoder, LaserFrame, encode};
use georef::geometry::cross_slope::{BumperLaser, LaneAssumption, RoadFrame, c_lb, slopes};
use georef::sim::scenario::Scenario;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn decoder_resynchronises_after_garbage_at_any_read_size() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut stream = Vec::new();
    let mut sent = Vec::new();
    for k in 0..2000u32 {
        // Garbage between some frames, including false syncs and headers.
        if rng.random::<f64>() < 0.2 {
            let n = rng.random_range(1..40);
            for _ in 0..n {
                stream.push(match rng.random_range(0..4) {
                    0 => 0xA5,
                    1 => 0x5A,
                    2 => 0x4C,
                    _ => rng.random(),
                });
            }
        }
        let f = LaserFrame {
            counter: k,
            device_us: k * 20_000,
            ranges_m: (0..5)
                .map(|i| Some(0.4 + 0.001 * f64::from(i) + 1e-5 * f64::from(k % 100)))
                .collect(),
        };
        let mut bytes = encode(&f);
        if rng.random::<f64>() < 0.05 {
            let i = rng.random_range(2..bytes.len());
            bytes[i] ^= 1 << rng.random_range(0..8); // a bit error: this frame is lost
        } else if rng.random::<f64>() < 0.03 {
            bytes.truncate(rng.random_range(1..bytes.len())); // cut short
        } else {
            sent.push(k);
        }
        stream.extend(bytes);
    }
    let mut dec = LaserDecoder::new();
    let mut got = Vec::new();
    let mut i = 0;
    while i < stream.len() {
        let n = rng.random_range(1..64).min(stream.len() - i);
        dec.push(&stream[i..i + n], 0, |r| got.push(r.frame));
        i += n;
    }
    let counters: Vec<u32> = got.iter().map(|f| f.counter).collect();
    assert_eq!(
        counters, sent,
        "every intact frame, in order, nothing invented"
    );
    assert_eq!(
        dec.stats.lost,
        2000 - sent.len() as u64 - u64::from(sent[0])
    );
    for f in &got {
        assert!(
            (f.ranges_m[4].unwrap() - 0.404 - 1e-5 * f64::from(f.counter % 100)).abs() < 1.1e-5
        );
    }
    // Pure noise never panics and yields (almost surely) nothing.
    let noise: Vec<u8> = (0..200_000).map(|_| rng.random()).collect();
    let mut dec = LaserDecoder::new();
    let mut n = 0;
    dec.push(&noise, 0, |_| n += 1);
    assert_eq!(n, 0);
    assert!(dec.stats.skipped_bytes > 190_000);
}

fn mpsv() -> Vec<BumperLaser> {
    [0.0, 33.25, 54.25, 68.0]
        .iter()
        .map(|i| BumperLaser {
            mount_b: Vector3::new(2.9, 0.8636 - i * 0.0254, 0.6),
            beam_b: Vector3::new(0.0, 0.0, 1.0),
        })
        .collect()
}

/// Ranges to the level-frame surface z = k·y² + s·y + h, for a van at `roll`,
/// `pitch` (each beam intersected with the parabola in closed form).
fn ranges_to(
    lasers: &[BumperLaser],
    roll: f64,
    pitch: f64,
    k: f64,
    s: f64,
    h: f64,
) -> Vec<Option<f64>> {
    let c = c_lb(roll, pitch);
    lasers
        .iter()
        .map(|l| {
            let (m, u) = (c * l.mount_b, c * l.beam_b);
            // k(m.y + r u.y)² + s(m.y + r u.y) + h − (m.z + r u.z) = 0
            let a = k * u.y * u.y;
            let b = 2.0 * k * m.y * u.y + s * u.y - u.z;
            let c0 = k * m.y * m.y + s * m.y + h - m.z;
            Some(if a.abs() < 1e-15 {
                -c0 / b
            } else {
                let d = (b * b - 4.0 * a * c0).sqrt();
                // The root near the plane's.
                [(-b - d) / (2.0 * a), (-b + d) / (2.0 * a)]
                    .into_iter()
                    .min_by(|x, y| (x + c0 / b).abs().total_cmp(&(y + c0 / b).abs()))
                    .unwrap()
            })
        })
        .collect()
}

#[test]
fn fits_on_closed_form_planes_and_parabolas() {
    let lasers = mpsv();
    let lane = LaneAssumption {
        lane_width_m: 3.6576,
        van_offset_m: 0.0,
    };
    // Planes: both fits exact, whatever the van's roll and pitch.
    for (roll, pitch, s) in [(0.02, 0.01, 0.02), (-0.05, -0.03, -0.06), (0.0, 0.0, 0.0)] {
        let r = ranges_to(&lasers, roll, pitch, 0.0, s, 1.0);
        let out = slopes(&lasers, &r, roll, pitch, &lane, &RoadFrame::default()).unwrap();
        assert!((out.linear.a1 - s).abs() < 1e-12);
        assert!((out.parabolic_slope.unwrap() - s).abs() < 1e-9);
    }
    // A 2 % parabolic crown, van centred in lane 1: the lane's slope (Eq. 3-2) is
    // the derivative at the van's centreline. The parabola gets it; the line
    // through four asymmetric lasers reads 0.026 % steeper (the seed's Tables 4–5
    // show linear and parabolic 0.014–0.027 % apart).
    let roll = 0.02f64.atan();
    let k = 0.02 / 3.6576;
    // The centreline at the road lies at y = −h·sin(roll) in the level frame.
    let depth = 0.6 + 0.4;
    let yc = -depth * roll.sin();
    let (s_c, h) = (0.02 - 2.0 * k * yc, 1.0);
    let r = ranges_to(&lasers, roll, 0.0, k, s_c, h);
    let out = slopes(&lasers, &r, roll, 0.0, &lane, &RoadFrame::default()).unwrap();
    let lane_slope = 2.0 * k * yc + s_c;
    assert!((out.parabolic_slope.unwrap() - lane_slope).abs() < 2e-5);
    let bias = out.linear.a1 - lane_slope;
    assert!((bias - 2.6e-4).abs() < 3e-5, "linear bias {bias}");
    assert!(out.linear.r < 0.999 && out.parabolic.unwrap().r > 0.999_999);
    // A wrong lane-position assumption moves the parabolic slope by 2k·Δ.
    let off = LaneAssumption {
        van_offset_m: 0.3,
        ..lane
    };
    let o = slopes(&lasers, &r, roll, 0.0, &off, &RoadFrame::default()).unwrap();
    assert!((o.parabolic_slope.unwrap() - lane_slope + 2.0 * k * 0.3).abs() < 2e-5);
}

const SCENARIO: &str = r#"
name = "cross-slope-test"
seed = 3
[route]
name = "cross-slope-test"
start_lat_deg = 29.6516
start_lon_deg = -82.3248
start_h_m = 30.0
start_heading_deg = 80.0
[[route.segments]]
kind = "stop"
duration_s = 40.0
[[route.segments]]
kind = "speed"
to_mps = 20.0
accel_mps2 = 1.5
[[route.segments]]
kind = "straight"
length_m = 80.0
[[route.segments]]
kind = "grade"
length_m = 80.0
to_grade = 0.04
[[route.segments]]
kind = "straight"
length_m = 40.0
[[route.segments]]
kind = "curve"
radius_m = 250.0
direction = "right"
arc_length_m = 120.0
spiral_in_m = 60.0
spiral_out_m = 60.0
superelevation = 0.06
[[route.segments]]
kind = "straight"
length_m = 150.0
[[route.segments]]
kind = "curve"
radius_m = 300.0
direction = "left"
arc_length_m = 120.0
spiral_in_m = 60.0
spiral_out_m = 60.0
superelevation = 0.05
[[route.segments]]
kind = "straight"
length_m = 150.0
[gps]
rate_hz = 1.0
quality = 2
uere_m = 0.67
hdop = 0.9
lever_b_m = [0.0, 0.0, -1.5]
[camera]
enabled = false
[road]
cross_slope = 0.02
crown = "parabolic"
suspension_roll_deg_per_g = 4.0
"#;

#[test]
fn simulated_road_cross_slope_within_a_tenth_of_a_percent() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CaptureSimOptions {
        no_camera: true,
        ..Default::default()
    };
    let road_only = Scenario::from_toml_str(SCENARIO).unwrap();
    let with_laser = Scenario::from_toml_str(&format!("{SCENARIO}[laser]\n")).unwrap();
    let (a, b) = (dir.path().join("road.mcap"), dir.path().join("laser.mcap"));
    simulate_capture(&road_only, &opts, &a).unwrap();
    let rep = simulate_capture(&with_laser, &opts, &b).unwrap();
    assert!(rep.laser_frames > 4000);

    // The lasers draw from their own streams: every other device is unchanged.
    let (da, db) = (
        georef::app::capture_replay::decode(&a).unwrap(),
        georef::app::capture_replay::decode(&b).unwrap(),
    );
    assert_eq!(da.imu, db.imu);
    assert_eq!(da.gnss, db.gnss);
    assert_eq!(da.dmi, db.dmi);
    assert!(da.laser.is_empty() && db.laser.len() as u64 == rep.laser_frames);
    assert_eq!(db.laser_stats.crc_errors + db.laser_stats.lost, 0);

    let o = CrossSlopeOptions::default();
    let run = cross_slope_capture(&b, &o).unwrap();
    assert!(
        run.has_truth && run.stations.len() > 80,
        "{}",
        run.stations.len()
    );
    for region in [Region::Crown, Region::Runoff, Region::Superelevation] {
        let e = run.errors(FitChoice::Parabolic, Some(region));
        assert!(e.n >= 5, "{region:?}: {} stations", e.n);
        assert!(
            e.max_abs < 0.001,
            "{region:?}: parabolic max error {:.4} %",
            e.max_abs * 100.0
        );
    }
    // The straight line misreads the curved crown by its asymmetric lasers.
    let lin = run.errors(FitChoice::Linear, Some(Region::Crown));
    let par = run.errors(FitChoice::Parabolic, Some(Region::Crown));
    assert!(
        lin.mean > 1.5e-4 && par.mean.abs() < 1e-4,
        "{lin:?} {par:?}"
    );
    // The rear laser's grade follows the climb (4 %: curves on the grade, where the
    // bumper's skew to the road would otherwise leak the grade into the slope).
    let g = run
        .stations
        .iter()
        .filter_map(|s| s.grade)
        .fold(f64::MIN, f64::max);
    assert!((g - 0.04).abs() < 5e-4, "{g}");
    // Superelevation reached on both arcs, with its sign.
    let max = run
        .stations
        .iter()
        .filter_map(|s| s.parabolic)
        .fold(f64::MIN, f64::max);
    let min = run
        .stations
        .iter()
        .filter_map(|s| s.parabolic)
        .fold(f64::MAX, f64::min);
    assert!(
        (max - 0.06).abs() < 1e-3 && (min + 0.05).abs() < 1e-3,
        "{max} {min}"
    );

    let csv = dir.path().join("slopes.csv");
    write_csv(&csv, &run, FitChoice::Both).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(
        text.starts_with("sow,distance_m,samples,slope_pct,linear_slope_pct,parabolic_slope_pct,")
    );
    assert_eq!(text.lines().count(), run.stations.len() + 1);
}
