//! Relative-motion estimation on 500 synthetic correspondences (KITTI-like
//! forward motion, 0.5 px noise, 30 % outliers).
//!
//! Criterion benchmarks: `vision_motion/eight_point` (the seed's solver on the
//! 350 inliers: the baseline), `five_point` (one minimal solve), `ransac` (MSAC
//! with the five-point solver), `refine` (Levenberg–Marquardt + covariance on the
//! inliers), `estimate_motion` (everything, including the degeneracy tests).
//! After criterion, a summary times the same operations with `Instant` (best of
//! interleaved rounds) and prints µs/op and ratios to the eight-point baseline.

use criterion::{Criterion, criterion_group};
use georef::vision::motion::geometry::{best_decomposition, eight_point, to_c0_c1};
use georef::vision::motion::ransac::{RansacParams, ransac_essential};
use georef::vision::motion::synthetic::{FOCAL_PX, Scene, frustum_points, project_scene};
use georef::vision::motion::{
    MinimalSolver, MotionOptions, estimate_motion, five_point::five_point, refine::refine,
};
use nalgebra::{Rotation3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

fn scene() -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let fov = Vector2::new(613.0 / FOCAL_PX, 185.0 / FOCAL_PX);
    let r = *Rotation3::from_euler_angles(0.002, 0.01, -0.001).matrix();
    let pts = frustum_points(&mut rng, 2000, 5.0, 60.0, fov);
    let mut s = project_scene(
        &mut rng,
        &pts,
        &r,
        &Vector3::new(0.02, 0.01, 1.5),
        0.5 / FOCAL_PX,
        0.3,
        fov,
    );
    s.x0.truncate(500);
    s.x1.truncate(500);
    s.is_outlier.truncate(500);
    s
}

struct Ops {
    s: Scene,
    inl: Vec<usize>,
    valid: Vec<usize>,
    params: RansacParams,
}

impl Ops {
    fn new() -> Self {
        let s = scene();
        let inl: Vec<usize> = (0..s.x0.len()).filter(|&i| !s.is_outlier[i]).collect();
        let valid = (0..s.x0.len()).collect();
        let o = MotionOptions::default();
        let params = RansacParams {
            threshold: o.threshold,
            max_iterations: o.max_iterations,
            confidence: o.confidence,
            seed: o.seed,
            solver: MinimalSolver::FivePoint,
            direction_gate: None,
        };
        Self {
            s,
            inl,
            valid,
            params,
        }
    }
    fn eight(&self) -> f64 {
        let a: Vec<_> = self.inl.iter().map(|&i| self.s.x0[i]).collect();
        let b: Vec<_> = self.inl.iter().map(|&i| self.s.x1[i]).collect();
        eight_point(&a, &b).map_or(0.0, |e| e[(0, 0)])
    }
    fn five(&self) -> usize {
        let a: [Vector2<f64>; 5] = std::array::from_fn(|k| self.s.x0[self.inl[k * 7]]);
        let b: [Vector2<f64>; 5] = std::array::from_fn(|k| self.s.x1[self.inl[k * 7]]);
        five_point(&a, &b).len()
    }
    fn ransac(&self) -> usize {
        ransac_essential(&self.s.x0, &self.s.x1, &self.valid, &self.params, None)
            .map_or(0, |r| r.n_inliers)
    }
    fn refine(&self) -> f64 {
        let a: Vec<_> = self.inl.iter().map(|&i| self.s.x0[i]).collect();
        let b: Vec<_> = self.inl.iter().map(|&i| self.s.x1[i]).collect();
        let Some(e) = eight_point(&a, &b) else {
            return 0.0;
        };
        let Some((r10, t1, _)) = best_decomposition(&e, &self.s.x0, &self.s.x1, &self.inl) else {
            return 0.0;
        };
        let (r, c) = to_c0_c1(&r10, &t1);
        refine(&r, &c, &self.s.x0, &self.s.x1, &self.inl, None, 20).map_or(0.0, |r| r.sigma)
    }
    fn full(&self) -> usize {
        estimate_motion(&self.s.x0, &self.s.x1, &MotionOptions::default()).n_inliers
    }
}

fn bench(c: &mut Criterion) {
    let ops = Ops::new();
    let mut g = c.benchmark_group("vision_motion");
    g.bench_function("eight_point", |b| b.iter(|| black_box(ops.eight())));
    g.bench_function("five_point", |b| b.iter(|| black_box(ops.five())));
    g.bench_function("ransac", |b| b.iter(|| black_box(ops.ransac())));
    g.bench_function("refine", |b| b.iter(|| black_box(ops.refine())));
    g.bench_function("estimate_motion", |b| b.iter(|| black_box(ops.full())));
    g.finish();
}

criterion_group!(benches, bench);

fn summary() {
    let ops = Ops::new();
    let time = |f: &dyn Fn()| -> f64 {
        let reps = 20;
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            best = best.min(t.elapsed().as_secs_f64() / reps as f64);
        }
        best * 1e6
    };
    let base = time(&|| {
        black_box(ops.eight());
    });
    let rows: [(&str, f64); 5] = [
        ("eight_point (baseline)", base),
        (
            "five_point",
            time(&|| {
                black_box(ops.five());
            }),
        ),
        (
            "ransac",
            time(&|| {
                black_box(ops.ransac());
            }),
        ),
        (
            "refine (eight-point start + LM)",
            time(&|| {
                black_box(ops.refine());
            }),
        ),
        (
            "estimate_motion",
            time(&|| {
                black_box(ops.full());
            }),
        ),
    ];
    println!("\nvision_motion summary (500 correspondences, 30 % outliers):");
    for (name, us) in rows {
        println!("  {name:34} {us:10.1} µs  {:7.1}× baseline", us / base);
    }
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    summary();
}
