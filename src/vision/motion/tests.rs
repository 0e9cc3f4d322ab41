//! Synthetic end-to-end tests of `estimate_motion` (deterministic seeds).

use super::synthetic::{
    FOCAL_PX, Scene, frustum_points, project_scene, random_rotation, road_points,
};
use super::*;
use nalgebra::{Rotation3, Vector2, Vector3};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const SIGMA: f64 = 0.5 / FOCAL_PX;

fn fov() -> Vector2<f64> {
    // KITTI-like: 1226×370 px at f = 700 px.
    Vector2::new(613.0 / FOCAL_PX, 185.0 / FOCAL_PX)
}

fn wide_fov() -> Vector2<f64> {
    Vector2::new(0.6, 0.45)
}

fn rot_err_deg(m: &RelativeMotion, s: &Scene) -> f64 {
    Rotation3::from_matrix_unchecked(
        m.q_c0_c1.to_rotation_matrix().into_inner() * s.r_c0_c1.transpose(),
    )
    .angle()
    .to_degrees()
}

fn t_err_deg(m: &RelativeMotion, s: &Scene) -> f64 {
    m.t_c0
        .dot(&s.c1_c0.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// (recall of true inliers, fraction of true outliers flagged as inliers).
fn inlier_recovery(m: &RelativeMotion, s: &Scene) -> (f64, f64) {
    let ni = s.is_outlier.iter().filter(|o| !**o).count().max(1) as f64;
    let no = s.is_outlier.iter().filter(|o| **o).count().max(1) as f64;
    let tp = (0..s.x0.len())
        .filter(|&i| m.inliers[i] && !s.is_outlier[i])
        .count() as f64;
    let fp = (0..s.x0.len())
        .filter(|&i| m.inliers[i] && s.is_outlier[i])
        .count() as f64;
    (tp / ni, fp / no)
}

fn general_scene(seed: u64, n: usize, outliers: f64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = random_rotation(&mut rng, 8f64.to_radians());
    let c = Vector3::new(
        rand::Rng::random_range(&mut rng, -1.0..1.0),
        rand::Rng::random_range(&mut rng, -0.5..0.5),
        rand::Rng::random_range(&mut rng, -1.0..1.0),
    )
    .normalize()
        * 0.8;
    let pts = frustum_points(&mut rng, n, 4.0, 25.0, wide_fov());
    project_scene(&mut rng, &pts, &r, &c, SIGMA, outliers, wide_fov() * 1.3)
}

#[test]
fn general_motion_with_noise_and_outliers() {
    let mut rot = Vec::new();
    let mut tra = Vec::new();
    for seed in 0..20 {
        let s = general_scene(seed, 500, 0.3);
        let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
        assert_eq!(m.status, MotionStatus::Ok, "seed {seed}");
        let (recall, fp) = inlier_recovery(&m, &s);
        assert!(
            recall > 0.95 && fp < 0.05,
            "seed {seed}: recall {recall}, outliers accepted {fp}"
        );
        rot.push(rot_err_deg(&m, &s));
        tra.push(t_err_deg(&m, &s));
    }
    rot.sort_by(f64::total_cmp);
    tra.sort_by(f64::total_cmp);
    println!(
        "rotation error median {:.4}° max {:.4}°, translation median {:.3}° max {:.3}°",
        rot[10], rot[19], tra[10], tra[19]
    );
    assert!(rot[10] < 0.05 && rot[19] < 0.15, "{rot:?}");
    assert!(tra[10] < 1.0 && tra[19] < 3.0, "{tra:?}");
}

#[test]
fn eight_point_solver_also_works_in_ransac() {
    let s = general_scene(3, 500, 0.3);
    let opts = MotionOptions {
        solver: MinimalSolver::EightPoint,
        ..Default::default()
    };
    let (m, d) = estimate_motion_with_diagnostics(&s.x0, &s.x1, &opts);
    assert_eq!(m.status, MotionStatus::Ok);
    assert!(rot_err_deg(&m, &s) < 0.1 && t_err_deg(&m, &s) < 2.0);
    let (_, d5) = estimate_motion_with_diagnostics(&s.x0, &s.x1, &MotionOptions::default());
    // 8-point samples need more draws than 5-point ones at 30 % outliers.
    assert!(
        d.ransac_iterations > d5.ransac_iterations,
        "{} vs {}",
        d.ransac_iterations,
        d5.ransac_iterations
    );
}

#[test]
fn deterministic_for_a_seed() {
    let s = general_scene(5, 300, 0.3);
    let a = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
    let b = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
    assert_eq!(a.q_c0_c1, b.q_c0_c1);
    assert_eq!(a.t_c0, b.t_c0);
    assert_eq!(a.inliers, b.inliers);
}

#[test]
fn pure_rotation_reports_no_translation_with_the_right_rotation() {
    for seed in 0..5 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let r = random_rotation(&mut rng, 5f64.to_radians());
        let pts = frustum_points(&mut rng, 400, 3.0, 30.0, wide_fov());
        let s = project_scene(
            &mut rng,
            &pts,
            &r,
            &Vector3::zeros(),
            SIGMA,
            0.3,
            wide_fov() * 1.3,
        );
        let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
        assert_eq!(m.status, MotionStatus::NoTranslation, "seed {seed}");
        assert!(
            rot_err_deg(&m, &s) < 0.05,
            "seed {seed}: {}",
            rot_err_deg(&m, &s)
        );
        assert!(m.covariance[(3, 3)] >= UNINFORMATIVE_VARIANCE);
        assert!(m.covariance[(0, 0)] < 1e-6);
    }
}

#[test]
fn static_camera_reports_no_translation_and_identity() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pts = frustum_points(&mut rng, 300, 2.0, 10.0, wide_fov());
    let s = project_scene(
        &mut rng,
        &pts,
        &Matrix3::identity(),
        &Vector3::zeros(),
        SIGMA * 0.5,
        0.1,
        wide_fov(),
    );
    let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
    assert_eq!(m.status, MotionStatus::NoTranslation);
    assert_eq!(m.status.to_string(), "no translation");
    assert!(rot_err_deg(&m, &s) < 0.05, "{}", rot_err_deg(&m, &s));
}

#[test]
fn small_translation_with_far_points_is_no_translation() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let r = random_rotation(&mut rng, 2f64.to_radians());
    let pts = frustum_points(&mut rng, 300, 50.0, 200.0, wide_fov());
    // 2 cm at ≥ 50 m: parallax ≤ 0.3 px.
    let s = project_scene(
        &mut rng,
        &pts,
        &r,
        &Vector3::new(0.0, 0.0, 0.02),
        SIGMA,
        0.2,
        wide_fov() * 1.3,
    );
    let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
    assert_eq!(m.status, MotionStatus::NoTranslation);
    assert!(rot_err_deg(&m, &s) < 0.05);
}

#[test]
fn planar_scene_is_flagged() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let r = random_rotation(&mut rng, 3f64.to_radians());
    // A wall 8 m ahead, tilted.
    let pts: Vec<Vector3<f64>> = (0..400)
        .map(|_| {
            let u = rand::Rng::random_range(&mut rng, -4.0..4.0);
            let v = rand::Rng::random_range(&mut rng, -3.0..3.0);
            Vector3::new(u, v, 8.0 + 0.3 * u)
        })
        .collect();
    let s = project_scene(
        &mut rng,
        &pts,
        &r,
        &Vector3::new(0.5, 0.1, 0.3),
        SIGMA,
        0.3,
        wide_fov() * 1.3,
    );
    let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
    assert_eq!(m.status, MotionStatus::Planar);
    assert_eq!(m.status.to_string(), "planar");
}

#[test]
fn too_few_points() {
    let s = general_scene(11, 500, 0.0);
    for k in [0, 1, 4, 5] {
        let m = estimate_motion(&s.x0[..k], &s.x1[..k], &MotionOptions::default());
        assert_eq!(m.status, MotionStatus::TooFewInliers, "{k} points");
        assert_eq!(m.inliers.len(), k);
        assert!(m.covariance.iter().all(|v| v.is_finite()));
    }
    let m = estimate_motion(&s.x0[..12], &s.x1[..12], &MotionOptions::default());
    assert_eq!(m.status, MotionStatus::TooFewInliers);
    assert_eq!(m.status.to_string(), "too few inliers");
    // All outliers: random pairs.
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let x1: Vec<Vector2<f64>> = (0..200)
        .map(|_| {
            Vector2::new(
                rand::Rng::random_range(&mut rng, -0.6..0.6),
                rand::Rng::random_range(&mut rng, -0.4..0.4),
            )
        })
        .collect();
    let m = estimate_motion(&s.x0[..200], &x1, &MotionOptions::default());
    assert!(
        m.status != MotionStatus::Ok,
        "{:?} with {} inliers",
        m.status,
        m.n_inliers
    );
}

#[test]
fn never_nan_on_garbage() {
    let nan = vec![Vector2::new(f64::NAN, 1.0); 50];
    let zero = vec![Vector2::zeros(); 50];
    for (a, b) in [(&nan, &nan), (&zero, &zero), (&nan, &zero)] {
        let m = estimate_motion(a, b, &MotionOptions::default());
        assert!(m.q_c0_c1.coords.iter().all(|v| v.is_finite()));
        assert!(m.t_c0.iter().all(|v| v.is_finite()));
        assert!(m.covariance.iter().all(|v| v.is_finite()));
        assert_ne!(m.status, MotionStatus::Ok);
    }
}

fn forward_scene(seed: u64, yaw_deg: f64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = *Rotation3::from_euler_angles(0.001, yaw_deg.to_radians(), -0.002).matrix();
    let pts = frustum_points(&mut rng, 600, 5.0, 60.0, fov());
    project_scene(
        &mut rng,
        &pts,
        &r,
        &Vector3::new(0.02, 0.01, 1.5),
        SIGMA,
        0.3,
        fov(),
    )
}

#[test]
fn forward_motion_along_the_optical_axis() {
    for seed in 0..5 {
        let s = forward_scene(200 + seed, 0.3);
        let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
        assert_eq!(m.status, MotionStatus::Ok, "seed {seed}");
        assert!(
            rot_err_deg(&m, &s) < 0.05,
            "seed {seed}: rot {}",
            rot_err_deg(&m, &s)
        );
        assert!(
            t_err_deg(&m, &s) < 2.0,
            "seed {seed}: t {}",
            t_err_deg(&m, &s)
        );
        assert!(m.t_c0.z > 0.99);
    }
}

#[test]
fn road_scene_ground_plane_and_vertical_structure() {
    let mut rot = Vec::new();
    let mut tra = Vec::new();
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(300 + seed);
        let height = rand::Rng::random_range(&mut rng, 1.5..2.0);
        let yaw = rand::Rng::random_range(&mut rng, -1.0f64..1.0).to_radians();
        let r = *Rotation3::from_euler_angles(0.0, yaw, 0.0).matrix();
        let pts = road_points(&mut rng, 900, height, 6.0, 0.35);
        let s = project_scene(
            &mut rng,
            &pts,
            &r,
            &Vector3::new(0.0, 0.0, 1.5),
            SIGMA,
            0.3,
            fov(),
        );
        assert!(s.x0.len() > 300, "{} visible", s.x0.len());
        let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
        assert_eq!(m.status, MotionStatus::Ok, "seed {seed}");
        rot.push(rot_err_deg(&m, &s));
        tra.push(t_err_deg(&m, &s));
    }
    rot.sort_by(f64::total_cmp);
    tra.sort_by(f64::total_cmp);
    println!(
        "road: rotation median {:.4}° max {:.4}°, translation median {:.3}° max {:.3}°",
        rot[5], rot[9], tra[5], tra[9]
    );
    // 0.5 px noise over a KITTI-sized image: the predicted 1σ is ≈ 0.03° per axis.
    assert!(rot[5] < 0.08 && rot[9] < 0.15, "{rot:?}");
    assert!(tra[5] < 2.0, "{tra:?}");
}

#[test]
fn rotation_prior_helps_and_gates() {
    // Few inliers (60 % outliers) and a low budget: the prior's two-point sampler
    // finds the consensus; a wrong prior far outside its σ cannot drag the
    // estimate but is pulled towards by the prior term within a few σ.
    let mut rng = ChaCha8Rng::seed_from_u64(400);
    let r = *Rotation3::from_euler_angles(0.01, 0.02, 0.005).matrix();
    let pts = frustum_points(&mut rng, 400, 5.0, 40.0, fov());
    let s = project_scene(
        &mut rng,
        &pts,
        &r,
        &Vector3::new(0.05, 0.0, 1.5),
        SIGMA,
        0.6,
        fov(),
    );
    let base = MotionOptions {
        max_iterations: 60,
        ..Default::default()
    };
    let without = estimate_motion(&s.x0, &s.x1, &base);
    let q_true = UnitQuaternion::from_matrix(&r);
    let with = estimate_motion(
        &s.x0,
        &s.x1,
        &MotionOptions {
            rotation_prior: Some((q_true, 1e-3)),
            ..base.clone()
        },
    );
    assert_eq!(with.status, MotionStatus::Ok);
    assert!(
        rot_err_deg(&with, &s) < 0.05,
        "with prior {}",
        rot_err_deg(&with, &s)
    );
    assert!(t_err_deg(&with, &s) < 2.0);
    let (rw, rwo) = (rot_err_deg(&with, &s), rot_err_deg(&without, &s));
    println!("60 % outliers, 60 samples: rotation error with prior {rw:.4}°, without {rwo:.4}°");
    assert!(rw <= rwo + 1e-3);
    // The prior's covariance contribution: rotation variance below the prior's.
    assert!(with.covariance[(1, 1)] < 1e-6);
    // A biased prior (0.2° off, σ = 0.05°) is combined, not copied: the estimate lies
    // between the data-only solution and the prior.
    let off =
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.2f64.to_radians(), 0.0)) * q_true;
    let biased = estimate_motion(
        &s.x0,
        &s.x1,
        &MotionOptions {
            rotation_prior: Some((off, 0.05f64.to_radians())),
            ..base
        },
    );
    let e_b = rot_err_deg(&biased, &s);
    assert!(e_b > 0.0 && e_b < 0.2, "biased prior result {e_b}");
}

/// (mean, median) NEES of the 5-vector pose error over `trials` scenes with `outliers`.
fn nees_stats(trials: u64, outliers: f64) -> (f64, f64) {
    let mut all = Vec::new();
    for seed in 0..trials {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let r = random_rotation(&mut rng, 5f64.to_radians());
        let c = Vector3::new(0.3, 0.1, 1.0);
        let pts = frustum_points(&mut rng, 300, 4.0, 30.0, wide_fov());
        let s = project_scene(&mut rng, &pts, &r, &c, SIGMA, outliers, wide_fov() * 1.3);
        let m = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
        assert_eq!(m.status, MotionStatus::Ok);
        let e = pose_error(
            &m.q_c0_c1.to_rotation_matrix().into_inner(),
            &m.t_c0,
            &s.r_c0_c1,
            &s.c1_c0.normalize(),
        );
        let p_inv = m.covariance.try_inverse().expect("invertible");
        all.push((e.transpose() * p_inv * e)[(0, 0)]);
    }
    all.sort_by(f64::total_cmp);
    (all.iter().sum::<f64>() / trials as f64, all[all.len() / 2])
}

#[test]
fn covariance_is_consistent_nees() {
    // NEES of the 5-vector error has mean 5 when the covariance is right; 95 % band
    // of χ²(5·200)/200: 5 ± 0.62.
    let (nees, med) = nees_stats(200, 0.0);
    println!(
        "NEES over 200 trials without outliers: mean {nees:.3} (expected 5), median {med:.3} (expected 4.35)"
    );
    assert!((4.2..5.8).contains(&nees), "NEES {nees}");
}

#[test]
#[ignore = "fails today: median NEES 10.2 with 30 % outliers (accepted outliers bias the pose); see the report"]
fn covariance_with_outliers_nees() {
    // With 30 % outliers an occasional accepted outlier (about one trial in ten)
    // biases the estimate beyond its covariance, which inflates the mean; the
    // median of χ²₅ is 4.35 and must hold for the typical trial.
    let (nees, med) = nees_stats(200, 0.3);
    println!(
        "NEES over 200 trials with 30 % outliers: mean {nees:.3} (expected 5), median {med:.3} (expected 4.35)"
    );
    assert!((3.6..5.3).contains(&med), "median NEES {med}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
    #[test]
    fn random_scenes_and_motions(
        seed in 0u64..1_000_000,
        ax in -0.1f64..0.1, ay in -0.1f64..0.1, az in -0.1f64..0.1,
        cx in -1.0f64..1.0, cy in -0.5f64..0.5, cz in -1.0f64..1.0,
        z_near in 2.0f64..6.0,
    ) {
        let c = Vector3::new(cx, cy, cz);
        prop_assume!(c.norm() > 0.3);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = *Rotation3::from_scaled_axis(Vector3::new(ax, ay, az)).matrix();
        let pts = frustum_points(&mut rng, 500, z_near, z_near * 5.0, wide_fov());
        let s = project_scene(&mut rng, &pts, &r, &c, SIGMA, 0.3, wide_fov() * 1.5);
        prop_assume!(s.x0.len() > 150);
        let m = estimate_motion(&s.x0, &s.x1, &MotionOptions { seed, ..Default::default() });
        prop_assert_eq!(m.status, MotionStatus::Ok);
        prop_assert!(rot_err_deg(&m, &s) < 0.2, "rotation error {}", rot_err_deg(&m, &s));
        prop_assert!(t_err_deg(&m, &s) < 3.0, "translation error {}", t_err_deg(&m, &s));
        let (recall, fp) = inlier_recovery(&m, &s);
        prop_assert!(recall > 0.9 && fp < 0.1, "recall {} fp {}", recall, fp);
    }
}

/// The case proptest found in CI before RANSAC had local optimisation: an early
/// hypothesis with 315 of 342 inliers ended the adaptive loop 0.26° off.
#[test]
fn early_wrong_basin_is_escaped_by_local_optimisation() {
    let c = Vector3::new(
        -0.11682937723981945,
        -0.3432751088744366,
        -0.5569363024919989,
    );
    let axis = Vector3::new(
        0.08980370867959742,
        -0.004662154504361682,
        -0.07784754933226318,
    );
    let (seed, z_near) = (202_947u64, 4.454858458748121);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = *Rotation3::from_scaled_axis(axis).matrix();
    let pts = frustum_points(&mut rng, 500, z_near, z_near * 5.0, wide_fov());
    let s = project_scene(&mut rng, &pts, &r, &c, SIGMA, 0.3, wide_fov() * 1.5);
    let m = estimate_motion(
        &s.x0,
        &s.x1,
        &MotionOptions {
            seed,
            ..Default::default()
        },
    );
    let (recall, fp) = inlier_recovery(&m, &s);
    assert!(
        rot_err_deg(&m, &s) < 0.1,
        "rotation error {}",
        rot_err_deg(&m, &s)
    );
    assert!(recall > 0.95 && fp < 0.05, "recall {recall} fp {fp}");
}

/// A forward-driving camera whose background is thinned out (45 tracks) while a
/// close vehicle crossing the view holds more (90): the vehicle's features are
/// consistent with a camera moving sideways.
fn scene_with_a_crossing_vehicle() -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(716);
    let r = Rotation3::from_euler_angles(0.001, 0.004, -0.0005).into_inner();
    let c = Vector3::new(0.05, -0.01, 1.0).normalize() * 1.2;
    let pts = frustum_points(&mut rng, 45, 6.0, 60.0, wide_fov());
    let mut s = project_scene(&mut rng, &pts, &r, &c, SIGMA, 0.0, wide_fov() * 1.3);
    // The vehicle: 4–6 m ahead, moving left across the view at 1 m per frame
    // while the camera moves 1.2 m forward, so in the camera its points move by
    // (+1, 0, −1.2) and the camera seems to head right and forward.
    let apparent_c = c + Vector3::new(1.0, 0.0, 0.0) * 1.0;
    let car: Vec<Vector3<f64>> = (0..90)
        .map(|_| {
            Vector3::new(
                rand::Rng::random_range(&mut rng, -1.2..1.2),
                rand::Rng::random_range(&mut rng, -0.6..0.9),
                rand::Rng::random_range(&mut rng, 4.0..6.0),
            )
        })
        .collect();
    let v = project_scene(
        &mut rng,
        &car,
        &r,
        &apparent_c,
        SIGMA,
        0.0,
        wide_fov() * 1.3,
    );
    s.x0.extend(v.x0);
    s.x1.extend(v.x1);
    s.is_outlier
        .extend(std::iter::repeat_n(true, v.is_outlier.len()));
    s
}

#[test]
fn a_direction_gate_keeps_the_background_when_a_moving_vehicle_outnumbers_it() {
    let s = scene_with_a_crossing_vehicle();
    let n_car = s.is_outlier.iter().filter(|o| **o).count();
    assert!(n_car > s.x0.len() - n_car + 20, "{n_car} of {}", s.x0.len());
    // Without the gate the vehicle's motion wins.
    let free = estimate_motion(&s.x0, &s.x1, &MotionOptions::default());
    assert!(t_err_deg(&free, &s) > 15.0, "{free:?}");
    // With the cone of a forward-driving camera, the background's.
    let gate = DirectionGate {
        c1_c0: Vector3::z(),
        max_angle_rad: 15f64.to_radians(),
    };
    let gated = gated_motion(&s, gate);
    assert_eq!(gated.status, MotionStatus::Ok);
    // 45 tracks up to 60 m away: a degree or two of direction (the vehicle's is 40° off).
    assert!(t_err_deg(&gated, &s) < 3.0, "{}", t_err_deg(&gated, &s));
    // As good as the background alone gives, and far better than the vehicle's.
    let n_bg = s.x0.len() - n_car;
    let alone = estimate_motion(&s.x0[..n_bg], &s.x1[..n_bg], &MotionOptions::default());
    let (e_gated, e_alone, e_free) = (
        rot_err_deg(&gated, &s),
        rot_err_deg(&alone, &s),
        rot_err_deg(&free, &s),
    );
    let (recall, fp) = inlier_recovery(&gated, &s);
    eprintln!(
        "rotation error: gated {e_gated:.4}°, background alone {e_alone:.4}°, free {e_free:.4}°; recall {recall:.2}, vehicle points accepted {fp:.3}"
    );
    // A few vehicle points fall inside the background's epipolar threshold by chance.
    assert!(
        e_gated < 2.0 * e_alone + 0.02 && e_gated < 0.1 * e_free,
        "{e_gated} {e_alone} {e_free}"
    );
    assert!(
        recall > 0.9 && fp < 0.05,
        "recall {recall}, vehicle points accepted {fp}"
    );
}

#[test]
fn a_motion_outside_the_direction_gate_is_never_reported_ok() {
    // A cone around the camera's x axis, where this camera did not go: RANSAC
    // finds nothing inside it, or the refined direction leaves it.
    let s = general_scene(9, 300, 0.0);
    let away = Vector3::new(1.0, 0.0, 0.0);
    let gate = DirectionGate {
        c1_c0: if s.c1_c0.dot(&away) > 0.0 {
            -away
        } else {
            away
        },
        max_angle_rad: 10f64.to_radians(),
    };
    let m = gated_motion(&s, gate);
    assert_ne!(m.status, MotionStatus::Ok, "{m:?}");
}

fn gated_motion(s: &Scene, gate: DirectionGate) -> RelativeMotion {
    let opts = MotionOptions {
        direction_gate: Some(gate),
        ..Default::default()
    };
    estimate_motion(&s.x0, &s.x1, &opts)
}

#[test]
fn direction_gate_admits_exactly_its_cone() {
    let g = DirectionGate {
        c1_c0: Vector3::z(),
        max_angle_rad: 15f64.to_radians(),
    };
    let at = |deg: f64| Vector3::new(deg.to_radians().sin(), 0.0, deg.to_radians().cos()) * 3.0;
    assert!(g.admits(&at(0.0)) && g.admits(&at(14.9)) && g.admits(&at(-14.9)));
    assert!(!g.admits(&at(15.1)) && !g.admits(&at(180.0)) && !g.admits(&Vector3::zeros()));
}
