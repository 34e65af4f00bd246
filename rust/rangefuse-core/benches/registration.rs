//! FPFH, GICP and global registration on seeded terrain.
//!
//! `cargo bench -p rangefuse-core --bench registration`: FPFH of a 5 mm-voxel terrain patch
//! (radius 2.5 cm, at most 100 neighbours), GICP on a 100k-point terrain pair (20 fixed
//! iterations, covariances of both clouds included, as a user's call does), and the whole
//! `register` of two overlapping rocky patches in a random relative pose.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rangefuse_core::fpfh::fpfh;
use rangefuse_core::icp::{icp, IcpMethod, IcpSettings};
use rangefuse_core::normals::estimate_normals;
use rangefuse_core::transform::{transform_points, IDENTITY};
use rangefuse_core::{register, voxel_downsample, Point3, RegisterSettings};

/// Rolling terrain over `[x0, x0 + 1] x [0, 1]` m, 1 mm noise, sampled at random.
fn terrain(n: usize, x0: f64, seed: u64) -> Vec<Point3> {
    rocky_terrain(n, x0, seed, &[])
}

/// A rock: centre `(x, y)`, radius and height, metres.
type Rock = (f64, f64, f64, f64);

/// Rocks scattered at random (seed 99) over `[0, 1.4] x [0, 1]` m: the rolling terrain alone
/// repeats itself (two motions fit it almost equally, which `register` rightly refuses).
fn rocks() -> Vec<Rock> {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    (0..40)
        .map(|_| {
            (
                rng.random_range(0.0..1.4),
                rng.random_range(0.0..1.0),
                rng.random_range(0.02..0.06),
                rng.random_range(0.02..0.08),
            )
        })
        .collect()
}

/// [`terrain`] with Gaussian `rocks` on it.
fn rocky_terrain(n: usize, x0: f64, seed: u64, rocks: &[Rock]) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.001).expect("valid sigma");
    (0..n)
        .map(|_| {
            let x: f64 = x0 + rng.random_range(0.0..1.0);
            let y: f64 = rng.random_range(0.0..1.0);
            let z = 0.08 * (6.0 * x).sin() * (5.0 * y).cos()
                + 0.03 * (23.0 * x + 17.0 * y).sin()
                + 0.01 * (71.0 * x).cos() * (63.0 * y).sin()
                + rocks
                    .iter()
                    .map(|&(cx, cy, r, h)| {
                        h * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * r * r)).exp()
                    })
                    .sum::<f64>();
            [x, y, z + noise.sample(&mut rng)]
        })
        .collect()
}

fn bench_fpfh(c: &mut Criterion) {
    let points = voxel_downsample(&terrain(200_000, 0.0, 1), 0.005).expect("valid");
    let normals = estimate_normals(&points, 20, [0.5, 0.5, 5.0], None).expect("valid").normals;
    let mut group = c.benchmark_group("fpfh");
    group.sample_size(10);
    group.throughput(Throughput::Elements(points.len() as u64));
    for threads in [1, 2] {
        group.bench_with_input(BenchmarkId::new("r25mm_nn100", threads), &threads, |b, &t| {
            b.iter(|| fpfh(&points, &normals, 0.025, Some(100), Some(t)).expect("valid"))
        });
    }
    group.finish();
}

fn bench_gicp(c: &mut Criterion) {
    let n = 100_000;
    let target = terrain(n, 0.0, 1);
    let t = Isometry3::new(
        Vector3::new(0.01, -0.008, 0.004),
        Vector3::new(0.2, 0.3, 1.0).normalize() * 2f64.to_radians(),
    );
    let source = transform_points(&t.inverse(), &terrain(n, 0.0, 2));
    let mut group = c.benchmark_group("gicp_100k");
    group.sample_size(10);
    group.throughput(Throughput::Elements(n as u64));
    for threads in [1, 2] {
        let settings = IcpSettings {
            max_iterations: 20,
            relative_rmse: 0.0,
            relative_rotation: 0.0,
            relative_translation: 0.0,
            num_threads: Some(threads),
            ..IcpSettings::new(IcpMethod::Gicp, 0.05)
        };
        group.bench_with_input(BenchmarkId::new("gicp_20it", threads), &settings, |b, s| {
            b.iter(|| icp(&source, &target, &IDENTITY, None, s).expect("valid input"))
        });
    }
    group.finish();
}

fn bench_register(c: &mut Criterion) {
    // Two rocky patches overlapping by 60 %, the source turned by 120 degrees and moved.
    let rocks = rocks();
    let target = rocky_terrain(60_000, 0.0, 3, &rocks);
    let t = Isometry3::new(Vector3::new(0.4, -0.2, 0.3), Vector3::new(0.3, -0.5, 2.0));
    let source = transform_points(&t.inverse(), &rocky_terrain(60_000, 0.4, 4, &rocks));
    // The timed call must be right, not only fast.
    let settings = RegisterSettings { voxel_size: Some(0.02), ..RegisterSettings::default() };
    let found = register(&source, &target, &settings).expect("registrable");
    let miss = (found.t_target_source.inverse() * t).translation.vector.norm();
    assert!(miss < 2e-3, "register is {miss} m from the truth");
    let mut group = c.benchmark_group("register");
    group.sample_size(10);
    group.throughput(Throughput::Elements(source.len() as u64));
    for threads in [1, 2] {
        let settings = RegisterSettings {
            voxel_size: Some(0.02),
            num_threads: Some(threads),
            ..RegisterSettings::default()
        };
        group.bench_with_input(BenchmarkId::new("terrain_60k", threads), &settings, |b, s| {
            b.iter(|| register(&source, &target, s).expect("registrable"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_fpfh, bench_gicp, bench_register);
criterion_main!(benches);
