//! ICP (point-to-point, point-to-plane) and normal estimation on a seeded 100k-point terrain.
//!
//! `cargo bench -p rangefuse-core --bench icp`; each ICP call includes building the target's
//! tree (and, for point-to-plane, its normals), as a user's call does.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rangefuse_core::icp::{icp, IcpMethod, IcpSettings};
use rangefuse_core::normals::estimate_normals;
use rangefuse_core::transform::{transform_points, IDENTITY};
use rangefuse_core::{knn, KdTree, Point3};

/// Rolling terrain over a 10 m x 10 m square, with rocks and 2 mm noise, sampled at random.
fn terrain(n: usize, seed: u64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.002).expect("valid sigma");
    (0..n)
        .map(|_| {
            let x: f64 = rng.random_range(0.0..10.0);
            let y: f64 = rng.random_range(0.0..10.0);
            let z = 0.4 * (0.6 * x).sin() * (0.5 * y).cos()
                + 0.1 * (2.3 * x + 1.7 * y).sin()
                + 0.03 * (7.1 * x).cos() * (6.3 * y).sin();
            [x, y, z + noise.sample(&mut rng)]
        })
        .collect()
}

/// The pair of the benchmark: independent samplings, the source moved by 5 degrees and
/// (5, -3, 2) cm.
fn pair(n: usize) -> (Vec<Point3>, Vec<Point3>) {
    let target = terrain(n, 1);
    let t = Isometry3::new(
        Vector3::new(0.05, -0.03, 0.02),
        Vector3::new(0.2, 0.3, 1.0).normalize() * 5f64.to_radians(),
    );
    (transform_points(&t.inverse(), &terrain(n, 2)), target)
}

fn bench_icp(c: &mut Criterion) {
    let n = 100_000;
    let (source, target) = pair(n);
    let mut group = c.benchmark_group("icp_100k");
    group.sample_size(10);
    group.throughput(Throughput::Elements(n as u64));
    for threads in [1, 2] {
        for (name, method) in [
            ("point_to_point", IcpMethod::PointToPoint),
            ("point_to_plane", IcpMethod::PointToPlane),
        ] {
            // A fixed number of iterations, so that the time per element is comparable.
            let settings = IcpSettings {
                max_iterations: 20,
                relative_rmse: 0.0,
                relative_rotation: 0.0,
                relative_translation: 0.0,
                num_threads: Some(threads),
                ..IcpSettings::new(method, 0.2)
            };
            group.bench_with_input(
                BenchmarkId::new(format!("{name}_20it"), threads),
                &settings,
                |b, s| b.iter(|| icp(&source, &target, &IDENTITY, None, s).expect("valid input")),
            );
        }
        group.bench_with_input(BenchmarkId::new("normals_k20", threads), &threads, |b, &t| {
            b.iter(|| estimate_normals(&target, 20, [5.0, 5.0, 10.0], Some(t)).expect("valid"))
        });
        // The 20-NN query alone (tree prebuilt), to split the normals' time into search and
        // eigen-solve.
        let tree = KdTree::new(&target).expect("valid");
        group.bench_with_input(BenchmarkId::new("knn_k20", threads), &threads, |b, &t| {
            b.iter(|| knn(&tree, &target, 20, Some(t)).expect("valid"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_icp);
criterion_main!(benches);
