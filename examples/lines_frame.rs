//! Line segments on one frame, drawn for a look: a rendered DVC-1310C frame along
//! highway-a (2×2-binned grey as `georef vo` uses it, undistorted through the lens
//! model), or any 8-bit grey PNG taken as already undistorted (e.g. a KITTI frame).
//!
//! `cargo run --release --example lines_frame [-- <time since start, s> | <grey.png>]`
//! writes `target/lines_frame.png`: the detector's image with each segment in red,
//! a short green tick at its midpoint towards the brighter side.

use georef::sim::camera::{CameraModel, CameraMount, Renderer, Scene, SceneParams, camera_pose};
use georef::sim::{Route, generate};
use georef::vision::bayer_rggb_to_gray_half;
use georef::vision::lines::detect::{LineDetector, LineDetectorConfig};
use georef::vision::lines::undistort::UndistortMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::BufWriter;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let arg = std::env::args().nth(1).unwrap_or_else(|| "100".into());
    let (gray, w, h, map) = if arg.ends_with(".png") {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&arg)?));
        let mut r = dec.read_info()?;
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf)?;
        anyhow::ensure!(
            info.color_type == png::ColorType::Grayscale && info.bit_depth == png::BitDepth::Eight,
            "{arg}: not an 8-bit grey PNG"
        );
        let (w, h) = (info.width as usize, info.height as usize);
        buf.truncate(w * h);
        let cam = CameraModel::pinhole(w, h, 700.0);
        (buf, w, h, UndistortMap::new(&cam, 1.0, 0.0, w, h))
    } else {
        let t_rel: f64 = arg.parse()?;
        let route = Route::shipped("highway-a").ok_or(anyhow::anyhow!("no route"))??;
        let traj = generate(&route, 200.0, 356_400.0)?;
        let params = SceneParams::default();
        let scene = Scene::from_trajectory(&traj, &params, 1)?;
        let mount = CameraMount::survey_van(params.imu_height_m);
        let k = traj
            .epoch_index(traj.t0_sow + t_rel)
            .ok_or(anyhow::anyhow!("time outside the run"))?;
        let st = &traj.truth[k];
        let pose = camera_pose(st, &mount, &scene.frame);
        let cam = CameraModel::dvc1310c();
        let mut r = Renderer::new(cam);
        let img = r
            .render(&scene, &pose, st.t, &mut ChaCha8Rng::seed_from_u64(1))
            .to_vec();
        let mut g = Vec::new();
        bayer_rggb_to_gray_half(&img, cam.width, cam.height, &mut g);
        let (w, h) = (cam.width / 2, cam.height / 2);
        (g, w, h, UndistortMap::new(&cam, 2.0, 0.5, w, h))
    };
    let mut det = LineDetector::new(LineDetectorConfig::default()).map_err(anyhow::Error::msg)?;
    let mut buf = Vec::new();
    let t0 = Instant::now();
    let ideal = map.image(&gray, &mut buf).to_vec();
    let t_remap = t0.elapsed();
    let t1 = Instant::now();
    let segs = det.detect(&ideal, w, h, map.mask()).to_vec();
    let t_det = t1.elapsed();
    // Steady state: buffers in place.
    let runs = 10;
    let t2 = Instant::now();
    for _ in 0..runs {
        std::hint::black_box(det.detect(&ideal, w, h, map.mask()).len());
    }
    let t_steady = t2.elapsed() / runs;
    let long = segs.iter().filter(|s| s.length() >= 50.0).count();
    let med_sigma = {
        let mut s: Vec<f32> = segs.iter().map(|s| s.sigma_px).collect();
        s.sort_by(f32::total_cmp);
        s.get(s.len() / 2).copied().unwrap_or(0.0)
    };
    println!(
        "{w}x{h}: remap {:.2} ms, detect {:.2} ms ({:.2} ms first call), {} segments \
         ({long} ≥ 50 px), longest {:.0} px, median σ {med_sigma:.3} px",
        t_remap.as_secs_f64() * 1e3,
        t_steady.as_secs_f64() * 1e3,
        t_det.as_secs_f64() * 1e3,
        segs.len(),
        segs.first().map_or(0.0, |s| s.length())
    );
    let mut rgb: Vec<u8> = ideal.iter().flat_map(|&v| [v / 2 + 40; 3]).collect();
    let mut put = |x: f64, y: f64, c: [u8; 3]| {
        let (xi, yi) = (x.round(), y.round());
        if xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < h {
            let i = (yi as usize * w + xi as usize) * 3;
            rgb[i..i + 3].copy_from_slice(&c);
        }
    };
    for s in &segs {
        let n = s.length().ceil() as usize * 2;
        for k in 0..=n {
            let p = s.a + (s.b - s.a) * (k as f64 / n as f64);
            put(p.x, p.y, [255, 40, 40]);
        }
        let d = s.direction();
        let m = s.midpoint();
        for k in 1..=6 {
            put(m.x - d.y * k as f64, m.y + d.x * k as f64, [40, 255, 40]);
        }
    }
    std::fs::create_dir_all("target")?;
    let mut enc = png::Encoder::new(
        BufWriter::new(std::fs::File::create("target/lines_frame.png")?),
        w as u32,
        h as u32,
    );
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&rgb)?;
    println!("wrote target/lines_frame.png");
    Ok(())
}
