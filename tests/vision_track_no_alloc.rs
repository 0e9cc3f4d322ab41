//! The tracker's per-frame image work allocates nothing once warm: a counting
//! global allocator watches pyramid building and pyramidal LK (forward and
//! backward) over a sequence of frames after the first.
//!
//! One test only in this binary: the counter is process-wide.

use georef::vision::track::lk::{LkParams, LkScratch, Pyramid, track_point};
mod common;
use common::counting_alloc::{self, Counting};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn frame(w: usize, h: usize, dx: f64) -> Vec<u8> {
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 - dx, (i / w) as f64);
            (128.0 + 50.0 * (0.21 * x).sin() * (0.17 * y + 0.3 * (0.05 * x).sin()).cos()) as u8
        })
        .collect()
}

#[test]
fn pyramid_and_lk_allocate_nothing_after_the_first_frame() {
    let (w, h) = (640, 480);
    let frames: Vec<Vec<u8>> = (0..6).map(|k| frame(w, h, 1.3 * k as f64)).collect();
    let (mut prev, mut cur) = (Pyramid::default(), Pyramid::default());
    let mut scratch = LkScratch::default();
    let params = LkParams::default();
    let pts: Vec<[f32; 2]> = (0..200)
        .map(|i| [40.0 + (i % 20) as f32 * 28.0, 40.0 + (i / 20) as f32 * 40.0])
        .collect();
    let mut tracked = 0usize;
    for (k, f) in frames.iter().enumerate() {
        // Counting starts once both pyramids and the scratch have been used.
        if k == 2 {
            counting_alloc::start();
        }
        std::mem::swap(&mut prev, &mut cur);
        cur.build(f, w, h, 4);
        if k == 0 {
            continue;
        }
        for p in &pts {
            if let Ok(q) = track_point(&prev, &cur, *p, *p, &params, &mut scratch) {
                let back = track_point(&cur, &prev, q, *p, &params, &mut scratch);
                tracked += back.is_ok() as usize;
            }
        }
    }
    let allocations = counting_alloc::stop();
    assert!(tracked > 900, "{tracked}");
    assert_eq!(allocations, 0, "allocations after warm-up");
}
