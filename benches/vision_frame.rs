//! The whole per-frame vision pipeline on DVC-1310C frames (1300×1030 Bayer RGGB)
//! rendered by the simulator at the camera's 3 frames/s along `highway-a`, on one
//! thread: demosaic → tracker (pyramid, pyramidal LK + forward–backward check,
//! replacement detection) → correspondences of the pair `georef vo` estimates at
//! this frame (≥ 5-frame tracks, lookahead 4) + undistortion → `estimate_motion`
//! (MSAC five-point, eight-point re-fit, LM refinement, model selection), the same
//! steps as `app::vo::estimate`.
//!
//! `cargo bench --bench vision_frame`: the breakdown (wall and thread CPU time per
//! stage, mean over the timed frames, and the whole against the 30 ms budget) is
//! printed first, then criterion times the whole frame. `VISION_FRAME_RUNS`
//! (default 5) sets the repetitions per timed frame.
//!
//! The sub-stages of `estimate_motion` (RANSAC, refinement, model selection) are
//! timed by calling the same public functions `estimate_motion` calls, on the same
//! correspondences, outside it; "rest" is the whole minus their sum.

use criterion::{BatchSize, Criterion, criterion_group};
use georef::vision::motion::degeneracy::{fit_homography, fit_rotation};
use georef::vision::motion::geometry::{best_decomposition, eight_point, to_c0_c1};
use georef::vision::motion::ransac::{RansacParams, ransac_essential};
use georef::vision::motion::refine::refine;
use georef::vision::motion::{MotionOptions, estimate_motion};
use georef::vision::{CameraModel, Tracker, TrackerConfig, bayer_rggb_to_gray_u8};
use nalgebra::Vector2;
use std::hint::black_box;
use std::time::Instant;

const W: usize = 1300;
const H: usize = 1030;

/// The default (`vision.bin = 0`) bins these frames 2×2 (the tracker on 650×515
/// Bayer quads); `VISION_FRAME_BIN=1` times the full image, `=2` forces the bins.
fn bin() -> usize {
    let b = match std::env::var("VISION_FRAME_BIN").as_deref() {
        Ok("1") => 1,
        Ok("2") => 2,
        _ => 0,
    };
    georef::vision::config::resolve_bin(b, W, H)
}

/// The tracker's grey image of a mosaic, and its size.
fn to_gray(mosaic: &[u8], gray: &mut Vec<u8>) -> (usize, usize) {
    if bin() == 2 {
        georef::vision::bayer_rggb_to_gray_half(mosaic, W, H, gray);
        (W / 2, H / 2)
    } else {
        bayer_rggb_to_gray_u8(mosaic, W, H, gray);
        (W, H)
    }
}
/// The camera's frame rate [frames/s].
const FPS: f64 = 3.0;
/// Frames processed before the first timed one (≥ 5 so that ≥ 5-frame tracks exist).
const WARM: usize = 6;
/// Frames timed.
const TIMED: usize = 8;
/// Tracks used for motion are seen in at least this many frames (`georef vo`).
const MIN_TRACK_LEN: usize = 5;
/// The budget of the acceptance item [ms].
const BUDGET_MS: f64 = 30.0;

/// Thread CPU time [s]: on a loaded shared machine the wall time includes waiting
/// for a core.
fn cpu() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

/// Wall and thread CPU time of `f` [s].
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let c0 = cpu();
    let t0 = Instant::now();
    let out = f();
    let wall = t0.elapsed().as_secs_f64();
    (out, wall, cpu() - c0)
}

struct Sequence {
    mosaics: Vec<Vec<u8>>,
    camera: CameraModel,
}

#[path = "common/highway.rs"]
mod highway;

fn render_sequence() -> Sequence {
    let times: Vec<f64> = (0..WARM + TIMED).map(|i| 100.0 + i as f64 / FPS).collect();
    let (frames, camera) = highway::frames(&times, 9);
    Sequence {
        mosaics: frames.into_iter().map(|f| f.1).collect(),
        camera,
    }
}

/// The pair `georef vo` estimates once frame `k` is in (lookahead `MIN_TRACK_LEN − 1`).
fn pair_of(k: u64) -> (u64, u64) {
    let a = k - MIN_TRACK_LEN as u64;
    (a, a + 1)
}

/// Correspondences of the pair estimated at frame `k`, undistorted and normalised.
fn normalized_pair(
    tr: &Tracker,
    camera: &CameraModel,
    k: u64,
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    let (a, b) = pair_of(k);
    let (pa, pb, _) = tr.correspondences(a, b, MIN_TRACK_LEN);
    // As `georef vo`: the Bayer window mean at u is centred at sensor u + ½, and the
    // epipolar geometry holds for undistorted coordinates.
    let norm =
        |p: &Vector2<f64>| camera.undistort(camera.pixel_to_normalized(p + Vector2::repeat(0.5)));
    let x0 = pa.iter().map(norm).collect();
    let x1 = pb.iter().map(norm).collect();
    (x0, x1)
}

/// One frame through the whole pipeline; returns (tracks carried, correspondences, inliers).
fn frame(
    tr: &mut Tracker,
    camera: &CameraModel,
    mosaic: &[u8],
    gray: &mut Vec<u8>,
    opts: &MotionOptions,
) -> (usize, usize, usize) {
    let (w, h) = to_gray(mosaic, gray);
    let st = tr.process(gray, w, h);
    let k = tr.frame().unwrap_or(0);
    let (x0, x1) = normalized_pair(tr, camera, k);
    let m = estimate_motion(&x0, &x1, opts);
    (st.tracked, x0.len(), m.n_inliers)
}

/// Stage times of one frame [s]: (wall, CPU) per stage.
#[derive(Default, Clone, Copy)]
struct Times {
    demosaic: (f64, f64),
    tracker: (f64, f64),
    pyramid: f64,
    lk: f64,
    detect: f64,
    corr: (f64, f64),
    motion: (f64, f64),
    ransac: (f64, f64),
    refine: (f64, f64),
    select: (f64, f64),
    whole: (f64, f64),
}

fn add(a: &mut (f64, f64), b: (f64, f64)) {
    a.0 += b.0;
    a.1 += b.1;
}

/// The sub-stages of `estimate_motion`, called as it calls them, timed separately.
fn motion_substages(x0: &[Vector2<f64>], x1: &[Vector2<f64>], opts: &MotionOptions, t: &mut Times) {
    let valid: Vec<usize> = (0..x0.len()).collect();
    let th = opts.threshold;
    let params = RansacParams {
        threshold: th,
        max_iterations: opts.max_iterations,
        confidence: opts.confidence,
        seed: opts.seed,
        solver: opts.solver,
        direction_gate: None,
    };
    let (rs, w, c) = timed(|| ransac_essential(x0, x1, &valid, &params, None));
    add(&mut t.ransac, (w, c));
    if let Some(rs) = rs {
        let (_, w, c) = timed(|| {
            let idx: Vec<usize> = (0..x0.len()).filter(|&i| rs.inliers[i]).collect();
            let a: Vec<_> = idx.iter().map(|&i| x0[i]).collect();
            let b: Vec<_> = idx.iter().map(|&i| x1[i]).collect();
            let e = eight_point(&a, &b).unwrap_or(rs.e);
            best_decomposition(&e, x0, x1, &idx).and_then(|(r10, t1, _)| {
                let (r, c) = to_c0_c1(&r10, &t1);
                refine(&r, &c, x0, x1, &idx, None, opts.max_refine_iterations)
                    .map(|rf| rf.iterations)
            })
        });
        add(&mut t.refine, (w, c));
    }
    let th_t = th * 1.6;
    let (_, w, c) = timed(|| {
        let r = fit_rotation(x0, x1, &valid, th_t, opts.seed ^ 0x0123_4567, None);
        let h = fit_homography(x0, x1, &valid, th_t, opts.seed ^ 0x89ab_cdef);
        black_box((r.map(|m| m.n_inliers), h.map(|m| m.n_inliers)))
    });
    add(&mut t.select, (w, c));
}

fn breakdown(seq: &Sequence, warm: &Tracker, opts: &MotionOptions) {
    let runs: usize = std::env::var("VISION_FRAME_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
        .max(1);
    let mut sum = Times::default();
    let mut worst_cpu: f64 = 0.0;
    let (mut tracks, mut live, mut corr, mut inl) = (0usize, 0usize, 0usize, 0usize);
    let (mut min_corr, mut min_inl) = (usize::MAX, usize::MAX);
    let mut gray = Vec::new();
    let mut state = warm.clone();
    for mosaic in &seq.mosaics[WARM..] {
        let mut next = None;
        for _ in 0..runs {
            let mut tr = state.clone();
            let mut t = Times::default();
            let c0 = cpu();
            let t0 = Instant::now();
            let ((gw, gh), w, c) = timed(|| to_gray(mosaic, &mut gray));
            t.demosaic = (w, c);
            let (st, w, c) = timed(|| tr.process(&gray, gw, gh));
            t.tracker = (w, c);
            let k = tr.frame().unwrap_or(0);
            let ((x0, x1), w, c) = timed(|| normalized_pair(&tr, &seq.camera, k));
            t.corr = (w, c);
            let (m, w, c) = timed(|| estimate_motion(&x0, &x1, opts));
            t.motion = (w, c);
            t.whole = (t0.elapsed().as_secs_f64(), cpu() - c0);
            let s = tr.stage_times();
            (t.pyramid, t.lk, t.detect) = (s.pyramid_s, s.track_s, s.detect_s);
            motion_substages(&x0, &x1, opts, &mut t);
            worst_cpu = worst_cpu.max(t.whole.1);
            for (a, b) in [
                (&mut sum.demosaic, t.demosaic),
                (&mut sum.tracker, t.tracker),
                (&mut sum.corr, t.corr),
                (&mut sum.motion, t.motion),
                (&mut sum.ransac, t.ransac),
                (&mut sum.refine, t.refine),
                (&mut sum.select, t.select),
                (&mut sum.whole, t.whole),
            ] {
                add(a, b);
            }
            sum.pyramid += t.pyramid;
            sum.lk += t.lk;
            sum.detect += t.detect;
            tracks += st.tracked;
            live += tr.live().count();
            corr += x0.len();
            inl += m.n_inliers;
            min_corr = min_corr.min(x0.len());
            min_inl = min_inl.min(m.n_inliers);
            next = Some(tr);
        }
        if let Some(tr) = next {
            state = tr;
        }
    }
    let n = (runs * TIMED) as f64;
    let ms = |s: f64| 1e3 * s / n;
    let row = |name: &str, (w, c): (f64, f64)| {
        println!("  {name:44} {:8.2} {:8.2}", ms(w), ms(c));
    };
    println!(
        "\nvision_frame: {TIMED} DVC-1310C frames 1300x1030 Bayer RGGB at {FPS} frames/s \
         (highway-a from t0+100 s + {WARM}/3 s, tracker warmed over {WARM} frames), \
         {runs} runs each, one thread; mean per frame"
    );
    println!(
        "  per frame: {:.0} tracks carried, {:.0} live after detection, {:.0} correspondences \
         (≥ {MIN_TRACK_LEN}-frame tracks; min {min_corr}), {:.0} inliers (min {min_inl})",
        tracks as f64 / n,
        live as f64 / n,
        corr as f64 / n,
        inl as f64 / n
    );
    println!("  {:44} {:>8} {:>8}", "stage", "wall ms", "CPU ms");
    row("demosaic (bayer_rggb_to_gray_u8)", sum.demosaic);
    row("tracker.process", sum.tracker);
    println!("    {:42} {:8.2}", "pyramid (wall)", ms(sum.pyramid));
    println!(
        "    {:42} {:8.2}",
        "LK + forward-backward (wall)",
        ms(sum.lk)
    );
    println!(
        "    {:42} {:8.2}",
        "replacement detection (wall)",
        ms(sum.detect)
    );
    row("correspondences + undistortion", sum.corr);
    row("estimate_motion", sum.motion);
    println!("    separately timed sub-stages:");
    row("  RANSAC (MSAC five-point)", sum.ransac);
    row("  eight-point re-fit + decomposition + LM", sum.refine);
    row("  model selection (rotation + homography fits)", sum.select);
    let rest = (
        sum.motion.0 - sum.ransac.0 - sum.refine.0 - sum.select.0,
        sum.motion.1 - sum.ransac.1 - sum.refine.1 - sum.select.1,
    );
    row("  rest (re-selection rounds, GRIC, ...)", rest);
    row("whole frame", sum.whole);
    println!(
        "  whole / {BUDGET_MS} ms budget: {:.2} (CPU), {:.2} (wall); worst frame {:.2} ms CPU",
        ms(sum.whole.1) / BUDGET_MS,
        ms(sum.whole.0) / BUDGET_MS,
        1e3 * worst_cpu
    );
}

fn bench(c: &mut Criterion) {
    let seq = render_sequence();
    let opts = MotionOptions::default();
    let mut warm = Tracker::new(TrackerConfig::default());
    let mut gray = Vec::new();
    for m in &seq.mosaics[..WARM] {
        let (gw, gh) = to_gray(m, &mut gray);
        warm.process(&gray, gw, gh);
    }
    breakdown(&seq, &warm, &opts);

    let mut g = c.benchmark_group("vision_frame");
    g.sample_size(20);
    g.bench_function("frame_1300x1030", |b| {
        b.iter_batched(
            || warm.clone(),
            |mut tr| {
                black_box(frame(
                    &mut tr,
                    &seq.camera,
                    &seq.mosaics[WARM],
                    &mut gray,
                    &opts,
                ))
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
