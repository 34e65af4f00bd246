//! criterion benches of the fusion's window refinement kernels, at the fusion's speed case: a
//! laser grid of 2100 profiles x 720 angles (about 1.5M points, the size of a 0.55 mm stage
//! step over the simulated scene) seen by a VGA Kinect from 1 m: the grid's mesh
//! (`grid_mesh`), its depth image at the pixel centres (`mesh_depth`, 1 and 2 threads) and one
//! step's normal equations (`window_normal_equations`), on seeded data built here.
//!
//! `cargo bench -p rangefuse-core --bench window`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rangefuse_core::depth::Intrinsics;
use rangefuse_core::raster::mesh_depth;
use rangefuse_core::render::DeviceCamera;
use rangefuse_core::transform::IDENTITY;
use rangefuse_core::window::{grid_mesh, window_normal_equations};
use rangefuse_core::Point3;

const K: Intrinsics = Intrinsics { fx: 594.25, fy: 592.48, cx: 339.79, cy: 242.50 };
const ROWS: usize = 2100;
const COLS: usize = 720;

/// A 1.2 m x 0.9 m ground 1 m from the camera with 2 mm noise and ten 5-10 cm boxes, sampled
/// on a `ROWS x COLS` grid (0.55 mm x 1.7 mm), in the camera frame; 1% of the cells empty.
fn scan(seed: u64) -> (Vec<Point3>, Vec<i64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let boxes: Vec<[f64; 5]> = (0..10)
        .map(|_| {
            let (x, y) = (-0.5 + rng.random::<f64>(), -0.35 + 0.7 * rng.random::<f64>());
            [
                x,
                y,
                x + 0.05 + 0.1 * rng.random::<f64>(),
                y + 0.05 + 0.1 * rng.random::<f64>(),
                0.05 + 0.05 * rng.random::<f64>(),
            ]
        })
        .collect();
    let (mut pts, mut grid) = (Vec::new(), vec![-1i64; ROWS * COLS]);
    for r in 0..ROWS {
        for c in 0..COLS {
            if rng.random::<f64>() < 0.01 {
                continue;
            }
            let y = -0.45 + 0.9 * r as f64 / ROWS as f64;
            let x = -0.6 + 1.2 * c as f64 / COLS as f64;
            let h = boxes
                .iter()
                .filter(|b| x >= b[0] && x < b[2] && y >= b[1] && y < b[3])
                .map(|b| b[4])
                .fold(0.0, f64::max);
            grid[r * COLS + c] = pts.len() as i64;
            pts.push([x, y, 1.0 - h + 0.002 * (rng.random::<f64>() - 0.5)]);
        }
    }
    (pts, grid)
}

fn bench_window(c: &mut Criterion) {
    let (pts, grid) = scan(1);
    let cam = DeviceCamera::pinhole(K, 640, 480);
    let mut g = c.benchmark_group("window");
    g.sample_size(20);
    g.throughput(Throughput::Elements(pts.len() as u64));
    g.bench_function("grid_mesh", |b| b.iter(|| grid_mesh(&pts, &grid, ROWS, COLS, 0.02).unwrap()));
    let tri = grid_mesh(&pts, &grid, ROWS, COLS, 0.02).unwrap();
    for threads in [1usize, 2] {
        g.bench_with_input(BenchmarkId::new("mesh_depth", threads), &threads, |b, &t| {
            b.iter(|| mesh_depth(&pts, &tri, &IDENTITY, &cam, 1e-6, Some(t)).unwrap())
        });
    }
    let model = mesh_depth(&pts, &tri, &IDENTITY, &cam, 1e-6, None).unwrap();
    let depth: Vec<f64> = model.iter().map(|z| z + 0.001).collect();
    g.bench_function("window_normal_equations", |b| {
        b.iter(|| window_normal_equations(&model, &depth, 640, 480, &K, 0.01, None).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_window);
criterion_main!(benches);
