//! criterion benches of the segmentation kernels: one V-step sweep (energy, softmax and the
//! parameter statistics), the bias-step terms on the 4 x 4 block grid, the statistics of given
//! memberships and the nearest-centre labels of the start, on a seeded 640x480 RGB-D-like frame
//! with 4 classes (the size of the segmentation's speed target; planes layout).
//!
//! `cargo bench -p rangefuse-core --bench segment`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rangefuse_core::segment::{
    bias_terms, membership_stats, membership_sweep, nearest_centres, Blocks, MixtureTerms,
    StatsInputs, SweepInputs,
};

const W: usize = 640;
const H: usize = 480;
const K: usize = 4;

/// Diagonal terms of a 4-class mixture over `c` channels (the first three biased).
fn terms(c: usize, rng: &mut ChaCha8Rng) -> (MixtureTerms, Vec<bool>) {
    let biased: Vec<bool> = (0..c).map(|d| d < 3).collect();
    let mut t = MixtureTerms {
        classes: K,
        channels: c,
        diagonal: true,
        precision: vec![0.0; K * c * c],
        means: vec![],
        log_norm: vec![],
    };
    for i in 0..K {
        let mut logdet = 0.0;
        for d in 0..c {
            let var: f64 = rng.random_range(0.002..0.02);
            t.precision[i * c * c + d * c + d] = 1.0 / var;
            t.means.push(rng.random_range(0.1..0.9));
            logdet += (2.0 * std::f64::consts::PI * var).ln();
        }
        t.log_norm.push(0.5 * logdet + (K as f64).ln());
    }
    (t, biased)
}

fn bench_segment(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let n = W * H;
    let mut g = c.benchmark_group("segment_640x480_k4");
    g.sample_size(20);
    g.throughput(Throughput::Elements(n as u64));
    for channels in [1usize, 3, 4] {
        let (t, biased) = terms(channels, &mut rng);
        let f: Vec<f32> = (0..n * channels).map(|_| rng.random::<f32>()).collect();
        let gb: Vec<f32> = (0..n).map(|_| rng.random_range(0.8f32..1.2)).collect();
        let gb2: Vec<f32> = gb.iter().map(|x| x * x).collect();
        let mask = vec![1u8; n];
        let v: Vec<f32> = vec![1.0 / K as f32; n * K];
        let cpl: Vec<f32> = (0..n * K).map(|_| rng.random::<f32>()).collect();
        let scale: Vec<f32> = (0..n).map(|_| rng.random::<f32>()).collect();
        let input = SweepInputs {
            features: &f,
            gb: &gb,
            gb2: &gb2,
            mask: &mask,
            memberships: &v,
            coupling: &cpl,
            coupling_scale: Some(&scale),
        };
        for threads in [1usize, 2] {
            g.bench_function(format!("sweep_c{channels}_t{threads}"), |b| {
                b.iter(|| membership_sweep(&input, &t, &biased, 0.3, Some(threads)))
            });
        }
        let blocks = Blocks { width: W, height: H, factor: 4 };
        g.bench_function(format!("bias_terms_c{channels}_t1"), |b| {
            b.iter(|| bias_terms(&f, &v, &mask, &t, &biased, blocks, Some(1)))
        });
        let given = StatsInputs { features: &f, gb: &gb, gb2: &gb2, mask: &mask, memberships: &v };
        g.bench_function(format!("stats_c{channels}_t1"), |b| {
            b.iter(|| membership_stats(&given, K, &biased, true, Some(1)))
        });
        let centres: Vec<f64> = (0..K * channels).map(|_| rng.random::<f64>()).collect();
        g.bench_function(format!("nearest_c{channels}_t1"), |b| {
            b.iter(|| nearest_centres(&f, &mask, &centres, Some(1)))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_segment);
criterion_main!(benches);
