//! criterion benches of the global registration by elevation images (`register_elevation`):
//! a 1.2 m x 0.9 m levelled terrain cloud of 300k points (a VGA Kinect's) against a part of it
//! of 100k points turned by 123 degrees and moved, on 1 and 2 threads, on seeded data built
//! here.
//!
//! `cargo bench -p rangefuse-core --bench elevation`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rangefuse_core::elevation::{register_elevation, ElevationSettings};
use rangefuse_core::Point3;

/// Ten 5-10 cm boxes on a 1.2 m x 0.9 m ground with 2 mm noise, `n` random points.
fn terrain(seed: u64, n: usize, x0: f64, x1: f64, y0: f64, y1: f64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut brng = ChaCha8Rng::seed_from_u64(7);
    let boxes: Vec<[f64; 5]> = (0..10)
        .map(|_| {
            let (x, y) = (1.1 * brng.random::<f64>(), 0.8 * brng.random::<f64>());
            let w = 0.05 + 0.1 * brng.random::<f64>();
            [x, y, x + w, y + 0.05 + 0.1 * brng.random::<f64>(), 0.05 + 0.05 * brng.random::<f64>()]
        })
        .collect();
    (0..n)
        .map(|_| {
            let x = x0 + (x1 - x0) * rng.random::<f64>();
            let y = y0 + (y1 - y0) * rng.random::<f64>();
            let h = boxes
                .iter()
                .filter(|b| x >= b[0] && x < b[2] && y >= b[1] && y < b[3])
                .map(|b| b[4])
                .fold(0.0, f64::max);
            [x, y, h + 0.002 * (rng.random::<f64>() - 0.5)]
        })
        .collect()
}

fn bench_elevation(c: &mut Criterion) {
    let fixed = terrain(1, 300_000, 0.0, 1.2, 0.0, 0.9);
    let (s, co) = 123f64.to_radians().sin_cos();
    let moving: Vec<Point3> = terrain(2, 100_000, 0.3, 0.9, 0.2, 0.7)
        .iter()
        .map(|p| [co * p[0] + s * p[1] + 2.0, -s * p[0] + co * p[1] - 1.0, p[2]])
        .collect();
    let mut g = c.benchmark_group("register_elevation");
    g.sample_size(10);
    g.throughput(Throughput::Elements((fixed.len() + moving.len()) as u64));
    for threads in [1, 2] {
        let set = ElevationSettings { num_threads: Some(threads), ..Default::default() };
        g.bench_with_input(BenchmarkId::new("threads", threads), &set, |b, set| {
            b.iter(|| register_elevation(&fixed, &moving, set).expect("registers"))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_elevation);
criterion_main!(benches);
