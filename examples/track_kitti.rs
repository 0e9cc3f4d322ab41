//! Tracker statistics on a folder of grey PNG frames with KITTI poses:
//! `cargo run --release --example track_kitti -- DIR [FB_PX] [LEVELS] [HALF_WIN] [PREDICT]`
//! (DIR holds `image_0/*.png` and `poses.txt`; the KITTI-00 intrinsics are used).

use georef::vision::track::{FlowCheck, MIN_TRACK_LEN, Pinhole};
use georef::vision::{Tracker, TrackerConfig};
use nalgebra::{Matrix3, Vector2, Vector3};
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).map_or("../shared/data/kitti-odom-a", |s| s));
    let mut cfg = TrackerConfig {
        grid: (16, 5),
        ..TrackerConfig::default()
    };
    if let Some(v) = args.get(2) {
        cfg.fb_threshold_px = v.parse()?;
    }
    if let Some(v) = args.get(3) {
        cfg.levels = v.parse()?;
    }
    if let Some(v) = args.get(4) {
        cfg.lk.half_window = v.parse()?;
    }
    if let Some(v) = args.get(5) {
        cfg.predict = v.parse()?;
    }
    let cam = Pinhole {
        fx: 707.0912,
        fy: 707.0912,
        cx: 601.8873,
        cy: 183.1104,
    };
    let poses: Vec<(Matrix3<f64>, Vector3<f64>)> = std::fs::read_to_string(dir.join("poses.txt"))?
        .lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .filter_map(|s| s.parse().ok())
                .collect();
            (
                Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
                Vector3::new(v[3], v[7], v[11]),
            )
        })
        .collect();
    let mut files: Vec<_> = std::fs::read_dir(dir.join("image_0"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    files.sort();
    let mut tr = Tracker::new(cfg);
    let (mut att, mut fb, mut out, mut live, mut good, mut total, mut rej) = (0, 0, 0, 0, 0, 0, 0);
    let mut ms = Vec::new();
    let n = files.len().min(poses.len());
    for (k, f) in files[..n].iter().enumerate() {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(f)?));
        let mut r = dec.read_info()?;
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf)?;
        let t0 = std::time::Instant::now();
        let st = tr.process(&buf, info.width as usize, info.height as usize);
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        att += st.attempted;
        fb += st.lost_fb;
        out += st.lost_outside;
        live += tr.live().count();
        if k == 0 {
            continue;
        }
        let ((ra, pa), (rb, pb)) = (&poses[k - 1], &poses[k]);
        let r = rb.transpose() * ra;
        let t = rb.transpose() * (pa - pb);
        let e = t.cross_matrix() * r;
        let (xa, xb, _) = tr.correspondences(k as u64 - 1, k as u64, MIN_TRACK_LEN);
        let field = FlowCheck::default().check(&xa, &xb, &cam, Some(&r));
        for ((a, b), ok) in xa.iter().zip(&xb).zip(&field.consistent) {
            let (fa, fb): (Vector3<f64>, Vector3<f64>) = (cam.ray(a), cam.ray(b));
            let l = e * fa;
            let d = (fb.dot(&l) / Vector2::new(l.x, l.y).norm()).abs() * cam.fx;
            total += 1;
            good += (d < 1.0) as usize;
            rej += (!ok) as usize;
        }
    }
    ms.sort_by(f64::total_cmp);
    println!(
        "{n} frames: {:.0} live/frame, FB rejection {:.1} %, out of image {:.1} %, \
         epipolar < 1 px {:.1} % of {total} (≥ {MIN_TRACK_LEN} frames), flow check rejects {rej}, \
         median {:.1} ms/frame",
        live as f64 / n as f64,
        100.0 * fb as f64 / att as f64,
        100.0 * out as f64 / att as f64,
        100.0 * good as f64 / total.max(1) as f64,
        ms[ms.len() / 2]
    );
    Ok(())
}
