//! Filter consistency by Monte Carlo: over many simulated runs whose IMU errors and
//! initial state errors are drawn from the filter's own model, the average position
//! NEES must stay inside its 95 % χ² band (Bar-Shalom, Li & Kirubarajan §5.4).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers: a panic is the failure report

use georef::app::replay::{ReplayOptions, replay};
use georef::app::simulate::{SimOptions, simulate};
use georef::attitude::quat_from_rotvec;
use georef::config::Config;
use georef::eval::{Reference, state_error};
use georef::sim::Route;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use statrs::distribution::{ChiSquared, ContinuousCDF};

const ROUTE: &str = r#"
name = "nees"
start_lat_deg = 29.65
start_lon_deg = -82.32
start_h_m = 30.0
start_heading_deg = 60.0
start_speed_mps = 20.0
[[segments]]
kind = "straight"
length_m = 500.0
[[segments]]
kind = "curve"
radius_m = 300.0
direction = "right"
arc_length_m = 300.0
spiral_in_m = 50.0
spiral_out_m = 50.0
superelevation = 0.04
[[segments]]
kind = "speed"
to_mps = 25.0
accel_mps2 = 0.5
[[segments]]
kind = "straight"
length_m = 900.0
"#;

/// Average position NEES per epoch (every 0.5 s) over `runs` Monte Carlo runs, with
/// the 95 % band for that average.
struct NeesResult {
    avg: Vec<f64>,
    times: Vec<f64>,
    band: (f64, f64),
}

fn monte_carlo(params: &georef::config::FilterParams, runs: usize) -> NeesResult {
    let route = Route::from_toml_str(ROUTE).expect("route");
    let mut nees_sum: Vec<f64> = Vec::new();
    let mut times: Vec<f64> = Vec::new();
    for seed in 0..runs as u64 {
        let run = simulate(
            &route,
            &SimOptions {
                seed: 100 + seed,
                ..Default::default()
            },
        )
        .expect("simulate");
        let reference = Reference::new(run.truth.clone()).expect("truth");
        let t0 = run.truth[0].t;
        // Initial error drawn from the filter's initial covariance.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9000 + seed);
        let mut draw = |s: &Vector3<f64>| {
            let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
            Vector3::new(s.x * n(), s.y * n(), s.z * n())
        };
        let mut init = run.truth[0];
        init.pos = init.pos.offset_ned(&draw(&params.init_sigma_pos));
        init.v_n += draw(&params.init_sigma_vel);
        init.q_nb = quat_from_rotvec(&draw(&params.init_sigma_att)) * init.q_nb;
        // A 30 s outage in the middle checks consistency while dead reckoning too.
        let opts = ReplayOptions {
            init: Some(init),
            outages: vec![(t0 + 40.0, t0 + 70.0)],
            ..Default::default()
        };
        let mut k = 0usize;
        let mut idx = 0usize;
        let params = &georef::config::FilterParams {
            gnss_lever_b: run.gnss_lever_b,
            ..params.clone()
        };
        replay(&run.imu, &run.gnss, params, &opts, |s| {
            k += 1;
            if k.is_multiple_of(100)
                && let Some(truth) = reference.at(s.nav.t)
            {
                let e = state_error(
                    &s.nav,
                    &truth,
                    Some(&s.pos_cov_ned),
                    s.sigma.pos_ned,
                    Some(s.sigma.att_ned.z),
                );
                if nees_sum.len() <= idx {
                    nees_sum.push(0.0);
                    times.push(s.nav.t - t0);
                }
                nees_sum[idx] += e.pos_nees.unwrap_or(f64::NAN);
                idx += 1;
            }
            Ok(())
        })
        .expect("replay");
    }
    let dof = 3.0 * runs as f64;
    let chi = ChiSquared::new(dof).expect("dof");
    let band = (
        chi.inverse_cdf(0.025) / runs as f64,
        chi.inverse_cdf(0.975) / runs as f64,
    );
    NeesResult {
        avg: nees_sum.iter().map(|s| s / runs as f64).collect(),
        times,
        band,
    }
}

fn report(label: &str, r: &NeesResult) -> (f64, f64, usize) {
    let NeesResult {
        avg,
        times,
        band: (lo, hi),
    } = r;
    let (lo, hi) = (*lo, *hi);
    let runs = 24;
    let inside = avg.iter().filter(|v| **v >= lo && **v <= hi).count();
    let frac = inside as f64 / avg.len() as f64;
    let mean = avg.iter().sum::<f64>() / avg.len() as f64;
    let above = avg.iter().filter(|v| **v > hi).count();
    println!(
        "{label}: average position NEES over {runs} runs at {} epochs: mean {mean:.2} (ideal 3), band [{lo:.2}, {hi:.2}], inside {:.1} %, above {above}",
        avg.len(),
        100.0 * frac
    );
    for (t, v) in times.iter().zip(avg).step_by(10) {
        println!("  t {t:6.1} s  NEES {v:5.2}");
    }
    (frac, mean, above)
}

/// GNSS + INS alone (no vehicle constraints): the filter's model is the simulator's,
/// so the average NEES must sit in the band (30 s outage included).
#[test]
fn gnss_ins_average_position_nees_stays_in_the_95_percent_band() {
    let mut cfg = Config::default();
    cfg.nhc.enabled = false;
    let r = monte_carlo(&cfg.params().expect("valid"), 24);
    let (frac, mean, _) = report("GNSS/INS", &r);
    // 95 % expected inside; neighbouring epochs are correlated, so allow some slack.
    assert!(frac >= 0.85, "only {:.1} % inside the band", 100.0 * frac);
    assert!((2.4..=3.8).contains(&mean), "mean NEES {mean}");
}

/// With the non-holonomic constraint: the simulated vehicle obeys it exactly while the
/// filter allows 5 cm/s of side-slip and bounce, so the filter may be pessimistic but
/// must never be overconfident.
#[test]
fn with_nhc_the_filter_is_never_overconfident() {
    let r = monte_carlo(&Config::default().params().expect("valid"), 24);
    let (_, mean, above) = report("GNSS/INS/NHC", &r);
    assert_eq!(
        above, 0,
        "average NEES above the 97.5 % bound at {above} epochs"
    );
    assert!(mean <= 3.8, "mean NEES {mean}");
}
