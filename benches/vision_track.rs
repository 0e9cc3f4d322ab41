//! The vision front end's image side on one DVC-1310C frame (1300×1030 Bayer RGGB,
//! rendered by the simulator): demosaic, pyramid, pyramidal LK with the
//! forward–backward check, replacement detection — on one thread (the tracker
//! spawns none). `cargo bench --bench vision_track`; the breakdown per stage is
//! printed first, then criterion times the whole frame.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use georef::sim::camera::{CameraModel, CameraMount, Renderer, Scene, SceneParams, camera_pose};
use georef::sim::{Route, generate};
use georef::vision::{MaskRegion, Tracker, TrackerConfig, bayer_rggb_to_gray_u8};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

const ROUTE: &str = r#"
name = "bench-straight"
start_lat_deg = 29.6516
start_lon_deg = -82.3248
start_h_m = 30.0
start_heading_deg = 35.0
start_speed_mps = 20.0

[[segments]]
kind = "straight"
length_m = 200.0
"#;

const W: usize = 1300;
const H: usize = 1030;

fn bench(c: &mut Criterion) {
    let route = Route::from_toml_str(ROUTE).unwrap_or_else(|e| panic!("route: {e}"));
    let traj = generate(&route, 200.0, 356_400.0).unwrap_or_else(|e| panic!("trajectory: {e}"));
    let params = SceneParams::default();
    let scene =
        Scene::from_trajectory(&traj, &params, 2024).unwrap_or_else(|e| panic!("scene: {e}"));
    let mount = CameraMount::survey_van(params.imu_height_m);
    let mut renderer = Renderer::new(CameraModel::dvc1310c());
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // Three frames 0.1 s apart (2 m at 20 m/s): two to warm the tracker up, the
    // third is the timed one.
    let mosaics: Vec<Vec<u8>> = [300usize, 320, 340]
        .iter()
        .map(|&k| {
            let s = &traj.truth[k];
            let pose = camera_pose(s, &mount, &scene.frame);
            renderer.render(&scene, &pose, s.t, &mut rng).to_vec()
        })
        .collect();
    let config = TrackerConfig {
        mask: vec![MaskRegion::Rect {
            x0: 0.0,
            y0: 960.0,
            x1: W as f64,
            y1: H as f64,
        }],
        ..TrackerConfig::default()
    };
    let mut gray = Vec::new();
    let mut warm = Tracker::new(config);
    for m in &mosaics[..2] {
        bayer_rggb_to_gray_u8(m, W, H, &mut gray);
        warm.process(&gray, W, H);
    }
    let live_before = warm.live().count();

    // Breakdown: the same timed frame many times from the same warm state.
    let runs = 20;
    let (mut demosaic, mut pyr, mut track, mut detect, mut total) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut stats = Default::default();
    // Thread CPU time as well as wall time: on a loaded shared machine the wall
    // time includes waiting for a core.
    let cpu = || {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
        t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
    };
    let mut cpu_total = 0.0;
    for _ in 0..runs {
        let mut tr = warm.clone();
        let c0 = cpu();
        let t0 = Instant::now();
        bayer_rggb_to_gray_u8(&mosaics[2], W, H, &mut gray);
        let t1 = Instant::now();
        stats = tr.process(&gray, W, H);
        total += t0.elapsed().as_secs_f64();
        cpu_total += cpu() - c0;
        demosaic += (t1 - t0).as_secs_f64();
        let st = tr.stage_times();
        pyr += st.pyramid_s;
        track += st.track_s;
        detect += st.detect_s;
    }
    let ms = |s: f64| 1e3 * s / runs as f64;
    println!(
        "vision_track 1300x1030, {live_before} live tracks in: demosaic {:.2} ms, pyramid {:.2} ms, \
         LK + FB {:.2} ms, detection {:.2} ms, total {:.2} ms wall, {:.2} ms thread CPU  ({stats:?})",
        ms(demosaic),
        ms(pyr),
        ms(track),
        ms(detect),
        ms(total),
        ms(cpu_total)
    );

    let mut g = c.benchmark_group("vision_track");
    g.sample_size(20);
    g.bench_function("frame_1300x1030", |b| {
        b.iter_batched(
            || warm.clone(),
            |mut tr| {
                bayer_rggb_to_gray_u8(&mosaics[2], W, H, &mut gray);
                black_box(tr.process(&gray, W, H).tracked)
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
