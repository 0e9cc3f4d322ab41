//! Added cost of the line path (issue 9): the same DVC-1310C frames (1300×1030
//! Bayer RGGB, rendered along `highway-a` at 3 frames/s) through `georef vo`'s
//! `VoStream` with `--features points` (the baseline), `lines` and `both`, on one
//! thread. The line path adds, per frame: undistortion of the tracker's image,
//! segment detection, and per pair three-frame matching and the three-view
//! estimate (twice: matched again under the first estimate).
//!
//! `cargo bench --bench vo_lines`: prints the thread CPU time per frame of each
//! feature set in the steady state (every frame gives a pair, as in a long run),
//! its difference to `points` against the 20 ms budget and the ratio to the
//! baseline, with the first frame (per-run set-up: the undistortion map) and the
//! whole run's mean beside; then criterion times whole runs. `VO_LINES_RUNS`
//! (default 3) sets the repetitions of the printed figures.

use criterion::{Criterion, criterion_group};
use georef::app::vo::{Features, RawFrame, RawImage, VoSettings, VoStream};
use georef::vision::CameraModel;
use std::hint::black_box;

const W: usize = 1300;
const H: usize = 1030;
const FPS: f64 = 3.0;
/// Frames per run: the first 5 give no pair (tracks must be seen in 5 frames).
const FRAMES: usize = 14;
/// The budget of acceptance item 3 [ms per frame].
const BUDGET_MS: f64 = 20.0;

fn cpu() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

#[path = "common/highway.rs"]
mod highway;

fn render() -> (Vec<RawFrame>, CameraModel) {
    let times: Vec<f64> = (0..FRAMES).map(|i| 100.0 + i as f64 / FPS).collect();
    let (frames, camera) = highway::frames(&times, 9);
    let frames = frames
        .into_iter()
        .enumerate()
        .map(|(index, (t, data))| RawFrame {
            index,
            t,
            image: RawImage::BayerRggb {
                width: W,
                height: H,
                data,
            },
        })
        .collect();
    (frames, camera)
}

/// All frames through a fresh `VoStream`: the number of pairs out.
fn run(frames: &[RawFrame], camera: &CameraModel, s: &VoSettings) -> usize {
    let mut vo = VoStream::new(camera, s);
    let mut n = 0;
    for f in frames {
        n += usize::from(vo.push(f).unwrap_or_else(|e| panic!("{e}")).is_some());
    }
    n + vo.finish().len()
}

/// Thread CPU [ms] of one run: the first frame (it builds the per-run state, such
/// as the undistortion map), the frames from the first pair out on (each gives
/// one pair: a long run's steady state), and the whole run.
struct RunCost {
    first: f64,
    steady: Vec<f64>,
    total: f64,
}

fn run_timed(frames: &[RawFrame], camera: &CameraModel, s: &VoSettings) -> RunCost {
    let t0 = cpu();
    let mut vo = VoStream::new(camera, s);
    let mut cost = RunCost {
        first: 0.0,
        steady: Vec::new(),
        total: 0.0,
    };
    let mut paired = false;
    for (k, f) in frames.iter().enumerate() {
        let c0 = cpu();
        let out = vo.push(f).unwrap_or_else(|e| panic!("{e}"));
        let ms = (cpu() - c0) * 1e3;
        paired |= out.is_some();
        if k == 0 {
            cost.first = ms;
        } else if paired {
            cost.steady.push(ms);
        }
    }
    black_box(vo.finish());
    cost.total = (cpu() - t0) * 1e3;
    cost
}

fn settings(f: Features) -> VoSettings {
    VoSettings {
        features: f,
        ..VoSettings::default()
    }
}

fn bench(c: &mut Criterion) {
    let (frames, camera) = render();
    let runs: usize = std::env::var("VO_LINES_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let sets = [Features::Points, Features::Lines, Features::Both];
    // Per set: first frame, steady-state frames, whole run per frame [ms].
    let mut first = [0.0f64; 3];
    let mut steady: [Vec<f64>; 3] = Default::default();
    let mut per_frame = [0.0f64; 3];
    for _ in 0..runs {
        // Interleaved, so that load on the shared machine hits every set alike.
        for (k, f) in sets.iter().enumerate() {
            let c = run_timed(&frames, &camera, &settings(*f));
            first[k] += c.first / runs as f64;
            steady[k].extend(c.steady);
            per_frame[k] += c.total / (FRAMES * runs) as f64;
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "vo_lines: {FRAMES} DVC-1310C frames (1300×1030 Bayer, highway-a, 3 frames/s), one thread, thread CPU, mean of {runs} runs"
    );
    println!(
        "  steady: the frames from the first pair out on (one pair each, as in a long run); first frame: builds the per-run state"
    );
    let base = mean(&steady[0]);
    for (k, f) in sets.iter().enumerate() {
        let st = mean(&steady[k]);
        let added = st - base;
        println!(
            "  {:<6} steady {:6.2} ms/frame over {} frames ({:.2} × points){}; first frame {:6.2} ms; whole run {:6.2} ms/frame",
            f.as_str(),
            st,
            steady[k].len() / runs,
            st / base,
            if k == 0 {
                String::new()
            } else {
                format!(
                    ", added {added:.2} ms = {:.2} × the {BUDGET_MS} ms budget",
                    added / BUDGET_MS
                )
            },
            first[k],
            per_frame[k],
        );
    }
    let mut g = c.benchmark_group("vo_lines");
    g.sample_size(10);
    for f in sets {
        let s = settings(f);
        g.bench_function(f.as_str(), |b| b.iter(|| run(&frames, &camera, &s)));
    }
    g.finish();
}

criterion_group!(benches, bench);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
