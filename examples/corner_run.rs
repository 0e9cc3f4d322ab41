//! Shi–Tomasi corner counts (quality 0.01, min distance 10 px, 3×3 window) and render
//! speed over a whole shipped route, one frame every `step` seconds while moving.
//!
//! `cargo run --release --example corner_run [-- <route> <step s> [threads]]`
//!
//! Besides wall-clock frames/s it reports the renderer's CPU time per frame (from
//! `/proc/self/stat`, Linux only), which is much less sensitive to other load on
//! a shared machine than wall time; with `threads` = 1 it is the cost of a frame.

use georef::sim::camera::{CameraModel, CameraMount, Renderer, Scene, SceneParams, camera_pose};
use georef::sim::{Route, generate};
use georef::vision::{GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> anyhow::Result<()> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "highway-a".into());
    let step: f64 = std::env::args().nth(2).map_or(Ok(20.0), |s| s.parse())?;
    let route = Route::shipped(&name).ok_or(anyhow::anyhow!("no route {name}"))??;
    let traj = generate(&route, 200.0, 356_400.0)?;
    let params = SceneParams::default();
    let scene = Scene::from_trajectory(&traj, &params, 1)?;
    let mount = CameraMount::survey_van(params.imu_height_m);
    let mut r = Renderer::new(CameraModel::dvc1310c());
    if let Some(n) = std::env::args().nth(3) {
        r.config.threads = n.parse()?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut st, mut gray, mut counts) = (ShiTomasi::new(), Vec::new(), Vec::new());
    // Corners in the lower third of the image (the road near the van).
    let (mut low, mut total) = (0usize, 0usize);
    let mut render_s = 0.0;
    let mut render_cpu_s = 0.0;
    let mut t = 0.0;
    while let Some(k) = traj.epoch_index(traj.t0_sow + t) {
        t += step;
        let s = &traj.truth[k];
        let pose = camera_pose(s, &mount, &scene.frame);
        let t0 = std::time::Instant::now();
        let c0 = cpu_seconds();
        let img = r.render(&scene, &pose, s.t, &mut rng);
        render_s += t0.elapsed().as_secs_f64();
        render_cpu_s += cpu_seconds() - c0;
        bayer_rggb_to_gray(img, 1300, 1030, &mut gray);
        let corners = st.detect(&gray, 1300, 1030, &GoodFeatures::default());
        low += corners.iter().filter(|c| c.y >= 1030.0 * 2.0 / 3.0).count();
        total += corners.len();
        counts.push(corners.len());
    }
    let n = counts.len();
    let mut sorted = counts.clone();
    sorted.sort_unstable();
    println!("{name}: {n} frames, corners {counts:?}");
    println!(
        "median {} min {} max {}; render {:.2} frames/s ({} threads)",
        sorted[n / 2],
        sorted[0],
        sorted[n - 1],
        n as f64 / render_s,
        r.config.threads
    );
    println!(
        "render CPU time {:.1} ms/frame (all threads)",
        1e3 * render_cpu_s / n as f64
    );
    println!(
        "lower third (road near the van): {:.1} % of {total} corners",
        100.0 * low as f64 / total.max(1) as f64
    );
    Ok(())
}

/// User + system CPU time of this process [s] (0 where /proc is unavailable).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |x| x.1);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    // Clock ticks are 1/100 s on Linux (USER_HZ).
    (ticks(11) + ticks(12)) / 100.0
}
