//! The fusion loop's core allocates nothing after it is built: a counting global
//! allocator watches `Fusion::on_imu` / `on_gnss` over a whole simulated run (static
//! alignment, 10 Hz fixes arriving 80–330 ms late, rollbacks), so the 200 Hz path is
//! free of allocation by measurement, not by reading the code.
//!
//! This binary holds one test only: the counter is process-wide, and the test
//! harness's other threads would otherwise count too.

use georef::app::simulate::{SimOptions, installation_config, simulate};
use georef::bus::{GnssMsg, ImuMsg};
use georef::daemon::fusion::{Fusion, FusionConfig};
use georef::sim::Route;
mod common;
use common::counting_alloc::{self, Counting};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

#[test]
fn the_fusion_core_allocates_nothing_after_construction() {
    let route = Route::shipped("highway-a").unwrap().unwrap();
    let mut opts = SimOptions::default();
    opts.gnss.rate_hz = 10.0;
    let sim = simulate(&route, &opts).unwrap();
    let params = installation_config(&sim).params().unwrap();
    let end = sim.imu[0].t + 150.0;
    // Messages in arrival order, built before counting starts.
    let mut msgs: Vec<(i64, Result<ImuMsg, GnssMsg>)> = Vec::new();
    for (k, s) in sim.imu.iter().filter(|s| s.t <= end).enumerate() {
        let a = ns(s.t + 1e-3);
        msgs.push((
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
    for (k, f) in sim.gnss.iter().filter(|f| f.t <= end).enumerate() {
        let a = ns(f.t + 0.08 + 0.25 * ((k * 37) % 11) as f64 / 10.0);
        let mut m = GnssMsg::from_fix(f, 2390);
        m.arrival_ns = a;
        msgs.push((a, Err(m)));
    }
    msgs.sort_by_key(|(a, _)| *a);

    let mut fusion = Fusion::new(params, FusionConfig::default());
    let mut solutions = 0u64;
    counting_alloc::start();
    for (_, m) in &msgs {
        match m {
            Ok(i) => solutions += u64::from(fusion.on_imu(i).is_some()),
            Err(g) => fusion.on_gnss(g),
        }
    }
    let allocations = counting_alloc::stop();
    let s = fusion.stats;
    println!(
        "{} IMU epochs, {solutions} solutions, {} rollbacks ({} intervals re-integrated), {} late fixes decimated: {allocations} allocations",
        s.imu_messages, s.late_applied, s.reintegrated, s.late_decimated
    );
    assert!(solutions > 15_000, "the navigator aligned and ran");
    assert!(s.late_applied > 50, "rollbacks were exercised");
    assert_eq!(allocations, 0, "the fusion path allocated");
}
