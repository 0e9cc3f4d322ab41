use super::*;
use nalgebra::{Matrix3, Rotation3, Vector3};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Band-limited texture (periods 9 … 70 px) in 30 … 225 DN.
fn texture(x: f64, y: f64) -> f64 {
    let mut v = 0.0;
    let mut amp = 1.0;
    let mut f = 0.09;
    for k in 0..5 {
        let kf = k as f64;
        v += amp
            * ((f * x + 1.3 * kf + 0.4 * (0.7 * f * y).sin()).sin()
                * (f * 1.21 * y + 0.5 * kf).cos()
                + 0.5 * (f * 0.8 * (x + y) + kf).sin());
        amp *= 0.75;
        f *= 1.6;
    }
    (128.0 + 30.0 * v).clamp(0.0, 255.0)
}

/// Image whose pixel (u, v) shows texture(map(u, v)).
fn image(w: usize, h: usize, map: impl Fn(f64, f64) -> (f64, f64)) -> Vec<u8> {
    (0..w * h)
        .map(|i| {
            let (x, y) = map((i % w) as f64, (i / w) as f64);
            texture(x, y).round() as u8
        })
        .collect()
}

fn pyramid(img: &[u8], w: usize, h: usize) -> Pyramid {
    let mut p = Pyramid::default();
    p.build(img, w, h, 4);
    p
}

/// Worst and RMS LK error over a grid of points for a frame pair whose true
/// motion is `truth(x, y)` (frame a → frame b).
fn lk_errors(
    a: &[u8],
    b: &[u8],
    w: usize,
    h: usize,
    truth: impl Fn(f64, f64) -> (f64, f64),
) -> (f64, f64) {
    let (pa, pb) = (pyramid(a, w, h), pyramid(b, w, h));
    let mut s = LkScratch::default();
    let (mut worst, mut sq, mut n) = (0.0f64, 0.0f64, 0);
    for gy in 0..6 {
        for gx in 0..8 {
            let (x, y) = (40.0 + gx as f64 * 30.0, 40.0 + gy as f64 * 30.0);
            let q = lk::track_point(
                &pa,
                &pb,
                [x as f32, y as f32],
                [x as f32, y as f32],
                &LkParams::default(),
                &mut s,
            )
            .unwrap_or_else(|e| panic!("({x}, {y}): {e:?}"));
            let (tx, ty) = truth(x, y);
            let e = (q[0] as f64 - tx).hypot(q[1] as f64 - ty);
            worst = worst.max(e);
            sq += e * e;
            n += 1;
        }
    }
    assert_eq!(n, 48);
    (worst, (sq / n as f64).sqrt())
}

fn lk_error(a: &[u8], b: &[u8], w: usize, h: usize, truth: impl Fn(f64, f64) -> (f64, f64)) -> f64 {
    lk_errors(a, b, w, h, truth).0
}

#[test]
fn lk_recovers_subpixel_and_large_shifts() {
    let (w, h) = (320, 240);
    let a = image(w, h, |x, y| (x, y));
    for (sx, sy) in [(0.37, -0.21), (1.5, 0.75), (-4.3, 2.6), (9.7, -6.2)] {
        // Frame b shows the texture moved by (sx, sy).
        let b = image(w, h, |x, y| (x - sx, y - sy));
        let e = lk_error(&a, &b, w, h, |x, y| (x + sx, y + sy));
        assert!(e < 0.05, "shift ({sx}, {sy}): worst error {e} px");
    }
}

#[test]
fn lk_follows_a_small_rotation() {
    let (w, h) = (320, 240);
    let (cx, cy) = (160.0, 120.0);
    let a = image(w, h, |x, y| (x, y));
    // Worst / RMS bounds [px]: a translation-only window sees the rotation as a
    // shear of ±r·θ across it, which grows the error with θ.
    for (deg, worst_max, rms_max) in [(0.5f64, 0.05, 0.03), (1.0, 0.1, 0.05)] {
        let th = deg.to_radians();
        // b(x) = a(R⁻¹(x − c) + c): a point p of a appears at R(p − c) + c.
        let b = image(w, h, |x, y| {
            let (dx, dy) = (x - cx, y - cy);
            (
                cx + th.cos() * dx + th.sin() * dy,
                cy - th.sin() * dx + th.cos() * dy,
            )
        });
        let (worst, rms) = lk_errors(&a, &b, w, h, |x, y| {
            let (dx, dy) = (x - cx, y - cy);
            (
                cx + th.cos() * dx - th.sin() * dy,
                cy + th.sin() * dx + th.cos() * dy,
            )
        });
        assert!(
            worst < worst_max && rms < rms_max,
            "{deg}°: worst {worst} px, rms {rms} px"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    #[test]
    fn lk_error_is_below_5_hundredths_for_any_subpixel_shift(sx in -3.0f64..3.0, sy in -3.0f64..3.0) {
        let (w, h) = (320, 240);
        let a = image(w, h, |x, y| (x, y));
        let b = image(w, h, |x, y| (x - sx, y - sy));
        let e = lk_error(&a, &b, w, h, |x, y| (x + sx, y + sy));
        prop_assert!(e < 0.05, "shift ({}, {}): {} px", sx, sy, e);
    }
}

#[test]
fn flat_window_is_refused() {
    let (w, h) = (128, 96);
    let flat = vec![90u8; w * h];
    let p = pyramid(&flat, w, h);
    let mut s = LkScratch::default();
    let r = lk::track_point(
        &p,
        &p,
        [64.0, 48.0],
        [64.0, 48.0],
        &LkParams::default(),
        &mut s,
    );
    assert_eq!(r, Err(LkFailure::Flat));
    let a = image(w, h, |x, y| (x, y));
    let p = pyramid(&a, w, h);
    let r = lk::track_point(
        &p,
        &p,
        [2.0, 48.0],
        [2.0, 48.0],
        &LkParams::default(),
        &mut s,
    );
    assert_eq!(r, Err(LkFailure::OutOfImage));
}

fn small_config() -> TrackerConfig {
    TrackerConfig {
        max_features: 200,
        grid: (8, 6),
        min_distance_px: 10.0,
        ..TrackerConfig::default()
    }
}

#[test]
fn forward_backward_check_rejects_an_occluded_patch() {
    let (w, h) = (320, 240);
    let (sx, sy) = (2.0, 1.0);
    let a = image(w, h, |x, y| (x, y));
    let mut b = image(w, h, |x, y| (x - sx, y - sy));
    // An occluder (random noise) over [120, 200) × [80, 160) of frame b.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for v in 80..160 {
        for u in 120..200 {
            b[v * w + u] = rng.random_range(0..=255u8);
        }
    }
    let mut tr = Tracker::new(small_config());
    let s0 = tr.process(&a, w, h);
    assert!(s0.detected >= 150, "{s0:?}");
    let starts: Vec<(TrackId, [f32; 2])> = tr.live().map(|t| (t.id, t.positions[0])).collect();
    let s1 = tr.process(&b, w, h);
    let r = (LkParams::default().half_window + 2) as f32;
    let (mut inside, mut inside_lost, mut outside, mut outside_kept) = (0, 0, 0, 0);
    for (id, p) in &starts {
        let t = tr
            .tracks()
            .iter()
            .find(|t| t.id == *id)
            .unwrap_or_else(|| panic!("track {id:?} forgotten"));
        let q = [p[0] + sx as f32, p[1] + sy as f32];
        let b = 12.0 + 1.0; // border_px and a pixel of slack
        // Coarse pyramid levels see the occluder from further away; 24 px of
        // clearance keeps it out of the level-0 and level-1 windows.
        let m = 24.0;
        let clear = |p: [f32; 2]| {
            (p[0] >= b && p[1] >= b && p[0] < w as f32 - b && p[1] < h as f32 - b)
                && (p[0] + m < 120.0 || p[0] - m >= 200.0 || p[1] + m < 80.0 || p[1] - m >= 160.0)
        };
        let buried = |p: [f32; 2]| {
            p[0] - r >= 120.0 && p[0] + r < 200.0 && p[1] - r >= 80.0 && p[1] + r < 160.0
        };
        if clear(*p) && clear(q) {
            outside += 1;
            if let Some(got) = t.position(1) {
                outside_kept += 1;
                assert!(
                    (got.x - q[0] as f64).hypot(got.y - q[1] as f64) < 0.05,
                    "{got} vs {q:?}"
                );
            }
        } else if buried(q) {
            inside += 1;
            if t.position(1).is_none() {
                inside_lost += 1;
            }
        }
    }
    assert!(outside > 80 && inside >= 5, "{outside} {inside}");
    assert!(
        outside_kept * 100 >= outside * 95,
        "{outside_kept}/{outside}"
    );
    assert_eq!(inside_lost, inside, "{s1:?}");
    assert!(s1.lost_fb >= inside / 2, "{s1:?}");
    // Without the check the buried tracks survive (LK converges somewhere).
    let mut tr = Tracker::new(TrackerConfig {
        fb_threshold_px: f32::INFINITY,
        ..small_config()
    });
    tr.process(&a, w, h);
    let s1_nofb = tr.process(&b, w, h);
    assert!(s1_nofb.tracked > s1.tracked, "{s1_nofb:?} vs {s1:?}");
}

#[test]
fn tracks_grow_and_correspondences_wait_for_min_track_len() {
    let (w, h) = (320, 240);
    let (vx, vy) = (1.5, 0.5);
    let mut tr = Tracker::new(small_config());
    let mut first_ids = Vec::new();
    for k in 0..8u64 {
        let kf = k as f64;
        let img = image(w, h, |x, y| (x - vx * kf, y - vy * kf));
        let st = tr.process(&img, w, h);
        assert_eq!(tr.frame(), Some(k));
        if k == 0 {
            first_ids = tr.live().map(|t| t.id).collect();
        } else {
            let (a, b, ids) = tr.correspondences(k - 1, k, MIN_TRACK_LEN);
            if k < 4 {
                assert!(a.is_empty(), "frame {k}: {} correspondences", a.len());
            } else {
                assert!(a.len() > 100, "frame {k}: {st:?}");
                for ((pa, pb), id) in a.iter().zip(&b).zip(&ids) {
                    let d = pb - pa;
                    assert!(
                        (d.x - vx).abs() < 0.05 && (d.y - vy).abs() < 0.05,
                        "{id:?} {d}"
                    );
                }
            }
        }
        // Tracks found in frame 0 that never hit the border stay the same tracks.
        for t in tr.live() {
            assert_eq!(t.age as u64, k - t.first_frame + 1);
        }
    }
    let (a0, a7, ids) = tr.correspondences(0, 7, MIN_TRACK_LEN);
    assert!(ids.iter().all(|id| first_ids.contains(id)));
    assert!(ids.len() > 100);
    for (p, q) in a0.iter().zip(&a7) {
        assert!(((q - p) - Vector2::new(7.0 * vx, 7.0 * vy)).norm() < 0.1);
    }
    // No track is reported before it has been seen min_track_len times.
    assert!(tr.correspondences(6, 7, 100).0.is_empty());
}

#[test]
fn masks_keep_features_out() {
    let tri = MaskRegion::Polygon(vec![[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]);
    assert!(tri.contains(2.0, 2.0) && !tri.contains(6.0, 6.0) && !tri.contains(-1.0, 1.0));
    let (w, h) = (320, 240);
    let hood = MaskRegion::Rect {
        x0: 0.0,
        y0: 180.0,
        x1: 320.0,
        y1: 240.0,
    };
    let corner = MaskRegion::Polygon(vec![[0.0, 0.0], [120.0, 0.0], [0.0, 90.0]]);
    let mut tr = Tracker::new(TrackerConfig {
        mask: vec![hood.clone(), corner.clone()],
        ..small_config()
    });
    for k in 0..6 {
        // Texture moving down: tracks run into the hood and must end there.
        let img = image(w, h, |x, y| (x, y - 4.0 * k as f64));
        tr.process(&img, w, h);
        assert!(tr.live().count() > 50);
        for t in tr.live() {
            let p = t.positions[t.positions.len() - 1];
            let (x, y) = (p[0] as f64, p[1] as f64);
            assert!(!hood.contains(x, y) && !corner.contains(x, y), "{p:?}");
        }
        if k > 0 {
            assert!(tr.stats().lost_border > 0, "frame {k}: {:?}", tr.stats());
        }
    }
}

#[test]
fn grid_spreads_features_over_the_image() {
    let (w, h) = (320, 240);
    let img = image(w, h, |x, y| (x, y));
    let mut tr = Tracker::new(small_config());
    tr.process(&img, w, h);
    let mut cells = [[0usize; 8]; 6];
    for t in tr.live() {
        let p = t.positions[0];
        let (cx, cy) = (
            ((p[0] as usize - 12) * 8 / (w - 24)).min(7),
            ((p[1] as usize - 12) * 6 / (h - 24)).min(5),
        );
        cells[cy][cx] += 1;
    }
    let filled = cells.iter().flatten().filter(|&&c| c > 0).count();
    assert!(filled >= 46, "{cells:?}");
    assert!(cells.iter().flatten().all(|&c| c <= 4), "{cells:?}");
    // Pairwise min distance.
    let pts: Vec<[f32; 2]> = tr.live().map(|t| t.positions[0]).collect();
    for (i, p) in pts.iter().enumerate() {
        for q in &pts[i + 1..] {
            assert!((p[0] - q[0]).hypot(p[1] - q[1]) >= 10.0);
        }
    }
}

/// Synthetic forward motion: the FOE is K·t/t_z, outliers are flagged.
#[test]
fn flow_check_finds_the_focus_of_expansion_and_outliers() {
    let cam = Pinhole {
        fx: 700.0,
        fy: 700.0,
        cx: 600.0,
        cy: 180.0,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // Camera b = camera a moved by t (in a) and turned: v_cb = R_cb_ca (v_ca − t).
    let t_a = Vector3::new(0.05, -0.02, 1.0);
    let r_cb_ca: Matrix3<f64> = *Rotation3::from_euler_angles(0.004, -0.012, 0.002).matrix();
    let (mut xa, mut xb, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    while xa.len() < 400 {
        let p = Vector3::new(
            rng.random_range(-15.0..15.0),
            rng.random_range(-3.0..2.0),
            rng.random_range(4.0..60.0),
        );
        let pb = r_cb_ca * (p - t_a);
        let (a, b) = (cam.project(&p), cam.project(&pb));
        if !(0.0..1226.0).contains(&a.x) || !(0.0..370.0).contains(&a.y) || pb.z < 1.0 {
            continue;
        }
        let outlier = xa.len() % 10 == 0;
        let b = if outlier {
            a + Vector2::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0))
        } else {
            b + Vector2::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3))
        };
        xa.push(a);
        xb.push(b);
        truth.push(!outlier);
    }
    let field = FlowCheck::default().check(&xa, &xb, &cam, Some(&r_cb_ca));
    let foe = field.foe.unwrap_or_else(|| panic!("no FOE"));
    let foe_true = cam.project(&t_a);
    assert!((foe - foe_true).norm() < 5.0, "{foe} vs {foe_true}");
    let flow_len = |i: usize| (xb[i] - xa[i]).norm();
    let (mut kept_in, mut n_in, mut caught, mut n_out) = (0, 0, 0, 0);
    for (i, (&inlier, &ok)) in truth.iter().zip(&field.consistent).enumerate() {
        if inlier {
            n_in += 1;
            kept_in += ok as usize;
        } else if flow_len(i) >= 3.0 {
            n_out += 1;
            caught += (!ok) as usize;
        }
    }
    assert!(kept_in as f64 >= 0.98 * n_in as f64, "{kept_in}/{n_in}");
    assert!(caught as f64 >= 0.7 * n_out as f64, "{caught}/{n_out}");
    // Without derotation the 0.7° yaw shifts the flow sideways; the check then
    // loses inliers (why the gyro prediction is worth passing).
    let raw = FlowCheck::default().check(&xa, &xb, &cam, None);
    let raw_kept = (0..xa.len())
        .filter(|&i| truth[i] && raw.consistent[i])
        .count();
    assert!(raw_kept < kept_in, "{raw_kept} vs {kept_in}");
}

/// Epipolar distance [px] of x_b from the line F·x_a, F = K⁻ᵀ [t]× R K⁻¹, for
/// rays related by f_b ∝ R f_a + t.
fn epipolar_px(
    cam: &Pinhole,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    xa: &Vector2<f64>,
    xb: &Vector2<f64>,
) -> f64 {
    let e = t.cross_matrix() * r;
    let (fa, fb) = (cam.ray(xa), cam.ray(xb));
    let l = e * fa; // line in normalised coordinates of b
    let d = fb.dot(&l) / (l.x * l.x + l.y * l.y).sqrt();
    d.abs() * cam.fx
}

/// Rendered DVC-1310C frames of the simulator at 20 Hz on the camera test route:
/// tracks per frame, rejection rates and the epipolar error against the true
/// camera poses (through the exact lens model).
#[test]
fn tracks_rendered_frames_consistently_with_the_true_motion() {
    use crate::sim::camera::{
        CameraModel, CameraMount, Renderer, Scene, SceneParams, camera_pose, test_route,
    };
    use crate::sim::generate;
    use crate::vision::bayer_rggb_to_gray_u8;
    let traj = generate(&test_route(), 200.0, 356_400.0).unwrap_or_else(|e| panic!("{e}"));
    let params = SceneParams::default();
    let scene = Scene::from_trajectory(&traj, &params, 2024).unwrap_or_else(|e| panic!("{e}"));
    let mount = CameraMount::survey_van(params.imu_height_m);
    let model = CameraModel::dvc1310c();
    let mut renderer = Renderer::new(model);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut tr = Tracker::new(TrackerConfig {
        // The hood / dashboard of the survey van's render sits at the bottom.
        mask: vec![MaskRegion::Rect {
            x0: 0.0,
            y0: 960.0,
            x1: 1300.0,
            y1: 1030.0,
        }],
        ..TrackerConfig::default()
    });
    let mut gray = Vec::new();
    let mut poses = Vec::new();
    let (mut attempted, mut lost_fb, mut live_sum) = (0, 0, 0);
    let frames = 10;
    for f in 0..frames {
        let s = &traj.truth[200 + 10 * f];
        let pose = camera_pose(s, &mount, &scene.frame);
        let img = renderer.render(&scene, &pose, s.t, &mut rng);
        bayer_rggb_to_gray_u8(img, 1300, 1030, &mut gray);
        let st = tr.process(&gray, 1300, 1030);
        attempted += st.attempted;
        lost_fb += st.lost_fb;
        live_sum += tr.live().count();
        poses.push(pose);
    }
    // Epipolar error through the exact lens: rays of sensor pixels.
    let ray = |p: &Vector2<f64>| {
        let r = model.pixel_ray(p + Vector2::new(BAYER_GRAY_OFFSET_PX, BAYER_GRAY_OFFSET_PX));
        r / r.z
    };
    let (mut good, mut total) = (0usize, 0usize);
    for k in 1..frames as u64 {
        let (pa, pb) = (&poses[k as usize - 1], &poses[k as usize]);
        // v_cb = R_cb_ca v_ca + t: R_cb_ca = C_lcbᵀ C_lca, t = C_lcbᵀ (p_a − p_b).
        let r = pb.c_lc.transpose() * pa.c_lc;
        let t = pb.c_lc.transpose() * (pa.p_l - pb.p_l);
        let (xa, xb, _) = tr.correspondences(k - 1, k, 1);
        let unit = Pinhole {
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
        };
        for (a, b) in xa.iter().zip(&xb) {
            let (fa, fb) = (ray(a), ray(b));
            // 1650 px per unit of the normalised plane (the lens's focal length).
            let e = epipolar_px(&unit, &r, &t, &fa.xy(), &fb.xy()) * 1650.0;
            total += 1;
            good += (e < 1.0) as usize;
        }
    }
    let fb_rate = lost_fb as f64 / attempted.max(1) as f64;
    let frac = good as f64 / total.max(1) as f64;
    eprintln!(
        "rendered: {:.0} live tracks/frame, FB rejection {:.1} %, {total} correspondences, \
         {:.1} % with epipolar error < 1 px",
        live_sum as f64 / frames as f64,
        100.0 * fb_rate,
        100.0 * frac
    );
    assert!(live_sum / frames >= 400, "{live_sum}");
    assert!(fb_rate < 0.25, "{fb_rate}");
    assert!(frac > 0.9, "{frac}");
}

fn read_png_gray(path: &std::path::Path) -> (Vec<u8>, usize, usize) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut dec = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut buf = vec![0; dec.output_buffer_size()];
    let info = dec
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (buf, info.width as usize, info.height as usize)
}

/// KITTI odometry frames (sequence 00, first 51): statistics and the epipolar
/// error against the ground-truth poses.
#[test]
fn kitti_tracks_agree_with_the_true_relative_pose() {
    let Some(dir) = crate::datasets::test_util::shared_data("kitti-odom-a") else {
        return;
    };
    let cam = Pinhole {
        fx: 707.0912,
        fy: 707.0912,
        cx: 601.8873,
        cy: 183.1104,
    };
    let poses: Vec<(Matrix3<f64>, Vector3<f64>)> = std::fs::read_to_string(dir.join("poses.txt"))
        .unwrap_or_else(|e| panic!("poses: {e}"))
        .lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|s| s.parse().unwrap_or_else(|e| panic!("{s}: {e}")))
                .collect();
            assert_eq!(v.len(), 12);
            // Row-major 3×4 [R_w_c | p_w]: camera → world.
            (
                Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
                Vector3::new(v[3], v[7], v[11]),
            )
        })
        .collect();
    let mut files: Vec<_> = std::fs::read_dir(dir.join("image_0"))
        .unwrap_or_else(|e| panic!("{e}"))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    files.sort();
    let n = files.len().min(poses.len());
    assert!(n >= 10, "{n} frames");
    let mut tr = Tracker::new(TrackerConfig {
        grid: (16, 5),
        ..TrackerConfig::default()
    });
    let (mut attempted, mut lost_fb, mut live_sum) = (0, 0, 0);
    let (mut errs, mut errs5) = (Vec::new(), Vec::new());
    let (mut kept, mut rejected) = (Vec::new(), Vec::new());
    let mut lengths = Vec::new();
    let mut seen = std::collections::HashMap::new();
    let mut times = Vec::new();
    for (k, f) in files[..n].iter().enumerate() {
        let (img, w, h) = read_png_gray(f);
        let t0 = std::time::Instant::now();
        let st = tr.process(&img, w, h);
        times.push(t0.elapsed().as_secs_f64());
        attempted += st.attempted;
        lost_fb += st.lost_fb;
        live_sum += tr.live().count();
        for t in tr.tracks() {
            seen.insert(t.id, t.age);
        }
        if k == 0 {
            continue;
        }
        let k = k as u64;
        let ((ra, pa), (rb, pb)) = (&poses[k as usize - 1], &poses[k as usize]);
        // v_cb = R_cb_ca v_ca + t with R_cb_ca = R_w_cbᵀ R_w_ca, t = R_w_cbᵀ (p_a − p_b).
        let r = rb.transpose() * ra;
        let t = rb.transpose() * (pa - pb);
        {
            // The flow-direction check with the true rotation as the "gyro".
            let (xa, xb, _) = tr.correspondences(k - 1, k, MIN_TRACK_LEN);
            let field = FlowCheck::default().check(&xa, &xb, &cam, Some(&r));
            for ((a, b), ok) in xa.iter().zip(&xb).zip(&field.consistent) {
                let e = epipolar_px(&cam, &r, &t, a, b);
                if *ok { kept.push(e) } else { rejected.push(e) }
            }
        }
        for (min_len, out) in [(1usize, &mut errs), (MIN_TRACK_LEN, &mut errs5)] {
            // Lookahead is not needed here: ages grow as frames come.
            let (xa, xb, _) = tr.correspondences(k - 1, k, min_len);
            for (a, b) in xa.iter().zip(&xb) {
                out.push(epipolar_px(&cam, &r, &t, a, b));
            }
        }
    }
    lengths.extend(seen.values().copied());
    let frac = |e: &[f64]| e.iter().filter(|&&x| x < 1.0).count() as f64 / e.len().max(1) as f64;
    times.sort_by(f64::total_cmp);
    eprintln!(
        "KITTI {n} frames: {:.0} live tracks/frame, FB rejection {:.1} %, mean track length \
         {:.1} frames, epipolar < 1 px: {:.1} % of {} (all), {:.1} % of {} (≥ 5 frames); \
         median {:.1} ms/frame",
        live_sum as f64 / n as f64,
        100.0 * lost_fb as f64 / attempted.max(1) as f64,
        lengths.iter().sum::<usize>() as f64 / lengths.len().max(1) as f64,
        100.0 * frac(&errs),
        errs.len(),
        100.0 * frac(&errs5),
        errs5.len(),
        1e3 * times[times.len() / 2]
    );
    eprintln!(
        "KITTI flow check (true rotation): {} kept ({:.1} % < 1 px), {} rejected ({:.1} % < 1 px)",
        kept.len(),
        100.0 * frac(&kept),
        rejected.len(),
        100.0 * frac(&rejected)
    );
    // The check removes few tracks, and those it removes are worse.
    assert!(
        rejected.len() * 10 < kept.len(),
        "{} vs {}",
        rejected.len(),
        kept.len()
    );
    assert!(frac(&kept) >= frac(&errs5));
    assert!(live_sum / n >= 300, "{live_sum}");
    assert!(frac(&errs5) > 0.9, "{}", frac(&errs5));
}
