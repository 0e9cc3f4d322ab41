//! Rendered DVC-1310C frames (1300×1030 Bayer RGGB, the seed's lens) along
//! `highway-a`, for the vision and renderer benches. Included by path
//! (`#[path = "common/highway.rs"] mod highway;`).

use georef::sim::camera::{CameraMount, CameraPose, Renderer, Scene, SceneParams, camera_pose};
use georef::sim::{Route, Trajectory, generate};
use georef::vision::CameraModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The drive along `highway-a` (200 Hz truth), its scene and the survey van's camera
/// mount.
pub struct Highway {
    pub traj: Trajectory,
    pub scene: Scene,
    pub mount: CameraMount,
}

impl Highway {
    pub fn new() -> Self {
        let route = match Route::shipped("highway-a") {
            Some(r) => r.unwrap_or_else(|e| panic!("route: {e}")),
            None => panic!("highway-a is not shipped"),
        };
        let traj = generate(&route, 200.0, 356_400.0).unwrap_or_else(|e| panic!("trajectory: {e}"));
        let params = SceneParams::default();
        let scene =
            Scene::from_trajectory(&traj, &params, 1).unwrap_or_else(|e| panic!("scene: {e}"));
        let mount = CameraMount::survey_van(params.imu_height_m);
        Self { traj, scene, mount }
    }

    /// The camera pose and GPS time `dt` [s] after the start of the route.
    pub fn pose_at(&self, dt: f64) -> (CameraPose, f64) {
        let k = self
            .traj
            .epoch_index(self.traj.t0_sow + dt)
            .unwrap_or_else(|| panic!("no epoch at {dt} s"));
        let s = &self.traj.truth[k];
        (camera_pose(s, &self.mount, &self.scene.frame), s.t)
    }
}

/// The frames at `times` [s since the start of the route] (the mosaic and its GPS
/// time), rendered in order with one noise generator seeded by `seed`, and the
/// camera model.
#[allow(dead_code)] // not every bench that includes this module renders frames
pub fn frames(times: &[f64], seed: u64) -> (Vec<(f64, Vec<u8>)>, CameraModel) {
    let hw = Highway::new();
    let camera = CameraModel::dvc1310c();
    let mut renderer = Renderer::new(camera);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let out = times
        .iter()
        .map(|dt| {
            let (pose, t_epoch) = hw.pose_at(*dt);
            let image = renderer
                .render(&hw.scene, &pose, t_epoch, &mut rng)
                .to_vec();
            (hw.traj.t0_sow + dt, image)
        })
        .collect();
    (out, camera)
}
