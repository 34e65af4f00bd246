//! criterion benches of the co-registration kernels: the synthetic depth image of 2.7 million
//! reference points (the co-registration paper's equation 1; mean, nearest and front mean, f64
//! and f32 points) and the Welford statistics of a stack of 100 VGA frames, on seeded data
//! built here.
//!
//! `cargo bench -p rangefuse-core --bench render`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rangefuse_core::depth::Intrinsics;
use rangefuse_core::render::{
    synthetic_depth, DeviceCamera, FrameStack, PixelDepth, RenderSettings,
};
use rangefuse_core::transform::IDENTITY;
use rangefuse_core::Point3;

const K: Intrinsics = Intrinsics { fx: 594.25, fy: 592.48, cx: 339.79, cy: 242.50 };

/// `n` points 1-10 m in front of a VGA camera, spread over its image (and 20 px beyond).
fn points(n: usize, seed: u64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let z = 1.0 + 9.0 * rng.random::<f64>();
            let u = -20.0 + 680.0 * rng.random::<f64>();
            let v = -20.0 + 520.0 * rng.random::<f64>();
            [(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z]
        })
        .collect()
}

fn bench_synthetic_depth(c: &mut Criterion) {
    let mut g = c.benchmark_group("synthetic_depth");
    g.sample_size(20);
    let n = 2_700_000;
    let pts = points(n, 1);
    let cam = DeviceCamera::pinhole(K, 640, 480);
    g.throughput(Throughput::Elements(n as u64));
    let pts32: Vec<[f32; 3]> = pts.iter().map(|p| p.map(|c| c as f32)).collect();
    let modes = [
        ("mean", PixelDepth::Mean),
        ("nearest", PixelDepth::Nearest),
        ("front_mean_5cm", PixelDepth::FrontMean { tolerance: 0.05 }),
    ];
    for (name, mode) in modes {
        for threads in [1usize, 2] {
            let s = RenderSettings {
                pixel_depth: mode,
                num_threads: Some(threads),
                ..Default::default()
            };
            g.bench_with_input(BenchmarkId::new(name, threads), &pts, |b, pts| {
                b.iter(|| synthetic_depth(pts, &IDENTITY, &cam, &s))
            });
        }
    }
    for threads in [1usize, 2] {
        let s = RenderSettings { num_threads: Some(threads), ..Default::default() };
        g.bench_with_input(BenchmarkId::new("mean_f32_points", threads), &pts32, |b, pts| {
            b.iter(|| synthetic_depth(pts, &IDENTITY, &cam, &s))
        });
    }
    g.finish();
}

fn bench_frame_stack(c: &mut Criterion) {
    let mut g = c.benchmark_group("frame_stack");
    g.sample_size(10);
    let (w, h, frames) = (640usize, 480usize, 100usize);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let stack: Vec<Vec<u16>> =
        (0..frames)
            .map(|_| {
                (0..w * h)
                    .map(|_| {
                        if rng.random::<f64>() < 0.05 {
                            0
                        } else {
                            1000 + rng.random_range(0..3000)
                        }
                    })
                    .collect()
            })
            .collect();
    g.throughput(Throughput::Elements((w * h * frames) as u64));
    for threads in [1usize, 2] {
        g.bench_with_input(BenchmarkId::new("welford_100_vga", threads), &stack, |b, stack| {
            b.iter(|| {
                let mut s = FrameStack::new(w, h, Some(threads)).expect("valid size");
                for f in stack {
                    s.push(f, 0.001).expect("same size");
                }
                s.statistics(1)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_synthetic_depth, bench_frame_stack);
criterion_main!(benches);
