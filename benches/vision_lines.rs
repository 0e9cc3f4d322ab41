//! Line detection on a rendered DVC-1310C frame (1300×1030 Bayer RGGB along
//! highway-a), one thread: 2×2-binned grey (as `georef vo`) and full resolution,
//! each undistorted through the lens model (`UndistortMap::remap`) then detected
//! (`LineDetector::detect`, buffers warm).
//!
//! `cargo bench --bench vision_lines`: prints segment counts, then criterion times
//! remap and detect separately for both resolutions.

use criterion::{Criterion, criterion_group};
use georef::vision::lines::detect::{LineDetector, LineDetectorConfig};
use georef::vision::lines::undistort::UndistortMap;
use georef::vision::{CameraModel, bayer_rggb_to_gray_half, bayer_rggb_to_gray_u8};
use std::hint::black_box;

#[path = "common/highway.rs"]
mod highway;

/// The frame 100 s along highway-a.
fn render() -> (Vec<u8>, CameraModel) {
    let (mut f, camera) = highway::frames(&[100.0], 1);
    (f.remove(0).1, camera)
}

fn bench(c: &mut Criterion) {
    let (mosaic, cam) = render();
    let (w, h) = (cam.width, cam.height);
    let mut half = Vec::new();
    bayer_rggb_to_gray_half(&mosaic, w, h, &mut half);
    let mut full = Vec::new();
    bayer_rggb_to_gray_u8(&mosaic, w, h, &mut full);
    let cases = [
        ("binned_650x515", half, w / 2, h / 2, 2.0, 0.5),
        ("full_1300x1030", full, w, h, 1.0, 0.5),
    ];
    let mut g = c.benchmark_group("vision_lines");
    g.sample_size(20);
    for (name, gray, gw, gh, scale, offset) in cases {
        let map = UndistortMap::new(&cam, scale, offset, gw, gh);
        let mut ideal = Vec::new();
        map.remap(&gray, &mut ideal);
        let mut det = LineDetector::new(LineDetectorConfig::default())
            .unwrap_or_else(|e| panic!("config: {e}"));
        let segs = det.detect(&ideal, gw, gh, map.mask());
        println!(
            "vision_lines {name}: {} segments ({} ≥ 50 px), longest {:.0} px",
            segs.len(),
            segs.iter().filter(|s| s.length() >= 50.0).count(),
            segs.first().map_or(0.0, |s| s.length())
        );
        let mut out = Vec::new();
        g.bench_function(format!("remap_{name}"), |b| {
            b.iter(|| map.remap(black_box(&gray), &mut out))
        });
        g.bench_function(format!("detect_{name}"), |b| {
            b.iter(|| black_box(det.detect(&ideal, gw, gh, map.mask()).len()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
