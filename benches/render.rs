//! Frames per second of the synthetic camera renderer (1300×1030 Bayer RGGB, DVC-1310C
//! lens) along highway-a at speed, plus the Shi–Tomasi count used by the acceptance
//! check. `cargo bench --bench render`; frames/s = 1 / (time per iteration).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use georef::sim::camera::{CameraModel, Renderer};
use georef::vision::{GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

#[path = "common/highway.rs"]
mod highway;

fn bench(c: &mut Criterion) {
    let hw = highway::Highway::new();
    let scene = &hw.scene;
    let mut renderer = Renderer::new(CameraModel::dvc1310c());
    // 3 frames per second (the thesis's camera rate) from t = 100 s on.
    let poses: Vec<_> = (0..30)
        .map(|i| hw.pose_at(100.0 + i as f64 / 3.0))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut g = c.benchmark_group("camera");
    g.sample_size(10);
    g.throughput(Throughput::Elements(1));
    let mut i = 0usize;
    g.bench_function("render_frame", |b| {
        b.iter(|| {
            let (pose, t) = &poses[i % poses.len()];
            i += 1;
            black_box(renderer.render(scene, pose, *t, &mut rng)[0])
        })
    });
    let mut gray = Vec::new();
    let mut st = ShiTomasi::new();
    g.bench_function("demosaic_and_shi_tomasi", |b| {
        b.iter(|| {
            bayer_rggb_to_gray(renderer.image(), 1300, 1030, &mut gray);
            black_box(st.detect(&gray, 1300, 1030, &GoodFeatures::default()).len())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
