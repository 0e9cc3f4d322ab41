//! Renders one camera frame along highway-a and writes it demosaiced to
//! `target/render_frame.png` (plus the raw mosaic as `target/render_frame_bayer.png`).
//!
//! `cargo run --release --example render_frame [-- <time since start, s>]`

use georef::sim::camera::{CameraModel, CameraMount, Renderer, Scene, SceneParams, camera_pose};
use georef::sim::{Route, generate};
use georef::vision::{GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::BufWriter;

fn main() -> anyhow::Result<()> {
    let t_rel: f64 = std::env::args().nth(1).map_or(Ok(100.0), |s| s.parse())?;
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
    let mut r = Renderer::new(CameraModel::dvc1310c());
    let t = std::time::Instant::now();
    let img = r
        .render(&scene, &pose, st.t, &mut ChaCha8Rng::seed_from_u64(1))
        .to_vec();
    println!("rendered in {:?}", t.elapsed());
    let (w, h) = (1300usize, 1030usize);
    let mut gray = Vec::new();
    bayer_rggb_to_gray(&img, w, h, &mut gray);
    let corners = ShiTomasi::new().detect(&gray, w, h, &GoodFeatures::default());
    println!(
        "{} Shi–Tomasi corners (quality 0.01, min distance 10 px)",
        corners.len()
    );
    // Demosaic for viewing: each 2×2 quad's R, mean G, B, upsampled by 2.
    let mut rgb = vec![0u8; w * h * 3];
    for v in 0..h {
        for u in 0..w {
            let (u0, v0) = (u & !1, v & !1);
            let at = |x: usize, y: usize| img[y * w + x] as u16;
            let i = (v * w + u) * 3;
            rgb[i] = at(u0, v0) as u8;
            rgb[i + 1] = ((at(u0 + 1, v0) + at(u0, v0 + 1)) / 2) as u8;
            rgb[i + 2] = at(u0 + 1, v0 + 1) as u8;
        }
    }
    // Mark the corners.
    for c in &corners {
        let (x, y) = (c.x as usize, c.y as usize);
        for d in 0..5usize {
            for (xx, yy) in [
                (x + d, y),
                (x.wrapping_sub(d), y),
                (x, y + d),
                (x, y.wrapping_sub(d)),
            ] {
                if xx < w && yy < h {
                    let i = (yy * w + xx) * 3;
                    rgb[i..i + 3].copy_from_slice(&[255, 0, 255]);
                }
            }
        }
    }
    let write = |path: &str, data: &[u8], color: png::ColorType| -> anyhow::Result<()> {
        let mut enc = png::Encoder::new(
            BufWriter::new(std::fs::File::create(path)?),
            w as u32,
            h as u32,
        );
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(data)?;
        Ok(())
    };
    std::fs::create_dir_all("target")?;
    write("target/render_frame.png", &rgb, png::ColorType::Rgb)?;
    write(
        "target/render_frame_bayer.png",
        &img,
        png::ColorType::Grayscale,
    )?;
    // 2× zoom of the pavement just ahead of the van (lower centre), unmarked.
    let (cx, cy, cw, chh) = (450usize, 780usize, 400usize, 250usize);
    let mut zoom = vec![0u8; cw * chh * 12];
    for y in 0..2 * chh {
        for x in 0..2 * cw {
            let (u, v) = (cx + x / 2, cy + y / 2);
            let (u0, v0) = (u & !1, v & !1);
            let at = |x: usize, y: usize| img[y * w + x] as u16;
            let i = (y * 2 * cw + x) * 3;
            zoom[i] = at(u0, v0) as u8;
            zoom[i + 1] = ((at(u0 + 1, v0) + at(u0, v0 + 1)) / 2) as u8;
            zoom[i + 2] = at(u0 + 1, v0 + 1) as u8;
        }
    }
    let mut enc = png::Encoder::new(
        BufWriter::new(std::fs::File::create("target/render_frame_zoom.png")?),
        2 * cw as u32,
        2 * chh as u32,
    );
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&zoom)?;
    println!("wrote target/render_frame.png (zoom: target/render_frame_zoom.png)");
    Ok(())
}
