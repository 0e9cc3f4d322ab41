//! One INS step and its parts, on a realistic moving state.
//!
//! Setup (not timed): the shipped route `highway-a` is simulated (LN-200 errors,
//! 200 Hz, 1 Hz GNSS) and the navigator runs, GNSS-aided with NHC, from the true
//! state at the end of the initial stop to the middle of the reverse curve
//! (`t0 + 300 s`: 17.9 m/s, turning, banked). Its filter is the starting point of
//! every benchmark here, and the next 10 s of raw IMU samples are the input.
//!
//! Benchmarks (criterion):
//! * `ins_step/navfilter_propagate` — `NavFilter::propagate`: error correction,
//!   mechanization, error dynamics, covariance propagation (the default 24 states).
//!   Target ≤ 2 µs.
//! * `ins_step/strapdown_step` — `Strapdown::step` alone: the baseline.
//! * `ins_step/error_dynamics` — building F (`filter::process::error_dynamics`).
//! * `ins_step/covariance_propagate` — `Covariance::propagate` alone.
//! * `ins_update/gnss_position` — `measurements::gnss_position` + `NavFilter::apply`
//!   with the χ² gate, as the navigator does it.
//! * `ins_update/nhc` — `measurements::non_holonomic` + `NavFilter::apply`.
//!
//! Stateful operations run in blocks from a fresh clone of the starting state (the
//! clone is not timed), so the state never drifts away from a realistic one however
//! many iterations criterion asks for.
//!
//! After criterion, a summary section times the same operations with
//! `std::time::Instant` (interleaved rounds, best round kept) and prints ns/op and the
//! ratios to the mechanization-only baseline measured in the same run; then
//! `NavFilter::propagate` in every state layout from the plain GNSS/INS blocks (target
//! ≤ 1.2 µs) to every block, each row adding one aid's block.

use criterion::{Criterion, criterion_group};
use georef::app::simulate::{SimOptions, simulate};
use georef::config::{Config, FilterParams};
use georef::eval::Reference;
use georef::filter::{Covariance, NavFilter, measurements, process};
use georef::fusion::Navigator;
use georef::ins::{ImuSample, Strapdown};
use georef::measurement::GnssFix;
use georef::sim::Route;
use nalgebra::Vector3;
use std::hint::black_box;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Seconds after the first epoch at which the benchmarks start (reverse curve).
const START_AFTER_T0_S: f64 = 300.0;
/// Raw IMU samples in one block (10 s at 200 Hz).
const BLOCK: usize = 2000;
/// Measurement updates in one block.
const UPDATE_BLOCK: usize = 100;

struct Fixture {
    params: FilterParams,
    filter: NavFilter,
    /// Raw body-frame samples following the starting state.
    raw: Vec<ImuSample>,
    /// The same samples corrected with the filter's IMU error estimates.
    corrected: Vec<ImuSample>,
    /// The GNSS fix at the starting state's time (not yet applied).
    fix: GnssFix,
    gnss_gate: f64,
}

fn fixture() -> Fixture {
    let route = match Route::shipped("highway-a") {
        Some(Ok(r)) => r,
        other => panic!("shipped route highway-a: {other:?}"),
    };
    let run = simulate(&route, &SimOptions::default()).unwrap_or_else(|e| panic!("simulate: {e}"));
    let params = Config::default()
        .params()
        .unwrap_or_else(|e| panic!("config: {e}"));
    let reference = Reference::new(run.truth.clone()).unwrap_or_else(|e| panic!("truth: {e}"));
    let t0 = run.truth.first().map(|s| s.t).unwrap_or_default();
    let t_start = t0 + START_AFTER_T0_S;
    let init = reference
        .at(run.motion_start)
        .unwrap_or_else(|| panic!("no truth at motion start"));
    let mut nav = Navigator::with_initial_state(params.clone(), init);

    // IMU and GNSS share the 5 ms grid, so a fix is applied right after the sample that
    // ends at its time (what the timeline does when no split is needed).
    let first = run
        .imu
        .partition_point(|s| s.t - s.dt < run.motion_start - 1e-9);
    let mut fixes = run
        .gnss
        .iter()
        .filter(|f| f.t > run.motion_start + 1e-6)
        .peekable();
    let mut k = first;
    while k < run.imu.len() && run.imu[k].t <= t_start + 1e-9 {
        nav.push_imu(&run.imu[k]);
        while let Some(f) = fixes.next_if(|f| f.t <= run.imu[k].t + 1e-6 && f.t < t_start - 1e-6) {
            nav.push_gnss(f);
        }
        k += 1;
    }
    let fix = *fixes
        .next()
        .unwrap_or_else(|| panic!("no GNSS fix at the start time"));
    assert!(
        (fix.t - t_start).abs() < 1e-6,
        "fix at {} for start {t_start}",
        fix.t
    );
    let filter = nav
        .filter()
        .unwrap_or_else(|| panic!("navigator not initialised"))
        .clone();
    assert!(filter.check().is_ok(), "covariance of the starting state");
    assert!(
        filter.nav().v_n.norm() > 10.0,
        "the starting state must be moving"
    );
    let raw: Vec<ImuSample> = run.imu[k..k + BLOCK].to_vec();
    let corrected = raw.iter().map(|s| filter.imu_errors().correct(s)).collect();
    let gnss_gate = measurements::chi2_gate(3, params.gnss_gate_probability);
    Fixture {
        params,
        filter,
        raw,
        corrected,
        fix,
        gnss_gate,
    }
}

/// Runs `iters` calls of `op` in blocks of `block`, each block on a fresh `make()`;
/// only the calls are timed.
fn blocked<S>(
    iters: u64,
    block: usize,
    mut make: impl FnMut() -> S,
    mut op: impl FnMut(&mut S, usize),
) -> Duration {
    let mut total = Duration::ZERO;
    let mut done = 0u64;
    while done < iters {
        let n = (iters - done).min(block as u64) as usize;
        let mut state = make();
        let start = Instant::now();
        for i in 0..n {
            op(&mut state, i);
        }
        total += start.elapsed();
        black_box(&state);
        done += n as u64;
    }
    total
}

/// The operations, each as "run `iters` times, return the time spent".
mod ops {
    use super::*;

    pub fn strapdown_step(fx: &Fixture, iters: u64) -> Duration {
        blocked(
            iters,
            BLOCK,
            || Strapdown::new(*fx.filter.nav()),
            |ins, i| ins.step(black_box(&fx.corrected[i])),
        )
    }

    pub fn error_dynamics(fx: &Fixture, iters: u64) -> Duration {
        let (nav, w, f) = (
            *fx.filter.nav(),
            *fx.filter.last_rate_b(),
            *fx.filter.last_specific_force_b(),
        );
        let start = Instant::now();
        for _ in 0..iters {
            black_box(process::error_dynamics(
                black_box(&nav),
                black_box(&w),
                black_box(&f),
                &fx.params,
            ));
        }
        start.elapsed()
    }

    pub fn covariance_propagate(fx: &Fixture, iters: u64) -> Duration {
        let f = &fx.filter;
        let dynamics = process::error_dynamics(
            f.nav(),
            f.last_rate_b(),
            f.last_specific_force_b(),
            &fx.params,
        );
        let dt = fx.raw[0].dt;
        blocked(
            iters,
            BLOCK,
            || f.covariance().clone(),
            |cov: &mut Covariance, _| cov.propagate(black_box(&dynamics), black_box(dt)),
        )
    }

    pub fn navfilter_propagate(fx: &Fixture, iters: u64) -> Duration {
        blocked(
            iters,
            BLOCK,
            || fx.filter.clone(),
            |f, i| f.propagate(black_box(&fx.raw[i])),
        )
    }

    pub fn gnss_update(fx: &Fixture, iters: u64) -> Duration {
        let gate = Some(fx.gnss_gate);
        blocked(
            iters,
            UPDATE_BLOCK,
            || fx.filter.clone(),
            |f, _| {
                let m = measurements::gnss_position(
                    f.nav(),
                    f.last_rate_b(),
                    &f.installation().antenna,
                    black_box(&fx.fix),
                    &fx.params.gnss_sigma_floor,
                    f.gnss_error_model().as_ref(),
                );
                black_box(f.apply(&m, gate).is_ok());
            },
        )
    }

    pub fn nhc_update(fx: &Fixture, iters: u64) -> Duration {
        let nhc = fx
            .params
            .nhc
            .clone()
            .unwrap_or_else(|| panic!("NHC is enabled by default"));
        blocked(
            iters,
            UPDATE_BLOCK,
            || fx.filter.clone(),
            |f, _| {
                let inst = f.installation();
                let m = measurements::non_holonomic(
                    f.nav(),
                    f.last_rate_b(),
                    &inst.c_vb,
                    &inst.nhc_lever_b,
                    &nhc.sigma,
                );
                black_box(f.apply(&m, None).is_ok());
            },
        )
    }
}

type Op = fn(&Fixture, u64) -> Duration;

const OPS: [(&str, &str, Op); 6] = [
    ("ins_step", "strapdown_step", ops::strapdown_step),
    ("ins_step", "error_dynamics", ops::error_dynamics),
    (
        "ins_step",
        "covariance_propagate",
        ops::covariance_propagate,
    ),
    ("ins_step", "navfilter_propagate", ops::navfilter_propagate),
    ("ins_update", "gnss_position", ops::gnss_update),
    ("ins_update", "nhc", ops::nhc_update),
];

fn bench_all(c: &mut Criterion, fx: &Fixture) {
    for group_name in ["ins_step", "ins_update"] {
        let mut group = c.benchmark_group(group_name);
        group
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2));
        for (g, name, op) in OPS {
            if g == group_name {
                group.bench_function(name, |b| b.iter_custom(|iters| op(fx, iters)));
            }
        }
        group.finish();
    }
}

/// Interleaved `Instant` timings of every operation; best of several rounds.
fn summary(fx: &Fixture) {
    const ROUNDS: usize = 7;
    const ITERS: u64 = 40_000;
    let mut best = [f64::INFINITY; OPS.len()];
    for _ in 0..ROUNDS {
        for (k, (_, _, op)) in OPS.iter().enumerate() {
            let ns = op(fx, ITERS).as_secs_f64() * 1e9 / ITERS as f64;
            best[k] = best[k].min(ns);
        }
    }
    let base = best[0];
    eprintln!();
    eprintln!("summary (std::time::Instant, best of {ROUNDS} rounds × {ITERS} calls, same run):");
    eprintln!(
        "  {:<34} {:>10} {:>22}",
        "operation", "ns/op", "× Strapdown::step"
    );
    for (k, (g, name, _)) in OPS.iter().enumerate() {
        eprintln!(
            "  {:<34} {:>10.1} {:>22.2}",
            format!("{g}/{name}"),
            best[k],
            best[k] / base
        );
    }
    // F and P are formed once per covariance step, the mechanization every sample.
    let per = fx.raw[0].dt / georef::filter::COVARIANCE_STEP_S;
    let parts = best[0] + (best[1] + best[2]) * per.min(1.0);
    eprintln!(
        "  NavFilter::propagate ({} states, the default) {:.0} ns (target ≤ 2000 ns: {}); step + (F + P) × {:.2} = {:.0} ns",
        fx.filter.layout().n(),
        best[3],
        if best[3] <= 2000.0 { "met" } else { "MISSED" },
        per.min(1.0),
        parts
    );
    layout_table(fx, base);
}

/// `NavFilter::propagate` for each state layout, from the plain GNSS/INS blocks to
/// every block: what each aid's block costs the 200 Hz step. The filters start from the
/// fixture's state with the configured initial covariance (the cost does not depend on
/// the covariance's values), and the same 10 s of raw samples are propagated.
fn layout_table(fx: &Fixture, base_ns: f64) {
    const ROUNDS: usize = 7;
    const ITERS: u64 = 40_000;
    let mut variants: Vec<(&str, Config)> = Vec::new();
    let mut c = Config::default();
    c.nhc.enabled = false;
    c.dmi.enabled = false;
    c.vision_aiding.enabled = false;
    c.imu.estimate_scale_factors = false;
    variants.push(("strapdown, scale factors off", c.clone()));
    c.imu.estimate_scale_factors = true;
    variants.push(("GNSS/INS (the plain blocks)", c.clone()));
    c.nhc.enabled = true;
    variants.push(("+ NHC: IMU-to-vehicle mounting", c.clone()));
    c.nhc.estimate_lever_arm = true;
    variants.push(("+ NHC lever arm", c.clone()));
    c.dmi.enabled = true;
    c.dmi.m_per_tick = 1e-3;
    variants.push(("+ DMI scale", c.clone()));
    c.dmi.estimate_lever_arm = true;
    c.dmi.estimate_latency = true;
    variants.push(("+ DMI lever arm and latency", c.clone()));
    c.gnss.estimate_lever_arm = true;
    c.gnss.estimate_latency = true;
    variants.push(("+ GNSS lever arm and latency", c.clone()));
    c.gnss.correlated_fraction = 0.5;
    variants.push(("+ receiver correlated error", c.clone()));
    c.vision_aiding.enabled = true;
    c.vision_aiding.mount_rpy_deg = Some([1.9, -0.6, 4.7]);
    variants.push(("+ camera clone", c.clone()));
    c.vision_aiding.estimate_extrinsics = true;
    variants.push(("+ camera calibration (every block)", c.clone()));
    let filters: Vec<(&str, NavFilter)> = variants
        .into_iter()
        .map(|(name, cfg)| {
            let p = cfg.params().unwrap_or_else(|e| panic!("{name}: {e}"));
            let f = fx.filter.clone();
            let cov = NavFilter::initial_covariance(
                &p,
                &Vector3::repeat(0.3),
                &Vector3::repeat(0.05),
                &Vector3::repeat(1e-3),
            );
            (name, NavFilter::new(*f.nav(), *f.imu_errors(), cov, p))
        })
        .collect();
    let mut best = vec![f64::INFINITY; filters.len()];
    for _ in 0..ROUNDS {
        for (k, (_, f)) in filters.iter().enumerate() {
            let d = blocked(
                ITERS,
                BLOCK,
                || f.clone(),
                |f, i| f.propagate(black_box(&fx.raw[i])),
            );
            best[k] = best[k].min(d.as_secs_f64() * 1e9 / ITERS as f64);
        }
    }
    eprintln!();
    eprintln!("NavFilter::propagate by state layout (best of {ROUNDS} rounds × {ITERS} calls):");
    eprintln!(
        "  {:<38} {:>6} {:>9} {:>8} {:>10}",
        "blocks", "states", "ns/step", "× step", "Δ ns"
    );
    let mut prev = f64::NAN;
    for (k, (name, f)) in filters.iter().enumerate() {
        let n = f.layout().n();
        eprintln!(
            "  {:<38} {:>6} {:>9.0} {:>8.2} {:>10}",
            name,
            n,
            best[k],
            best[k] / base_ns,
            if prev.is_nan() {
                "–".to_owned()
            } else {
                format!("{:+.0}", best[k] - prev)
            }
        );
        prev = best[k];
    }
    let plain = best[1];
    eprintln!(
        "  the plain GNSS/INS step {plain:.0} ns (target ≤ 1200 ns: {})",
        if plain <= 1200.0 { "met" } else { "MISSED" }
    );
}

/// Built once, shared by criterion and the summary.
fn shared_fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(fixture)
}

fn benches(c: &mut Criterion) {
    bench_all(c, shared_fixture());
}

criterion_group!(ins_step_benches, benches);

fn main() {
    ins_step_benches();
    Criterion::default().configure_from_args().final_summary();
    // Only when benchmarking (`cargo bench`), not under `cargo test --benches` or `--list`.
    let args: Vec<String> = std::env::args().collect();
    let has = |flag: &str| args.iter().any(|a| a == flag);
    if has("--bench") && !has("--test") && !has("--list") {
        summary(shared_fixture());
    }
}
