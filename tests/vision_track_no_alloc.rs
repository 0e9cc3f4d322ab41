//! The tracker's per-frame image work allocates nothing once warm: a counting
//! global allocator watches pyramid building and pyramidal LK (forward and
//! backward) over a sequence of frames after the first.
//!
//! One test only in this binary: the counter is process-wide.

// A global allocator is an `unsafe` trait; this test's counter is the only unsafe code.
#![allow(unsafe_code)]

use georef::vision::track::lk::{LkParams, LkScratch, Pyramid, track_point};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

#[derive(Debug)]
struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards every call to the system allocator unchanged; the counter is an
// atomic and allocates nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Relaxed) {
            ALLOCATIONS.fetch_add(1, Relaxed);
        }
        // SAFETY: the caller's contract is passed on as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Relaxed) {
            ALLOCATIONS.fetch_add(1, Relaxed);
        }
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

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
            COUNTING.store(true, Relaxed);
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
    COUNTING.store(false, Relaxed);
    assert!(tracked > 900, "{tracked}");
    assert_eq!(ALLOCATIONS.load(Relaxed), 0, "allocations after warm-up");
}
