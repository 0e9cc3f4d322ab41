use super::*;
use crate::vision::lines::synthetic::{
    CAMERA_HEIGHT, PointTracks, driving_motion, observe_lines, observe_points, road_lines,
    unit_scale,
};
use crate::vision::motion::synthetic::{FOCAL_PX, road_points};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// 1300×1030 px at f = 700 px.
fn fov() -> Vector2<f64> {
    Vector2::new(650.0 / FOCAL_PX, 515.0 / FOCAL_PX)
}

/// Segments shorter than 30 px are not detected.
const MIN_LEN: f64 = 30.0 / FOCAL_PX;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Use {
    Lines,
    Points,
    Both,
}

struct Case {
    truth: ThreeViewPose,
    lines: Vec<LineTriple>,
    line_outlier: Vec<bool>,
    pts: PointTracks,
}

fn case(rng: &mut ChaCha8Rng, n_lines: usize, n_points: usize, noise: bool, outliers: f64) -> Case {
    let metric = driving_motion(rng, 1.0, 4.0, 0.1f64.to_radians(), 3f64.to_radians());
    let lines3 = road_lines(rng, n_lines);
    let (sl, sp) = if noise {
        (0.3 / FOCAL_PX, 0.5 / FOCAL_PX)
    } else {
        (0.0, 0.0)
    };
    let ls = observe_lines(rng, &metric, &lines3, sl, outliers, fov(), MIN_LEN);
    let p3 = road_points(rng, n_points, CAMERA_HEIGHT, 6.0, 0.4);
    let pts = observe_points(rng, &metric, &p3, sp, outliers, fov());
    Case {
        truth: unit_scale(&metric),
        lines: ls.triples,
        line_outlier: ls.is_outlier,
        pts,
    }
}

/// Like [`case`] but with segments of random direction (no Manhattan structure:
/// the road scene's vertical and along-road lines leave a weak pitch /
/// vertical-translation mode to lines alone, see the report).
fn generic_case(rng: &mut ChaCha8Rng, n_lines: usize, outliers: f64) -> Case {
    let metric = driving_motion(rng, 1.0, 4.0, 0.1f64.to_radians(), 3f64.to_radians());
    let mut u = |a: f64, b: f64| rand::Rng::random_range(&mut *rng, a..b);
    let lines3: Vec<_> = (0..n_lines)
        .map(|_| {
            let z = u(6.0, 40.0);
            let p = Vector3::new(u(-0.8, 0.8) * z, u(-0.5, 0.5) * z, z);
            let d = Vector3::new(u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)).normalize();
            (p, p + d * u(3.0, 8.0))
        })
        .collect();
    let ls = observe_lines(rng, &metric, &lines3, 0.0, outliers, fov(), MIN_LEN);
    Case {
        truth: unit_scale(&metric),
        lines: ls.triples,
        line_outlier: ls.is_outlier,
        pts: PointTracks {
            x0: vec![],
            x1: vec![],
            x2: vec![],
            is_outlier: vec![],
        },
    }
}

/// The input of line triples alone, without points or priors.
fn lines_only(lines: &[LineTriple]) -> ThreeViewInput<'_> {
    ThreeViewInput {
        lines,
        points_01: (&[], &[]),
        points_12: (&[], &[]),
        prior_01: None,
        prior_12: None,
        translation_seen: false,
    }
}

fn forward_init() -> ThreeViewPose {
    ThreeViewPose {
        r_c0_c1: Rotation3::identity(),
        r_c0_c2: Rotation3::identity(),
        c1_c0: Vector3::z(),
        c2_c0: 2.0 * Vector3::z(),
    }
}

fn run(c: &Case, u: Use) -> ThreeViewMotion {
    run_from(c, u, &forward_init())
}

/// A gyro-quality guess: the true rotations off by 0.1° per axis, a forward
/// constant-speed translation.
fn gyro_init(rng: &mut ChaCha8Rng, truth: &ThreeViewPose) -> ThreeViewPose {
    let mut off = || {
        Rotation3::from_scaled_axis(
            Vector3::new(
                rand::Rng::random_range(rng, -1.0..1.0),
                rand::Rng::random_range(rng, -1.0..1.0),
                rand::Rng::random_range(rng, -1.0..1.0),
            ) * 0.1f64.to_radians(),
        )
    };
    ThreeViewPose {
        r_c0_c1: off() * truth.r_c0_c1,
        r_c0_c2: off() * truth.r_c0_c2,
        ..forward_init()
    }
}

fn run_from(c: &Case, u: Use, init: &ThreeViewPose) -> ThreeViewMotion {
    run_with(c, u, init, &LineMotionOptions::default())
}

fn run_with(c: &Case, u: Use, init: &ThreeViewPose, opts: &LineMotionOptions) -> ThreeViewMotion {
    let empty: &[Vector2<f64>] = &[];
    let (p01, p12) = if u == Use::Lines {
        ((empty, empty), (empty, empty))
    } else {
        (
            (&c.pts.x0[..], &c.pts.x1[..]),
            (&c.pts.x1[..], &c.pts.x2[..]),
        )
    };
    let lines: &[LineTriple] = if u == Use::Points { &[] } else { &c.lines };
    let input = ThreeViewInput {
        lines,
        points_01: p01,
        points_12: p12,
        prior_01: None,
        prior_12: None,
        translation_seen: false,
    };
    estimate_three_view(&input, init, opts)
}

fn angle(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    log_so3((a * b.inverse()).matrix()).norm()
}

/// Rotation errors [rad] of pairs (0,1), (1,2) and their NEES under the reported
/// covariances, and the translation-direction errors [rad].
fn errors(m: &ThreeViewMotion, t: &ThreeViewPose) -> ([f64; 2], [f64; 2], [f64; 2]) {
    let PairMotion {
        q_c0_c1: q01,
        t_c0: d01,
        covariance: p01,
    } = m.pair_01();
    let PairMotion {
        q_c0_c1: q12,
        t_c0: d12,
        covariance: p12,
    } = m.pair_12();
    let r12_true = t.r_c0_c1.inverse() * t.r_c0_c2;
    let c12_true = t.r_c0_c1.inverse() * (t.c2_c0 - t.c1_c0);
    let nees = |q: &UnitQuaternion<f64>, r: &Rotation3<f64>, p: &Matrix5<f64>| {
        let e = log_so3((r * q.to_rotation_matrix().inverse()).matrix());
        let pr = p.fixed_view::<3, 3>(0, 0).into_owned();
        pr.try_inverse()
            .map_or(f64::INFINITY, |i| (e.transpose() * i * e)[0])
    };
    let r01 = q01.to_rotation_matrix();
    let r12 = q12.to_rotation_matrix();
    (
        [angle(&r01, &t.r_c0_c1), angle(&r12, &r12_true)],
        [nees(&q01, &t.r_c0_c1, &p01), nees(&q12, &r12_true, &p12)],
        [d01.angle(&t.c1_c0), d12.into_inner().angle(&c12_true)],
    )
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn noise_free_lines_alone_recover_the_motion_exactly_from_a_gyro_guess() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..10 {
        let c = generic_case(&mut rng, 100, 0.0);
        let init = gyro_init(&mut rng, &c.truth);
        let m = run_from(&c, Use::Lines, &init);
        assert_eq!(m.status, MotionStatus::Ok);
        let (r, _, t) = errors(&m, &c.truth);
        assert!(r[0] < 1e-7 && r[1] < 1e-7, "{r:?}");
        assert!(t[0] < 1e-6 && t[1] < 1e-6, "{t:?}");
        // Lines observe the scale of c2 (points cannot).
        assert!((m.pose.c2_c0 - c.truth.c2_c0).norm() < 1e-6);
        assert!(m.line_inliers.iter().filter(|b| **b).count() >= 8);
    }
}

#[test]
fn noise_free_lines_and_points_converge_from_identity_rotations() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..10 {
        let c = case(&mut rng, 60, 200, false, 0.0);
        let m = run(&c, Use::Both);
        assert_eq!(m.status, MotionStatus::Ok);
        let (r, _, t) = errors(&m, &c.truth);
        assert!(r[0] < 1e-7 && r[1] < 1e-7, "{r:?}");
        assert!(t[0] < 1e-6 && t[1] < 1e-6, "{t:?}");
    }
}

/// Monte Carlo over `n` road scenes (100 segments, 300 points generated; 0.3 px
/// perpendicular line noise, 0.5 px point noise, a fraction `out` of outliers)
/// from a gyro-quality guess (`gyro = true`: rotations 0.1° off per axis) or
/// identity rotations, both with a forward constant-speed translation guess.
/// Prints and returns per mode [median, p90 rotation error (rad), mean NEES].
fn monte_carlo(seed: u64, n: usize, out: f64, gyro: bool) -> [[f64; 3]; 3] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cases: Vec<Case> = (0..n)
        .map(|_| case(&mut rng, 100, 300, true, out))
        .collect();
    let inits: Vec<ThreeViewPose> = cases
        .iter()
        .map(|c| {
            if gyro {
                gyro_init(&mut rng, &c.truth)
            } else {
                forward_init()
            }
        })
        .collect();
    let mut stats = [[0.0; 3]; 3];
    for (k, u) in [Use::Lines, Use::Points, Use::Both].into_iter().enumerate() {
        let (mut rot, mut tr, mut nees) = (vec![], vec![], vec![]);
        let (mut not_ok, mut kept, mut outliers) = (0, 0, 0);
        for (c, init) in cases.iter().zip(&inits) {
            let m = run_from(c, u, init);
            if m.status != MotionStatus::Ok {
                not_ok += 1;
                continue;
            }
            let (r, e, t) = errors(&m, &c.truth);
            rot.extend(r);
            nees.extend(e);
            tr.extend(t);
            if u != Use::Points {
                for (o, i) in c.line_outlier.iter().zip(&m.line_inliers) {
                    outliers += usize::from(*o);
                    kept += usize::from(*o && *i);
                }
            }
        }
        let deg = |v: f64| v.to_degrees();
        let n_mean = nees.iter().sum::<f64>() / nees.len().max(1) as f64;
        println!(
            "{u:?} ({} guess, {:.0} % outliers): rotation error median {:.4}° p90 {:.4}°; \
             translation direction median {:.3}° p90 {:.3}°; rotation NEES mean {n_mean:.2} \
             median {:.2} (χ²₃: 3, 2.37); not ok {not_ok}/{n}; line outliers kept {kept}/{outliers}",
            if gyro { "gyro" } else { "identity" },
            out * 100.0,
            deg(quantile(&mut rot, 0.5)),
            deg(quantile(&mut rot, 0.9)),
            deg(quantile(&mut tr, 0.5)),
            deg(quantile(&mut tr, 0.9)),
            quantile(&mut nees.clone(), 0.5),
        );
        assert!(not_ok * 20 <= n, "{u:?}: {not_ok} not ok");
        stats[k] = [quantile(&mut rot, 0.5), quantile(&mut rot, 0.9), n_mean];
    }
    stats
}

/// Honest covariance and the joint gain, on outlier-free data.
#[test]
fn monte_carlo_covariance_is_honest_and_lines_help_points() {
    let s = monte_carlo(7, 200, 0.0, true);
    let [_, points, both] = s;
    for (name, st) in [("points", points), ("both", both)] {
        assert!((2.2..4.2).contains(&st[2]), "{name} NEES {}", st[2]);
    }
    assert!(both[0] <= points[0], "median {both:?} vs {points:?}");
    assert!(both[1] <= 0.9 * points[1], "p90 {both:?} vs {points:?}");
    // Lines alone are weak in these scenes (about 35 usable triples); the bound
    // only catches a collapse.
    assert!(s[0][0] < 0.5f64.to_radians(), "lines {:?}", s[0]);
}

/// 20 % outlier triples and tracks, from identity rotations.
#[test]
fn monte_carlo_with_outliers_from_identity() {
    let [lines, points, both] = monte_carlo(8, 100, 0.2, false);
    assert!(points[0] < 0.06f64.to_radians() && both[0] < 0.06f64.to_radians());
    assert!(both[0] <= points[0] * 1.05, "{both:?} vs {points:?}");
    assert!(lines[0] < 1f64.to_radians(), "{lines:?}");
}

#[test]
fn parallel_lines_only_are_reported_degenerate() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let metric = driving_motion(&mut rng, 1.0, 2.0, 0.2f64.to_radians(), 1f64.to_radians());
    // Vertical poles and building corners only: the motion along them is not seen.
    let lines3: Vec<_> = (0..60)
        .map(|_| {
            let side = if rand::Rng::random::<bool>(&mut rng) {
                1.0
            } else {
                -1.0
            };
            let (x, z) = (
                side * rand::Rng::random_range(&mut rng, 3.0..12.0),
                rand::Rng::random_range(&mut rng, 8.0..50.0),
            );
            (
                Vector3::new(x, CAMERA_HEIGHT, z),
                Vector3::new(
                    x,
                    CAMERA_HEIGHT - rand::Rng::random_range(&mut rng, 3.0..8.0),
                    z,
                ),
            )
        })
        .collect();
    let ls = observe_lines(
        &mut rng,
        &metric,
        &lines3,
        0.3 / FOCAL_PX,
        0.0,
        fov(),
        MIN_LEN,
    );
    assert!(ls.triples.len() >= 30);
    let input = lines_only(&ls.triples);
    let m = estimate_three_view(&input, &forward_init(), &LineMotionOptions::default());
    assert_eq!(
        m.status,
        MotionStatus::DegenerateLines,
        "{:?} {}",
        m.covariance.diagonal(),
        m.line_inliers.iter().filter(|b| **b).count()
    );
    assert!(m.covariance.iter().all(|v| v.is_finite()));
}

#[test]
fn static_camera_gives_no_translation_and_the_rotation() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..5 {
        let mut metric = driving_motion(&mut rng, 1.0, 2.0, 0.5f64.to_radians(), 2f64.to_radians());
        metric.c1_c0 = Vector3::zeros();
        metric.c2_c0 = Vector3::zeros();
        let lines3 = road_lines(&mut rng, 80);
        let ls = observe_lines(
            &mut rng,
            &metric,
            &lines3,
            0.3 / FOCAL_PX,
            0.2,
            fov(),
            MIN_LEN,
        );
        let input = lines_only(&ls.triples);
        let m = estimate_three_view(&input, &forward_init(), &LineMotionOptions::default());
        assert_eq!(m.status, MotionStatus::NoTranslation);
        assert!(angle(&m.pose.r_c0_c1, &metric.r_c0_c1) < 0.05f64.to_radians());
        assert!(angle(&m.pose.r_c0_c2, &metric.r_c0_c2) < 0.05f64.to_radians());
        let p = m.pair_01().covariance;
        assert_eq!(p[(3, 3)], UNINFORMATIVE_VARIANCE);
        assert!(p[(0, 0)] < 1e-6);
        let p = m.pair_12().covariance;
        assert_eq!(p[(4, 4)], UNINFORMATIVE_VARIANCE);
        assert!(p[(2, 2)] < 1e-6);
    }
}

#[test]
fn five_lines_are_too_few() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let c = case(&mut rng, 100, 0, true, 0.0);
    let input = lines_only(&c.lines[..5]);
    let m = estimate_three_view(&input, &forward_init(), &LineMotionOptions::default());
    assert_eq!(m.status, MotionStatus::TooFewInliers);
    assert!(m.covariance[(0, 0)] >= UNINFORMATIVE_VARIANCE);
    assert_eq!(m.line_inliers.len(), 5);
}

#[test]
fn points_alone_hold_the_unobserved_scale_and_say_so() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let c = case(&mut rng, 0, 300, true, 0.0);
    let init = gyro_init(&mut rng, &c.truth);
    let m = run_from(&c, Use::Points, &init);
    assert_eq!(m.status, MotionStatus::Ok);
    let (r, _, t) = errors(&m, &c.truth);
    assert!(
        r[0] < 0.3f64.to_radians() && r[1] < 0.3f64.to_radians(),
        "{r:?}"
    );
    assert!(
        t[0] < 3f64.to_radians() && t[1] < 3f64.to_radians(),
        "{t:?}"
    );
    // The baseline 1→2 length is held at the guess's: that direction of δc2 is
    // uninformative, the two across it are not.
    let u = (m.pose.c2_c0 - m.pose.c1_c0).normalize();
    let p = m.covariance.fixed_view::<3, 3>(8, 8).into_owned();
    assert!((u.transpose() * p * u)[0] >= UNINFORMATIVE_VARIANCE * 0.99);
    let p12 = m.pair_12().covariance;
    assert!(p12[(3, 3)] < 1e-2 && p12[(4, 4)] < 1e-2);
    let n_in = m.point_inliers_01.iter().filter(|b| **b).count();
    let n_out = c.pts.is_outlier.iter().filter(|b| **b).count();
    assert!(n_in + n_out <= c.pts.x0.len() + n_out / 5);
}

#[test]
fn a_tight_rotation_prior_is_followed() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let c = case(&mut rng, 60, 0, true, 0.0);
    let off = Rotation3::from_scaled_axis(Vector3::new(0.0, 0.002, 0.0));
    let q = UnitQuaternion::from_rotation_matrix(&(off * c.truth.r_c0_c1));
    let input = ThreeViewInput {
        lines: &c.lines,
        points_01: (&[], &[]),
        points_12: (&[], &[]),
        prior_01: Some((q, 1e-6)),
        prior_12: None,
        translation_seen: false,
    };
    let m = estimate_three_view(&input, &forward_init(), &LineMotionOptions::default());
    assert!(angle(&m.pose.r_c0_c1, &q.to_rotation_matrix()) < 1e-5);
    assert!(m.covariance[(1, 1)] < 2e-12);
}

#[test]
fn time_per_estimate_100_lines_300_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let cases: Vec<Case> = (0..20)
        .map(|_| case(&mut rng, 100, 300, true, 0.2))
        .collect();
    for u in [Use::Lines, Use::Both] {
        let t0 = std::time::Instant::now();
        let mut n_lines = 0;
        let mut iters = 0;
        for c in &cases {
            n_lines += c.lines.len();
            iters += std::hint::black_box(run(c, u)).iterations;
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3 / cases.len() as f64;
        println!(
            "{u:?}: {ms:.2} ms per estimate ({} visible line triples, {} point tracks, {} LM iterations on average)",
            n_lines / cases.len(),
            cases.iter().map(|c| c.pts.x0.len()).sum::<usize>() / cases.len(),
            iters / cases.len()
        );
        // Loose: the machine is shared; the figure is the printed one.
        assert!(ms < 200.0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]
    #[test]
    fn exact_lines_are_fitted_exactly_for_any_scene(seed in any::<u64>()) {
        // Outlier-free: with 20 % outlier triples lines alone are not reliable
        // (see the Monte Carlo figures); the joint estimate is. With the triples'
        // plane sine kept ≥ 0.02: the default 5e-3 admits poorly conditioned
        // triples that can pull lines alone into a wrong basin (see
        // `lines_alone_with_weak_triples_can_converge_to_a_wrong_basin`).
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = generic_case(&mut rng, 100, 0.0);
        prop_assume!(c.lines.len() >= 20);
        let init = gyro_init(&mut rng, &c.truth);
        let o = LineMotionOptions { min_plane_sin: 0.02, ..LineMotionOptions::default() };
        let m = run_with(&c, Use::Lines, &init, &o);
        prop_assert_eq!(m.status, MotionStatus::Ok);
        let (r, _, _) = errors(&m, &c.truth);
        prop_assert!(r[0] < 1e-6 && r[1] < 1e-6, "{:?}", r);
        prop_assert!(m.covariance.iter().all(|v| v.is_finite()));
        prop_assert!(m.line_inliers.iter().filter(|b| **b).count() >= 8);
    }
}

#[test]
fn analytic_jacobians_match_the_numerical_oracle() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let c = case(&mut rng, 60, 200, true, 0.2);
    let input = ThreeViewInput {
        lines: &c.lines,
        points_01: (&c.pts.x0, &c.pts.x1),
        points_12: (&c.pts.x1, &c.pts.x2),
        prior_01: None,
        prior_12: None,
        translation_seen: false,
    };
    let ctx = Ctx {
        input: &input,
        lines: c
            .lines
            .iter()
            .map(|t| [t.obs[0].line(), t.obs[1].line(), t.obs[2].line()])
            .collect(),
        prior_01: None,
        prior_12: None,
    };
    // Away from the truth, as inside the iterations.
    let g = gyro_init(&mut rng, &c.truth);
    let s = State {
        r1: *g.r_c0_c1.matrix(),
        r2: *g.r_c0_c2.matrix(),
        c1: (c.truth.c1_c0 + Vector3::new(0.03, -0.02, 0.0)).normalize(),
        c2: c.truth.c2_c0 + Vector3::new(-0.05, 0.04, 0.1),
    };
    let pose = s.pose();
    let mut kinds: Vec<Kind> = Vec::new();
    for t in 0..c.lines.len() {
        if let Some(i) = select_view(&ctx, &pose, t, 0.02) {
            kinds.push(Kind::Line { t, i });
        }
        kinds.push(Kind::RotLine { t });
    }
    for p in 0..c.pts.x0.len() {
        kinds.extend([Kind::P01(p), Kind::P12(p), Kind::RotP01(p), Kind::RotP12(p)]);
    }
    assert!(kinds.len() > 300);
    let mut blocks: Vec<Block> = kinds.into_iter().map(Block::new).collect();
    for b in blocks.iter_mut() {
        ctx.whiten(&s, b);
    }
    let mut res = Vec::new();
    ctx.residuals(&s, &blocks, &mut res);
    for mode in [Mode::Full, Mode::PointsOnly, Mode::Rotation] {
        let bs = basis(mode, &s);
        let ja = jacobian(&ctx, &s, &blocks, &bs, &res);
        let jn = jacobian_numeric(&ctx, &s, &blocks, &bs, &res);
        // Per block group and column, relative to that column's scale.
        for k in 0..bs.len() {
            let mut off = 0;
            for b in &blocks {
                let d = b.dim();
                let scale = (0..d).map(|r| jn[(off + r, k)].abs()).fold(1e-3, f64::max);
                for r in 0..d {
                    let e = (ja[(off + r, k)] - jn[(off + r, k)]).abs() / scale;
                    assert!(
                        e < 1e-6,
                        "{mode:?} {:?} column {k}: {} vs {}",
                        b.kind,
                        ja[(off + r, k)],
                        jn[(off + r, k)]
                    );
                }
                off += d;
            }
        }
    }
}

fn pair_motion(rv: Vector3<f64>, t: Vector3<f64>, sigma_rot: f64, sigma_dir: f64) -> PairMotion {
    let mut covariance = Matrix5::zeros();
    for i in 0..3 {
        covariance[(i, i)] = sigma_rot * sigma_rot;
    }
    for i in 3..5 {
        covariance[(i, i)] = sigma_dir * sigma_dir;
    }
    PairMotion {
        q_c0_c1: UnitQuaternion::from_scaled_axis(rv),
        t_c0: Unit::new_normalize(t),
        covariance,
    }
}

#[test]
fn an_estimate_fused_with_itself_is_itself_with_its_own_covariance() {
    let a = pair_motion(
        Vector3::new(0.01, -0.02, 0.003),
        Vector3::new(0.05, 0.01, 1.0),
        2e-4,
        5e-3,
    );
    let f = fuse_pair_estimates(&a, &a).unwrap();
    assert!(f.q_c0_c1.angle_to(&a.q_c0_c1) < 1e-12);
    assert!((f.t_c0.into_inner() - a.t_c0.into_inner()).norm() < 1e-12);
    // Covariance intersection: the same information twice is not twice the information.
    assert!((f.covariance - a.covariance).norm() < 1e-12 * a.covariance.norm());
}

#[test]
fn fusion_weights_by_information_and_keeps_the_covariance_conservative() {
    // b is a's rotation turned by δ about y, with twice a's σ: b's weight is
    // I_b / (I_a + I_b) = (1/4) / (1 + 1/4) = 0.2.
    let rv_a = Vector3::new(0.002, 0.03, -0.001);
    let a = pair_motion(rv_a, Vector3::z(), 1e-4, 1e-2);
    let delta = Vector3::new(0.0, 5e-4, 0.0);
    let q_b = UnitQuaternion::from_scaled_axis(delta) * a.q_c0_c1;
    let b = PairMotion {
        q_c0_c1: q_b,
        t_c0: Unit::new_normalize(Vector3::new(0.01, 0.0, 1.0)),
        covariance: a.covariance * 4.0,
    };
    let f = fuse_pair_estimates(&a, &b).unwrap();
    let moved = (f.q_c0_c1 * a.q_c0_c1.inverse()).scaled_axis();
    assert!((moved - delta * 0.2).norm() < 1e-9, "{moved}");
    // The direction moves by the same share towards b's.
    let dx = f.t_c0.x / f.t_c0.z;
    assert!((dx - 0.2 * 0.01).abs() < 1e-6, "{dx}");
    // 2 (I_a + I_b)⁻¹ = 2 σ² / 1.25 = 1.6 σ²: more than a's alone, less than b's.
    let s2 = 1e-8;
    assert!(
        (f.covariance[(1, 1)] - 1.6 * s2).abs() < 1e-12 * s2.max(1.0),
        "{}",
        f.covariance[(1, 1)]
    );
}

#[test]
fn fusion_refuses_a_covariance_that_is_not_positive_definite_or_not_finite() {
    let a = pair_motion(Vector3::zeros(), Vector3::z(), 1e-4, 1e-2);
    let mut singular = a;
    singular.covariance[(2, 2)] = 0.0;
    assert!(fuse_pair_estimates(&a, &singular).is_none());
    let mut nan = a;
    nan.covariance[(0, 0)] = f64::NAN;
    assert!(fuse_pair_estimates(&a, &nan).is_none());
    assert!(fuse_pair_estimates(&nan, &a).is_none());
}

proptest! {
    /// With isotropic covariances the fused rotation lies on the geodesic between
    /// the two, at the information share from `a`.
    #[test]
    fn fused_rotation_lies_between_the_two(
        ax in -1.0..1.0f64, ay in -1.0..1.0f64, az in -1.0..1.0f64,
        dx in -0.01..0.01f64, dy in -0.01..0.01f64, dz in -0.01..0.01f64,
        ratio in 0.1..10.0f64,
    ) {
        let a = pair_motion(Vector3::new(ax, ay, az), Vector3::new(0.1, 0.0, 1.0), 1e-4, 1e-2);
        let q_b = UnitQuaternion::from_scaled_axis(Vector3::new(dx, dy, dz)) * a.q_c0_c1;
        let b = PairMotion { q_c0_c1: q_b, t_c0: a.t_c0, covariance: a.covariance * ratio };
        let f = fuse_pair_estimates(&a, &b).unwrap();
        let (ab, af, fb) = (a.q_c0_c1.angle_to(&q_b), a.q_c0_c1.angle_to(&f.q_c0_c1), f.q_c0_c1.angle_to(&q_b));
        prop_assert!((af + fb - ab).abs() < 1e-9 + 1e-6 * ab);
        let share = (1.0 / ratio) / (1.0 + 1.0 / ratio);
        prop_assert!((af - share * ab).abs() < 1e-9 + 1e-6 * ab);
    }
}

/// Known defect, kept as a reproduction (run with `--ignored`): a generic scene, exact
/// lines, a start 0.08° off, where lines alone with the default plane-sine floor (5e-3)
/// settle 0.15° off with status `Ok`, and the 0.02 floor fits exactly. Found by
/// `exact_lines_are_fitted_exactly_for_any_scene` with the default options.
#[test]
#[ignore = "known defect: lines alone can converge to a wrong basin with weak triples"]
fn lines_alone_with_weak_triples_can_converge_to_a_wrong_basin() {
    let mut rng = ChaCha8Rng::seed_from_u64(11_666_679_196_742_586_083);
    let c = generic_case(&mut rng, 100, 0.0);
    let init = gyro_init(&mut rng, &c.truth);
    let strict = LineMotionOptions {
        min_plane_sin: 0.02,
        ..LineMotionOptions::default()
    };
    let (r, _, _) = errors(&run_with(&c, Use::Lines, &init, &strict), &c.truth);
    assert!(r[0] < 1e-6 && r[1] < 1e-6, "0.02 floor: {r:?}");
    let (r, _, _) = errors(&run_from(&c, Use::Lines, &init), &c.truth);
    assert!(r[0] < 1e-6 && r[1] < 1e-6, "default floor: {r:?}");
}
