use super::*;

#[test]
fn imu_messages_cross_threads_in_order() {
    let prefix = unique_prefix("georef-test-bus");
    let bus = Bus::new(&prefix).unwrap();
    let sub = bus.subscriber::<ImuMsg>(Topic::Imu).unwrap();
    let p = prefix.clone();
    let hs = std::sync::Arc::new(Handshake::default());
    let hs2 = hs.clone();
    let h = std::thread::spawn(move || {
        let bus = Bus::new(&p).unwrap();
        let publ = bus
            .publisher::<ImuMsg>(Topic::Imu, Delivery::Lossless)
            .unwrap();
        // Without this the first burst can overflow a queue the subscriber has not
        // connected yet (seen: 2048 delivered, then losses).
        assert!(hs2.request(|| {}, std::time::Duration::from_secs(5)));
        for i in 0..10_000u64 {
            let m = ImuMsg {
                seq: i,
                t: i as f64 * 0.005,
                ..Default::default()
            };
            publ.send_copy(m).unwrap();
        }
    });
    let mut next = 0u64;
    while next < 10_000 {
        let r = hs.begin();
        while let Some(s) = sub.receive().unwrap() {
            assert_eq!(
                s.payload().seq,
                next,
                "lossless delivery keeps every message in order"
            );
            next += 1;
        }
        hs.end(r);
        std::thread::yield_now();
    }
    h.join().unwrap();
}

#[test]
fn live_delivery_drops_instead_of_waiting() {
    let prefix = unique_prefix("georef-test-bus");
    let bus = Bus::new(&prefix).unwrap();
    let sub = bus.subscriber::<NavMsg>(Topic::Nav).unwrap();
    let publ = bus.publisher::<NavMsg>(Topic::Nav, Delivery::Live).unwrap();
    for i in 0..(QUEUE_DEPTH as u64 + 100) {
        publ.send_copy(NavMsg {
            seq: i,
            ..Default::default()
        })
        .unwrap();
    }
    let mut got = Vec::new();
    while let Some(s) = sub.receive().unwrap() {
        got.push(s.payload().seq);
    }
    assert_eq!(
        got.len(),
        QUEUE_DEPTH,
        "the queue holds its depth, the rest is dropped"
    );
    assert_eq!(got[0], 0);
}

#[test]
fn raw_slices_carry_their_header() {
    let prefix = unique_prefix("georef-test-bus");
    let bus = Bus::new(&prefix).unwrap();
    let sub = bus.slice_subscriber(Topic::Raw).unwrap();
    let publ = bus.slice_publisher(Topic::Raw, Delivery::Lossless).unwrap();
    for len in [1usize, 100, 4096, 70_000] {
        let data: Vec<u8> = (0..len).map(|i| (i * 7) as u8).collect();
        let mut s = publ.loan_slice_uninit(len).unwrap();
        *s.user_header_mut() = SliceHeader {
            seq: len as u64,
            device: device::LN200,
            arrival_ns: 42,
            ..Default::default()
        };
        s.write_from_slice(&data).send().unwrap();
        let r = sub.receive().unwrap().unwrap();
        assert_eq!(r.user_header().seq, len as u64);
        assert_eq!(r.payload(), &data[..]);
    }
}

#[test]
fn nav_message_round_trips_the_state() {
    use crate::earth::Geodetic;
    use crate::filter::NavSigma;
    use crate::fusion::{NavMode, Solution};
    use crate::ins::NavState;
    use nalgebra::{Matrix3, UnitQuaternion, Vector3};
    let q = UnitQuaternion::from_euler_angles(0.01, -0.02, 2.5);
    let sol = Solution {
        nav: NavState {
            t: 1234.5,
            pos: Geodetic::new(0.5, -1.4, 30.0),
            v_n: Vector3::new(1.0, 2.0, 3.0),
            q_nb: q,
        },
        sigma: NavSigma {
            pos_ned: Vector3::new(1.0, 2.0, 3.0),
            vel_ned: Vector3::new(0.1, 0.2, 0.3),
            att_ned: Vector3::new(0.001, 0.002, 0.003),
        },
        pos_cov_ned: Matrix3::from_diagonal(&Vector3::new(1.0, 4.0, 9.0)),
        mode: NavMode::GnssAided,
    };
    let m = NavMsg::from_solution(&sol, 2400);
    let back = m.nav_state();
    assert_eq!(back.pos, sol.nav.pos);
    assert!(back.q_nb.angle_to(&q) < 1e-12);
    assert_eq!(m.mode, mode::GNSS_AIDED);
    assert!((m.sigma_horizontal() - 5f64.sqrt()).abs() < 1e-12);
    assert!((m.rpy[2] - 2.5).abs() < 1e-12);
}

#[test]
fn a_zero_timeout_wait_returns_with_nothing_pending() {
    let prefix = unique_prefix("georef-test-bus");
    let bus = Bus::new(&prefix).unwrap();
    let listener = bus.listener(Topic::Wake).unwrap();
    let notifier = bus.notifier(Topic::Wake).unwrap();
    // A pending wake-up is drained, and then nothing is pending: neither call blocks
    // (the fusion loop's last passes after the end of a replay; it hung here once).
    notifier.notify().unwrap();
    let t0 = std::time::Instant::now();
    wait(&listener, std::time::Duration::ZERO);
    wait(&listener, std::time::Duration::ZERO);
    assert!(t0.elapsed() < std::time::Duration::from_secs(1));
    // A real timeout still waits about that long.
    let t1 = std::time::Instant::now();
    wait(&listener, std::time::Duration::from_millis(30));
    assert!(t1.elapsed() >= std::time::Duration::from_millis(25));
}
