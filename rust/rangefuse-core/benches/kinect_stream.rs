//! criterion benches of Kinect v1 stream assembly: packets -> frames (and 11-bit unpacking),
//! frames per second of each 30 fps stream, on seeded frames cut into packets here.
//!
//! `cargo bench -p rangefuse-core --bench kinect_stream`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rangefuse_core::kinect_stream::{unpack_11bit, FrameAssembler, StreamKind};

const DEPTH_BYTES: usize = 640 * 480 * 11 / 8;
const BAYER_BYTES: usize = 640 * 480;

/// The packets of one frame: 12-byte header (flag base | position, seq, timestamp) + payload.
fn packets(kind: StreamKind, len: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let frame: Vec<u8> = (0..len).map(|_| rng.random::<u8>()).collect();
    let chunks: Vec<&[u8]> = frame.chunks(kind.payload_len()).collect();
    let n = chunks.len();
    chunks
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let pos = if i == 0 {
                1
            } else if i == n - 1 {
                5
            } else {
                2
            };
            let mut p = vec![b'R', b'B', 0, kind.flag_base() | pos, 0, i as u8, 0, 0, 1, 0, 0, 0];
            p.extend_from_slice(c);
            p
        })
        .collect()
}

/// Pushes one frame's packets with sequence numbers continuing from `seq`.
fn push_frame(a: &mut FrameAssembler, pk: &mut [Vec<u8>], seq: &mut u8) -> usize {
    let mut got = 0;
    for p in pk.iter_mut() {
        p[5] = *seq;
        *seq = seq.wrapping_add(1);
        if let Some(f) = a.push(p) {
            got += f.data.len();
        }
    }
    got
}

fn bench_streams(c: &mut Criterion) {
    let mut g = c.benchmark_group("kinect_stream");
    g.throughput(Throughput::Elements(1)); // one frame per iteration
    let mut depth = packets(StreamKind::Depth, DEPTH_BYTES, 1);
    let mut video = packets(StreamKind::Video, BAYER_BYTES, 2);
    assert_eq!((depth.len(), video.len()), (242, 162));

    let mut a = FrameAssembler::new(StreamKind::Depth, DEPTH_BYTES).expect("valid size");
    let mut seq = 0u8;
    g.bench_function("depth_assemble_242_packets", |b| {
        b.iter(|| push_frame(&mut a, &mut depth, &mut seq))
    });
    let frame: Vec<u8> = depth.iter().flat_map(|p| p[12..].to_vec()).collect();
    g.bench_function("depth_unpack_11bit_640x480", |b| b.iter(|| unpack_11bit(&frame, 640 * 480)));
    let mut a2 = FrameAssembler::new(StreamKind::Depth, DEPTH_BYTES).expect("valid size");
    let mut seq2 = 0u8;
    g.bench_function("depth_assemble_and_unpack", |b| {
        b.iter(|| {
            push_frame(&mut a2, &mut depth, &mut seq2);
            unpack_11bit(&frame, 640 * 480)
        })
    });
    let mut av = FrameAssembler::new(StreamKind::Video, BAYER_BYTES).expect("valid size");
    let mut seqv = 0u8;
    g.bench_function("video_assemble_162_packets", |b| {
        b.iter(|| push_frame(&mut av, &mut video, &mut seqv))
    });
    g.finish();
}

criterion_group!(benches, bench_streams);
criterion_main!(benches);
