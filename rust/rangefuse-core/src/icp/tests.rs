//! ICP against known transforms on synthetic clouds, degenerate inputs and bad input.
#![allow(clippy::unwrap_used)]

use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::*;
use crate::transform::{matrix_from_isometry, transform_points, IDENTITY};

/// Height of the wavy test surface at (x, y), metres.
fn wave(x: f64, y: f64) -> f64 {
    0.1 * (3.1 * x).sin() * (2.7 * y).cos() + 0.04 * (7.3 * x + 2.1 * y).sin()
}

/// `n` random samples of the wavy surface over [-1, 1]^2 with Gaussian noise `sigma` in z.
fn wavy_surface(n: usize, sigma: f64, seed: u64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma.max(1e-300)).unwrap();
    (0..n)
        .map(|_| {
            let x = rng.random_range(-1.0..1.0);
            let y = rng.random_range(-1.0..1.0);
            let e = if sigma > 0.0 { noise.sample(&mut rng) } else { 0.0 };
            [x, y, wave(x, y) + e]
        })
        .collect()
}

/// `n` random samples of a closed lumpy surface (a "potato") of radius about 0.5 m.
fn blob(n: usize, sigma: f64, seed: u64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma.max(1e-300)).unwrap();
    (0..n)
        .map(|_| {
            let z: f64 = rng.random_range(-1.0..1.0);
            let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let s = (1.0 - z * z).sqrt();
            let theta = z.acos();
            let e = if sigma > 0.0 { noise.sample(&mut rng) } else { 0.0 };
            let r = 0.5 * (1.0 + 0.25 * (3.0 * theta).sin() * (2.0 * phi).cos()) + e;
            [0.9 * r * s * phi.cos(), 0.7 * r * s * phi.sin(), r * z]
        })
        .collect()
}

/// (rotation error in radians, translation error in data units) of `est` against `truth`.
fn error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let d = truth.inverse() * est;
    (d.rotation.angle(), d.translation.vector.norm())
}

fn motion(deg: f64, axis: [f64; 3], t: [f64; 3]) -> Isometry3<f64> {
    let axis = Vector3::from(axis).normalize() * deg.to_radians();
    Isometry3::new(Vector3::from(t), axis)
}

fn settings(method: IcpMethod, distance: f64) -> IcpSettings {
    IcpSettings { num_threads: Some(2), ..IcpSettings::new(method, distance) }
}

/// The source is the target seen from a moved sensor: `source = t_true^-1 * target`.
fn moved(target: &[Point3], t_true: &Isometry3<f64>) -> Vec<Point3> {
    transform_points(&t_true.inverse(), target)
}

#[test]
fn exact_copies_are_recovered_to_rounding_by_both_methods() {
    let target = wavy_surface(5000, 0.0, 1);
    let t_true = motion(4.0, [0.3, -0.5, 1.0], [0.03, -0.02, 0.01]);
    let source = moved(&target, &t_true);
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let mut s = settings(method, 0.2);
        s.max_iterations = 200;
        let r = icp(&source, &target, &IDENTITY, None, &s).unwrap();
        let (rot, trans) = error(&r.t_target_source, &t_true);
        assert!(r.converged, "{method:?}: {:?}", r.stop_reason);
        assert!(rot < 1e-7 && trans < 1e-7, "{method:?}: {rot:e} rad, {trans:e}");
        assert!(r.conditioning > 1e-3 && r.conditioning <= 1.0, "{}", r.conditioning);
        assert!(r.rmse < 1e-6 && (r.fitness - 1.0).abs() < 1e-12, "{method:?}: {r:?}");
    }
}

#[test]
fn independent_noisy_samples_are_aligned_within_noise() {
    // Two independent samplings with 1 mm noise: no exact correspondences exist.
    let target = wavy_surface(12_000, 0.001, 2);
    let t_true = motion(3.0, [1.0, 0.2, 0.4], [0.02, 0.03, -0.01]);
    let source = moved(&wavy_surface(12_000, 0.001, 3), &t_true);
    for (method, tol_deg, tol_m) in
        [(IcpMethod::PointToPlane, 0.02, 0.001), (IcpMethod::PointToPoint, 0.15, 0.003)]
    {
        // Point-to-point slides slowly along a smooth surface: give it more iterations.
        let mut s = settings(method, 0.1);
        s.max_iterations = 150;
        let r = icp(&source, &target, &IDENTITY, None, &s).unwrap();
        let (rot, trans) = error(&r.t_target_source, &t_true);
        println!("{method:?}: {} deg {trans:e} m {:?}", rot.to_degrees(), r.stop_reason);
        assert!(rot.to_degrees() < tol_deg && trans < tol_m, "{method:?}: {rot:e}, {trans:e}");
        assert!(r.fitness > 0.9, "{r:?}");
        // Independent samples of the same noisy surface: the RMS point distance is the spacing
        // scale, the final RMSE cannot be far below the start.
        assert!(r.rmse <= r.history[0].rmse);
    }
}

#[test]
fn blob_is_recovered_with_each_robust_kernel() {
    let target = blob(8000, 0.0005, 4);
    let t_true = motion(6.0, [0.2, 1.0, -0.3], [0.02, 0.0, -0.03]);
    let source = moved(&blob(8000, 0.0005, 5), &t_true);
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        for kernel in [RobustKernel::None, RobustKernel::Huber(0.01), RobustKernel::Tukey(0.05)] {
            let mut s = settings(method, 0.1);
            s.robust_kernel = kernel;
            s.max_iterations = 150;
            let r = icp(&source, &target, &IDENTITY, None, &s).unwrap();
            let (rot, trans) = error(&r.t_target_source, &t_true);
            assert!(
                rot.to_degrees() < 0.2 && trans < 0.002,
                "{method:?} {kernel:?}: {:.4} deg, {trans:e} m, {:?}",
                rot.to_degrees(),
                r.stop_reason
            );
        }
    }
}

#[test]
fn tukey_resists_outliers_that_pull_least_squares_off() {
    let target = wavy_surface(10_000, 0.0005, 6);
    let t_true = motion(2.0, [0.0, 0.0, 1.0], [0.02, -0.01, 0.005]);
    let mut source = moved(&wavy_surface(10_000, 0.0005, 7), &t_true);
    // 30 % outliers floating 2-8 cm above the surface on one side, inside the gate.
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..3000 {
        let x: f64 = rng.random_range(0.0..1.0);
        let y: f64 = rng.random_range(-1.0..1.0);
        let p = [x, y, wave(x, y) + rng.random_range(0.02..0.08)];
        source.push(crate::transform::transform_point(&t_true.inverse(), &p));
    }
    let run = |kernel| {
        let mut s = settings(IcpMethod::PointToPlane, 0.1);
        s.robust_kernel = kernel;
        let r = icp(&source, &target, &IDENTITY, None, &s).unwrap();
        error(&r.t_target_source, &t_true)
    };
    let (rot_ls, trans_ls) = run(RobustKernel::None);
    let (rot_t, trans_t) = run(RobustKernel::Tukey(0.01));
    assert!(rot_t.to_degrees() < 0.02 && trans_t < 0.001, "tukey: {rot_t:e}, {trans_t:e}");
    assert!(trans_ls > 5.0 * trans_t, "least squares {trans_ls:e} vs tukey {trans_t:e}");
    let _ = rot_ls;
}

#[test]
fn pyramid_recovers_a_large_rotation_that_a_tight_gate_cannot() {
    let target = blob(10_000, 0.0005, 9);
    let t_true = motion(45.0, [0.3, 1.0, 0.1], [0.05, -0.04, 0.03]);
    let source = moved(&blob(10_000, 0.0005, 10), &t_true);
    let plain =
        icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPlane, 0.02)).unwrap();
    let (rot_plain, _) = error(&plain.t_target_source, &t_true);
    assert!(rot_plain.to_degrees() > 10.0, "a 2 cm gate alone should not reach 45 degrees");

    let s = settings(IcpMethod::PointToPlane, 0.02)
        .with_voxel_pyramid(&[0.08, 0.04, 0.02, 0.005], Some(&[0.4, 0.15, 0.05, 0.02]))
        .unwrap();
    let r = icp(&source, &target, &IDENTITY, None, &s).unwrap();
    let (rot, trans) = error(&r.t_target_source, &t_true);
    assert!(r.converged, "{:?}", r.stop_reason);
    assert!(rot.to_degrees() < 0.05 && trans < 0.001, "{:.4} deg, {trans:e}", rot.to_degrees());
    let levels: Vec<usize> = r.history.iter().map(|h| h.level).collect();
    assert_eq!(levels.first(), Some(&0));
    assert_eq!(levels.last(), Some(&3));
    assert!(levels.windows(2).all(|w| w[0] <= w[1]));
}

#[test]
fn history_ends_at_the_returned_transform() {
    let target = wavy_surface(3000, 0.0, 11);
    let t_true = motion(2.0, [1.0, 1.0, 0.0], [0.01, 0.0, 0.0]);
    let source = moved(&target, &t_true);
    let r =
        icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPlane, 0.1)).unwrap();
    assert_eq!(r.history.len(), r.iterations + 1);
    let last = r.history.last().unwrap();
    assert_eq!((last.rmse, last.fitness), (r.rmse, r.fitness));
    // Re-evaluating at the returned transform gives the same statistics.
    let again = icp(
        &source,
        &target,
        &matrix_from_isometry(&r.t_target_source),
        None,
        &IcpSettings { max_iterations: 0, ..settings(IcpMethod::PointToPlane, 0.1) },
    )
    .unwrap();
    assert_eq!(again.iterations, 0);
    assert_eq!(again.stop_reason, StopReason::MaxIterations);
    assert!(!again.converged);
    assert!((again.rmse - r.rmse).abs() <= 1e-9 * r.rmse.max(1e-12));
}

#[test]
fn max_iterations_is_not_reported_as_converged() {
    let target = wavy_surface(3000, 0.0, 12);
    let source = moved(&target, &motion(5.0, [0.0, 0.0, 1.0], [0.05, 0.0, 0.0]));
    let s = IcpSettings { max_iterations: 2, ..settings(IcpMethod::PointToPoint, 0.2) };
    let r = icp(&source, &target, &IDENTITY, None, &s).unwrap();
    assert_eq!(r.iterations, 2);
    assert_eq!(r.stop_reason, StopReason::MaxIterations);
    assert!(!r.converged);
}

#[test]
fn one_and_two_threads_give_bit_identical_results() {
    let target = wavy_surface(8000, 0.001, 13);
    let source = moved(&wavy_surface(8000, 0.001, 14), &motion(3.0, [1.0, 0.0, 1.0], [0.02; 3]));
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let mut s = IcpSettings::new(method, 0.1).with_voxel_pyramid(&[0.02, 0.01], None).unwrap();
        s.robust_kernel = RobustKernel::Huber(0.01);
        s.num_threads = Some(1);
        let a = icp(&source, &target, &IDENTITY, None, &s).unwrap();
        s.num_threads = Some(2);
        let b = icp(&source, &target, &IDENTITY, None, &s).unwrap();
        assert_eq!(a, b, "{method:?}");
    }
}

#[test]
fn given_normals_match_estimated_ones() {
    let target = wavy_surface(5000, 0.0, 15);
    let normals = crate::normals::estimate_normals(&target, 20, [0.0, 0.0, 5.0], None).unwrap();
    // Flip half of them: the sign of a normal carries no information in point-to-plane.
    let flipped: Vec<Point3> = normals
        .normals
        .iter()
        .enumerate()
        .map(|(i, n)| if i % 2 == 0 { *n } else { [-n[0], -n[1], -n[2]] })
        .collect();
    let source = moved(&target, &motion(3.0, [0.0, 1.0, 0.0], [0.0, 0.02, 0.0]));
    let s = settings(IcpMethod::PointToPlane, 0.1);
    let a = icp(&source, &target, &IDENTITY, None, &s).unwrap();
    let b = icp(&source, &target, &IDENTITY, Some(&flipped), &s).unwrap();
    let (rot, trans) = error(&a.t_target_source, &b.t_target_source);
    assert!(rot < 1e-9 && trans < 1e-9);
}

/// A flat grid: point-to-plane cannot see translations within the plane or rotations about
/// its normal.
fn plane_grid(n: usize, spacing: f64) -> Vec<Point3> {
    (0..n * n).map(|i| [(i % n) as f64 * spacing, (i / n) as f64 * spacing, 0.0]).collect()
}

#[test]
fn a_plane_slid_along_itself_is_reported_degenerate_by_point_to_plane() {
    let target = plane_grid(60, 0.01);
    let t_true = Isometry3::translation(0.05, 0.03, 0.0);
    let source = moved(&target, &t_true);
    let r =
        icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPlane, 0.1)).unwrap();
    assert_eq!(r.stop_reason, StopReason::Degenerate);
    assert!(!r.converged);
    assert!(r.conditioning <= DEGENERACY_RATIO, "{}", r.conditioning);
    // No update was applied: the identity is returned as it came, not a guess.
    assert_eq!(r.t_target_source, Isometry3::identity());
}

#[test]
fn a_line_is_degenerate_for_point_to_point() {
    let target: Vec<Point3> = (0..200).map(|i| [i as f64 * 0.01, 0.0, 0.0]).collect();
    let source = moved(&target, &Isometry3::translation(0.003, 0.0, 0.0));
    let r =
        icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPoint, 0.1)).unwrap();
    assert_eq!(r.stop_reason, StopReason::Degenerate);
    assert!(!r.converged);
}

#[test]
fn far_apart_clouds_report_too_few_correspondences() {
    let target = wavy_surface(1000, 0.0, 16);
    let source = moved(&target, &Isometry3::translation(5.0, 0.0, 0.0));
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let r = icp(&source, &target, &IDENTITY, None, &settings(method, 0.05)).unwrap();
        let needed = method.min_correspondences();
        assert_eq!(r.stop_reason, StopReason::TooFewCorrespondences { found: 0, needed });
        assert!(!r.converged && r.iterations == 0 && r.fitness == 0.0 && r.rmse.is_nan());
        assert_eq!(r.t_target_source, Isometry3::identity());
    }
}

#[test]
fn bad_input_is_an_error_naming_the_argument() {
    let pts = wavy_surface(100, 0.0, 17);
    let s = settings(IcpMethod::PointToPlane, 0.1);
    let arg_of = |r: Result<IcpResult>| match r {
        Err(Error::TooFewPoints { arg, .. })
        | Err(Error::NonFinite { arg, .. })
        | Err(Error::InvalidParameter { arg, .. })
        | Err(Error::NotRigid { arg, .. })
        | Err(Error::ShapeMismatch { arg, .. }) => arg,
        other => panic!("expected an input error, got {other:?}"),
    };
    assert_eq!(arg_of(icp(&[], &pts, &IDENTITY, None, &s)), "source");
    assert_eq!(arg_of(icp(&pts, &[], &IDENTITY, None, &s)), "target");
    assert_eq!(arg_of(icp(&pts[..5], &pts, &IDENTITY, None, &s)), "source");
    let mut nan = pts.clone();
    nan[7][1] = f64::NAN;
    assert_eq!(arg_of(icp(&nan, &pts, &IDENTITY, None, &s)), "source");
    assert_eq!(arg_of(icp(&pts, &nan, &IDENTITY, None, &s)), "target");
    for d in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let bad = settings(IcpMethod::PointToPoint, d);
        assert_eq!(arg_of(icp(&pts, &pts, &IDENTITY, None, &bad)), "max_correspondence_distance");
    }
    let mut scaled = IDENTITY;
    scaled[1][1] = 1.5;
    assert_eq!(arg_of(icp(&pts, &pts, &scaled, None, &s)), "init");
    let mut reflection = IDENTITY;
    reflection[2][2] = -1.0;
    assert_eq!(arg_of(icp(&pts, &pts, &reflection, None, &s)), "init");
    assert_eq!(arg_of(icp(&pts, &pts, &IDENTITY, Some(&pts[..10]), &s)), "target_normals");
    for voxels in [&[0.01, 0.02][..], &[0.01, 0.01], &[0.02, -0.01], &[0.0]] {
        let r = s.clone().with_voxel_pyramid(voxels, None).map(|_| unreachable!());
        assert_eq!(arg_of(r), "voxel_sizes", "{voxels:?}");
    }
    let r = s.clone().with_voxel_pyramid(&[0.02, 0.01], Some(&[0.1])).map(|_| unreachable!());
    assert_eq!(arg_of(r), "max_correspondence_distance");
    let bad_kernel = IcpSettings { robust_kernel: RobustKernel::Tukey(0.0), ..s.clone() };
    assert_eq!(arg_of(icp(&pts, &pts, &IDENTITY, None, &bad_kernel)), "robust");
    let bad_threads = IcpSettings { num_threads: Some(0), ..s.clone() };
    assert_eq!(arg_of(icp(&pts, &pts, &IDENTITY, None, &bad_threads)), "num_threads");
}

#[test]
fn coincident_points_do_not_panic() {
    let target = vec![[1.0, 1.0, 1.0]; 500];
    let source = vec![[1.0, 1.0, 1.001]; 500];
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let r = icp(&source, &target, &IDENTITY, None, &settings(method, 0.1)).unwrap();
        // Point-to-plane finds no target plane at all: no usable correspondence.
        assert!(
            matches!(
                r.stop_reason,
                StopReason::Degenerate | StopReason::TooFewCorrespondences { found: 0, .. }
            ),
            "{method:?}: {:?}",
            r.stop_reason
        );
        assert!(!r.converged);
    }
}

#[test]
fn robust_weights_follow_their_definitions() {
    let h = RobustKernel::Huber(0.5);
    assert_eq!(h.weight(0.2), 1.0);
    assert_eq!(h.weight(-1.0), 0.5);
    let t = RobustKernel::Tukey(2.0);
    assert_eq!(t.weight(0.0), 1.0);
    assert!((t.weight(1.0) - 0.5625).abs() < 1e-15);
    assert_eq!(t.weight(-2.5), 0.0);
}

#[test]
fn a_noisy_plane_slid_along_itself_reports_poor_conditioning() {
    // Noise tilts the normals a little, so the system is not rank-deficient, but nothing real
    // constrains the in-plane motion: the conditioning says so.
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let noise = Normal::new(0.0, 0.001).unwrap();
    let mut jitter = |p: Point3| [p[0], p[1], p[2] + noise.sample(&mut rng)];
    let target: Vec<Point3> = plane_grid(60, 0.01).into_iter().map(&mut jitter).collect();
    let source: Vec<Point3> = plane_grid(60, 0.01)
        .into_iter()
        .map(|p| jitter([p[0] - 0.05, p[1] - 0.03, p[2]]))
        .collect();
    let r =
        icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPlane, 0.1)).unwrap();
    assert!(r.conditioning < 1e-2, "{r:?}");
    // A surface with real relief is far better conditioned.
    let wavy = wavy_surface(3600, 0.001, 19);
    let moved_wavy = moved(&wavy, &Isometry3::translation(0.05, 0.03, 0.0));
    let w =
        icp(&moved_wavy, &wavy, &IDENTITY, None, &settings(IcpMethod::PointToPlane, 0.1)).unwrap();
    assert!(w.conditioning > 10.0 * r.conditioning, "{} vs {}", w.conditioning, r.conditioning);
}

#[test]
fn extreme_but_valid_gates_still_find_the_correspondences() {
    let target = wavy_surface(2000, 0.0, 20);
    let source = moved(&target, &Isometry3::translation(0.01, 0.0, 0.0));
    for gate in [1e308, 1e30] {
        let r = icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPlane, gate))
            .unwrap();
        assert!(r.converged && r.fitness == 1.0, "{gate:e}: {r:?}");
    }
}

#[test]
fn a_collinear_target_is_degenerate_not_too_few_correspondences() {
    // Every source point pairs with the line within the gate (fitness 1), but a line has no
    // plane: point-to-plane has nothing to solve, which is degeneracy, not a missing pair.
    let target: Vec<Point3> = (0..200).map(|i| [i as f64 / 200.0, 0.0, 0.0]).collect();
    let source: Vec<Point3> = target.iter().map(|p| [p[0], 0.001, 0.0]).collect();
    let r =
        icp(&source, &target, &IDENTITY, None, &settings(IcpMethod::PointToPlane, 0.05)).unwrap();
    assert_eq!(r.stop_reason, StopReason::Degenerate);
    assert!(!r.converged);
    assert!((r.fitness - 1.0).abs() < 1e-12);
}
