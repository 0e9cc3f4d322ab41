//! Rendered DVC-1310C frames (1300×1030 Bayer RGGB, the seed's lens) along
//! `highway-a`, for the vision benches. Included by path
//! (`#[path = "common/highway.rs"] mod highway;`).

use georef::sim::camera::{CameraMount, Renderer, Scene, SceneParams, camera_pose};
use georef::sim::{Route, generate};
use georef::vision::CameraModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The frames at `times` [s since the start of the route] (the mosaic and its GPS
/// time), rendered in order with one noise generator seeded by `seed`, and the
/// camera model.
pub fn frames(times: &[f64], seed: u64) -> (Vec<(f64, Vec<u8>)>, CameraModel) {
    let route = match Route::shipped("highway-a") {
        Some(r) => r.unwrap_or_else(|e| panic!("route: {e}")),
        None => panic!("highway-a is not shipped"),
    };
    let traj = generate(&route, 200.0, 356_400.0).unwrap_or_else(|e| panic!("trajectory: {e}"));
    let params = SceneParams::default();
    let scene = Scene::from_trajectory(&traj, &params, 1).unwrap_or_else(|e| panic!("scene: {e}"));
    let mount = CameraMount::survey_van(params.imu_height_m);
    let camera = CameraModel::dvc1310c();
    let mut renderer = Renderer::new(camera);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let out = times
        .iter()
        .map(|dt| {
            let t = traj.t0_sow + dt;
            let k = traj
                .epoch_index(t)
                .unwrap_or_else(|| panic!("no epoch at {dt} s"));
            let s = &traj.truth[k];
            let pose = camera_pose(s, &mount, &scene.frame);
            (t, renderer.render(&scene, &pose, s.t, &mut rng).to_vec())
        })
        .collect();
    (out, camera)
}
