//! Synthetic forward-camera frames for the scenario simulator.
//!
//! * [`CameraModel`] — the DVC-1310C intrinsics and lens distortion of Randeniya
//!   (2007), Table 7, converted to pixels.
//! * [`CameraMount`] — lever arm and the camera → body rotation of Table 8.
//! * [`LocalFrame`] / [`camera_pose`] — the exact local Cartesian scene frame `l`
//!   and the camera pose in it for a truth [`NavState`](crate::ins::NavState).
//! * [`Scene`] — road (markings, shoulders, verges) following the trajectory, with
//!   poles, signs, trees, buildings and moving vehicles placed from a seed.
//! * [`Renderer`] — ray-cast 1300×1030 8-bit Bayer RGGB frames with lens
//!   distortion, shot and read noise; deterministic for a given seed.

mod mount;
mod render;
mod scene;
pub mod texture;

/// The project's one camera model lives in [`crate::vision::camera_model`]; these
/// re-exports keep the simulator's paths working.
pub use crate::vision::camera_model::{
    CameraModel, DVC1310C_PIXEL_PITCH_MM, DVC1310C_SIZE_PX, LensModel, TABLE7, Table7,
};
pub use mount::{
    CAMERA_HEIGHT_M, CameraMount, CameraPose, DEFAULT_CAMERA_FORWARD_M, DEFAULT_IMU_HEIGHT_M,
    LocalFrame, TABLE8_RPY_RAD, c_vc_axes, camera_pose,
};
pub use render::{RenderConfig, Renderer};
pub use scene::{CrossSection, Material, Primitive, Scene, SceneParams, Shape, Station, Vehicle};

/// A short test route: straight, then a banked right curve on a slight grade.
#[cfg(test)]
pub(crate) fn test_route() -> crate::sim::Route {
    crate::sim::Route::from_toml_str(
        r#"
name = "camera-test"
start_lat_deg = 29.6516
start_lon_deg = -82.3248
start_h_m = 30.0
start_heading_deg = 35.0
start_speed_mps = 20.0

[[segments]]
kind = "straight"
length_m = 120.0

[[segments]]
kind = "grade"
length_m = 100.0
to_grade = 0.02

[[segments]]
kind = "curve"
radius_m = 250.0
direction = "right"
arc_length_m = 150.0
spiral_in_m = 50.0
spiral_out_m = 50.0
superelevation = 0.05
"#,
    )
    .expect("test route")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::generate;
    use crate::vision::{GoodFeatures, ShiTomasi, bayer_rggb_to_gray};
    use nalgebra::Vector3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn lane_point_moves_between_poses_as_the_geometry_predicts() {
        let traj = generate(&test_route(), 200.0, 356_400.0).unwrap();
        let params = SceneParams::default();
        let scene = Scene::from_trajectory(&traj, &params, 7).unwrap();
        let mount = CameraMount::survey_van(params.imu_height_m);
        let cam = CameraModel::dvc1310c();
        // Two camera epochs 0.1 s apart on the initial straight (level, constant
        // heading): the body frame only translates by the distance driven.
        let (k1, k2) = (100, 120);
        let (a, b) = (&traj.truth[k1], &traj.truth[k2]);
        let ds = traj.distance_m[k2] - traj.distance_m[k1];
        let (pa, pb) = (
            camera_pose(a, &mount, &scene.frame),
            camera_pose(b, &mount, &scene.frame),
        );
        let s_pt = traj.distance_m[k1] + 30.0;
        let w_pt = scene.section.right_edge - 0.075; // on the right edge line
        let p_l = scene.ground_point(s_pt, w_pt);
        // The road is imu_height below the IMU; 30 m ahead the ellipsoid has dropped
        // 30²/(2R) = 7e-5 m below the body's tangent plane.
        let c_lb = scene.frame.c_lb(a);
        let p_b = c_lb.transpose() * (p_l - scene.frame.to_local(&a.pos));
        let drop = 30f64.powi(2) / (2.0 * 6.37e6);
        assert!((p_b.z - params.imu_height_m - drop).abs() < 5e-6, "{p_b}");
        // A constant-heading "straight" is a rhumb line, which bends sideways by
        // ½·s²·sinψ·tanφ/R ≈ 2e-5 m over 30 m.
        assert!(
            (p_b.y - w_pt).abs() < 5e-5 && (p_b.x - 30.0).abs() < 1e-3,
            "{p_b}"
        );
        let px_a = cam.project(&pa.to_camera(&p_l)).unwrap();
        let px_b = cam.project(&pb.to_camera(&p_l)).unwrap();
        // Prediction: the same body-frame point, ds nearer.
        let pred = |p_b: Vector3<f64>| {
            cam.project(&(mount.c_bc.transpose() * (p_b - mount.lever_b)))
                .unwrap()
        };
        assert!((pred(p_b) - px_a).norm() < 1e-6);
        let pb_pred = pred(p_b - Vector3::new(ds, 0.0, 0.0));
        assert!((pb_pred - px_b).norm() < 0.01, "{pb_pred} vs {px_b}");
        // It moved down and right in the image (coming closer on the right).
        assert!(px_b.y > px_a.y + 1.0 && px_b.x > px_a.x, "{px_a} → {px_b}");
    }

    #[test]
    fn same_seed_gives_identical_bytes_for_any_thread_count() {
        let traj = generate(&test_route(), 200.0, 356_400.0).unwrap();
        let params = SceneParams::default();
        let scene = Scene::from_trajectory(&traj, &params, 11).unwrap();
        let mount = CameraMount::survey_van(params.imu_height_m);
        let st = &traj.truth[400];
        let pose = camera_pose(st, &mount, &scene.frame);
        let mut r1 = Renderer::new(CameraModel::dvc1310c());
        r1.config.threads = 1;
        let mut r2 = Renderer::new(CameraModel::dvc1310c());
        r2.config.threads = 2;
        let a = r1
            .render(&scene, &pose, st.t, &mut ChaCha8Rng::seed_from_u64(5))
            .to_vec();
        let b = r2
            .render(&scene, &pose, st.t, &mut ChaCha8Rng::seed_from_u64(5))
            .to_vec();
        assert_eq!(a.len(), 1300 * 1030);
        assert!(a == b, "thread count changed the output");
        let c = r2.render(&scene, &pose, st.t, &mut ChaCha8Rng::seed_from_u64(6));
        assert!(a != c, "noise seed has no effect");
        // A rebuilt scene from the same seed is the same scene.
        let scene2 = Scene::from_trajectory(&traj, &params, 11).unwrap();
        assert_eq!(scene.primitives, scene2.primitives);
    }

    #[test]
    fn tape_marks_change_only_the_frames_that_see_them() {
        let traj = generate(&test_route(), 200.0, 356_400.0).unwrap();
        let params = SceneParams::default();
        let plain = Scene::from_trajectory(&traj, &params, 5).unwrap();
        let cfg = crate::sim::TapeSimConfig {
            layout: crate::sim::TapeLayout {
                at_m: vec![60.0, 63.5],
                ..Default::default()
            },
            trigger_height_m: params.imu_height_m - 0.4,
            ..Default::default()
        };
        let tapes = crate::sim::simulate_tapes(&traj, &cfg, 1);
        assert_eq!(tapes.marks.len(), 2);
        let mut taped = plain.clone();
        taped.add_tapes(&tapes.marks, &cfg.target);
        let mount = CameraMount::survey_van(params.imu_height_m);
        let mut r = Renderer::new(CameraModel::dvc1310c());
        r.config.threads = 2;
        let mut frame = |scene: &Scene, k: usize| {
            let st = &traj.truth[k];
            let pose = camera_pose(st, &mount, &scene.frame);
            r.render(scene, &pose, st.t, &mut ChaCha8Rng::seed_from_u64(3))
                .to_vec()
        };
        // 20 m/s: epoch 300 is 30 m along, the marks 30 m ahead (dark disks on
        // a bright stripe near the bottom of the image); epoch 900 is 90 m along,
        // past them.
        let (near_a, near_b) = (frame(&plain, 300), frame(&taped, 300));
        let changed = near_a.iter().zip(&near_b).filter(|(a, b)| a != b).count();
        assert!(changed > 1000, "{changed} pixels changed near the marks");
        assert!(
            frame(&plain, 900) == frame(&taped, 900),
            "a frame past the marks changed"
        );
    }

    #[test]
    fn odd_poses_do_not_panic() {
        let traj = generate(&test_route(), 200.0, 356_400.0).unwrap();
        let scene = Scene::from_trajectory(&traj, &SceneParams::default(), 3).unwrap();
        let mut r = Renderer::new(CameraModel::dvc1310c());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let base = camera_pose(&traj.truth[0], &CameraMount::default(), &scene.frame);
        let down = scene.stations[0].down_l;
        for pose in [
            CameraPose {
                p_l: base.p_l + down * 5.0,
                ..base
            }, // under the road
            CameraPose {
                p_l: base.p_l,
                c_lc: -base.c_lc,
            }, // looking back, flipped
            CameraPose {
                p_l: base.p_l + Vector3::new(1e5, 0.0, 0.0),
                ..base
            }, // far off
            CameraPose {
                p_l: base.p_l - down * 300.0,
                ..base
            }, // high above
        ] {
            let img = r.render(&scene, &pose, 0.0, &mut rng);
            assert_eq!(img.len(), 1300 * 1030);
        }
    }

    #[test]
    fn rendered_frames_have_hundreds_of_shi_tomasi_corners() {
        let traj = generate(&test_route(), 200.0, 356_400.0).unwrap();
        let params = SceneParams::default();
        let scene = Scene::from_trajectory(&traj, &params, 2024).unwrap();
        let mount = CameraMount::survey_van(params.imu_height_m);
        let mut r = Renderer::new(CameraModel::dvc1310c());
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut st = ShiTomasi::new();
        let mut gray = Vec::new();
        let mut counts = Vec::new();
        let t0 = std::time::Instant::now();
        for k in [100, 900, 1700, 2500, 3300] {
            let s = &traj.truth[k.min(traj.truth.len() - 1)];
            let pose = camera_pose(s, &mount, &scene.frame);
            let img = r.render(&scene, &pose, s.t, &mut rng);
            bayer_rggb_to_gray(img, 1300, 1030, &mut gray);
            counts.push(st.detect(&gray, 1300, 1030, &GoodFeatures::default()).len());
        }
        eprintln!("corners per frame {counts:?} in {:?}", t0.elapsed());
        counts.sort_unstable();
        assert!(counts[2] >= 300, "median {} < 300: {counts:?}", counts[2]);
    }
}
