use super::*;
use crate::bus::{Delivery, unique_prefix};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

fn health() -> HealthMsg {
    let mut h = HealthMsg {
        seq: 42,
        uptime_s: 3725.0,
        mode: mode::GNSS_AIDED,
        n_devices: 2,
        nav_t: 345_600.5,
        sigma_h_m: 0.42,
        imu_age_s: 0.004,
        gnss_age_s: 0.6,
        latency_p50_us: 180.0,
        latency_p99_us: 950.0,
        latency_max_us: 2100.0,
        imu_epochs: 744_000,
        imu_missed: 3,
        gnss_used: 3700,
        gnss_rejected: 5,
        late_applied: 11,
        late_dropped: 2,
        nav_dropped: 7,
        ..Default::default()
    };
    h.devices[0] = DeviceHealth {
        state: link_state::STREAMING,
        bytes: 98_765_432,
        frames: 744_003,
        checksum_errors: 17,
        gaps: 4,
        reconnects: 1,
        rate_hz: 200.0,
        last_age_s: 0.005,
        ..Default::default()
    };
    h.devices[0].set_name("ln200");
    h.devices[1] = DeviceHealth {
        state: link_state::ERROR,
        reconnects: 9,
        last_age_s: -1.0,
        ..Default::default()
    };
    h.devices[1].set_name("gps");
    // A row beyond n_devices is not shown.
    h.devices[2].set_name("ghost");
    h
}

fn nav() -> NavMsg {
    let mut n = NavMsg {
        seq: 9,
        t: 345_600.25,
        week: 2380,
        mode: mode::DEAD_RECKONING,
        lat: 29.6516_f64.to_radians(),
        lon: (-82.3248_f64).to_radians(),
        h: 30.125,
        v_n: [3.0, 4.0, -0.5],
        rpy: [0.01, -0.02, (-90.0_f64).to_radians()],
        sigma_pos_ned: [0.3, 0.4, 0.7],
        ..Default::default()
    };
    n.pos_cov_ned[0] = 0.09;
    n.pos_cov_ned[4] = 0.16;
    n
}

#[test]
fn render_shows_devices_solution_and_counters() {
    let s = render(Some(&health()), Some(&nav()));
    for want in [
        "uptime 3725 s",
        "mode gnss-aided",
        "health #42",
        "streaming",
        "744003",
        "98765432",
        "200.0",
        "error",
        "never",
        "p50 180 µs",
        "p99 950 µs",
        "max 2100 µs",
        "imu epochs 744000",
        "missed 3",
        "gnss used 3700",
        "rejected 5",
        "late applied 11",
        "nav dropped 7",
        "week 2380",
        "mode outage-dead-reckoning",
        "lat 29.65160000°",
        "lon -82.32480000°",
        "h 30.125 m",
        "σh 0.500 m",
        "speed 5.00 m/s (18.0 km/h)",
        "heading 270.000°",
    ] {
        assert!(s.contains(want), "`{want}` missing from\n{s}");
    }
    let ln = s.lines().find(|l| l.starts_with("ln200")).unwrap();
    let cols: Vec<&str> = ln.split_whitespace().collect();
    assert_eq!(
        cols,
        [
            "ln200",
            "streaming",
            "200.0",
            "744003",
            "98765432",
            "17",
            "4",
            "1",
            "0.0",
            "s"
        ]
    );
    assert!(!s.contains("ghost"));
}

#[test]
fn render_says_what_is_missing() {
    let s = render(None, None);
    assert!(s.contains("health   (none received yet)"), "{s}");
    assert!(s.contains("solution (none received yet"), "{s}");
    let s = render(Some(&health()), None);
    assert!(s.contains("ln200") && s.contains("solution (none"), "{s}");
}

#[test]
fn json_carries_the_same_values() {
    let v = render_json(
        Some(&health()),
        Some(&nav()),
        &NavRate {
            rate_hz: 199.5,
            missed: 2,
        },
    );
    assert_eq!(v["health"]["devices"][0]["name"], "ln200");
    assert_eq!(v["health"]["devices"][1]["state"], "error");
    assert_eq!(v["health"]["devices"].as_array().unwrap().len(), 2);
    assert_eq!(v["health"]["nav_dropped"], 7);
    assert_eq!(v["nav"]["mode"], "outage-dead-reckoning");
    assert!((v["nav"]["lat_deg"].as_f64().unwrap() - 29.6516).abs() < 1e-12);
    assert!((v["nav"]["sigma_h_m"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    assert_eq!(v["nav_missed"], 2);
}

/// A daemon stand-in publishes health and solutions; the monitor, in another
/// thread, shows them.
#[test]
fn monitor_shows_what_the_daemon_publishes() {
    let prefix = unique_prefix("georef-test-monitor");
    let stop = Arc::new(AtomicBool::new(false));
    let (p, st) = (prefix.clone(), stop.clone());
    let daemon = std::thread::spawn(move || {
        let bus = Bus::new(&p).unwrap();
        let hp = bus
            .publisher::<HealthMsg>(Topic::Health, Delivery::Live)
            .unwrap();
        let np = bus.publisher::<NavMsg>(Topic::Nav, Delivery::Live).unwrap();
        let mut seq = 0;
        while !st.load(Ordering::Acquire) {
            hp.send_copy(health()).unwrap();
            np.send_copy(NavMsg { seq, ..nav() }).unwrap();
            seq += 1;
            std::thread::sleep(Duration::from_millis(20));
        }
    });
    for json in [false, true] {
        let mut out = Vec::new();
        let opts = MonitorOptions {
            interval: Duration::from_millis(300),
            count: Some(1),
            json,
            ..Default::default()
        };
        monitor(&prefix, &opts, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        if json {
            let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
            assert_eq!(v["health"]["seq"], 42);
            assert_eq!(v["nav"]["week"], 2380);
            assert_eq!(v["stale"], false);
            assert!(v["nav_rate_hz"].as_f64().unwrap() > 10.0, "{v}");
        } else {
            assert!(text.contains(&format!("bus `{prefix}`")), "{text}");
            assert!(text.contains("health #42"), "{text}");
            assert!(text.contains("lat 29.65160000°"), "{text}");
            assert!(!text.contains("\x1b["), "no escapes off a terminal");
            assert!(!text.contains("!!"), "not stale: {text}");
        }
    }
    stop.store(true, Ordering::Release);
    daemon.join().unwrap();
}

#[test]
fn monitor_without_a_daemon_says_so() {
    let prefix = unique_prefix("georef-test-monitor");
    let opts = MonitorOptions {
        interval: Duration::from_millis(100),
        count: Some(1),
        timeout: Duration::from_millis(300),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let e = monitor(&prefix, &opts, &mut Vec::new()).unwrap_err();
    assert!(t.elapsed() < Duration::from_secs(2));
    assert_eq!(
        e.to_string(),
        format!("no georef daemon on bus prefix `{prefix}` (is the service running?)")
    );
}
