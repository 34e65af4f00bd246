//! Property runs over mutated inputs of the Kinect packet assembler and the core's entry
//! points: every call returns `Ok` or an `Error`, never panics, and what it returns holds the
//! properties below.
//!
//! The cases come from fixed seeds (`SEEDS`) through ChaCha8, so a run is reproducible and a
//! failure names its seed and case. `RANGEFUSE_FUZZ_CASES` raises the number of cases per seed
//! (default 40, seconds in all) for a longer run, e.g. `RANGEFUSE_FUZZ_CASES=5000 cargo test
//! --release -p rangefuse-core --test fuzz`.

#![allow(clippy::unwrap_used)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rangefuse_core::kinect_stream::{
    pack_bits, unpack_10bit, unpack_11bit, FrameAssembler, StreamKind, HEADER_LEN,
};
use rangefuse_core::transform::IDENTITY;
use rangefuse_core::{
    delaunay_2_5d, estimate_normals, icp, knn, pca_align, voxel_downsample, DelaunaySettings,
    IcpMethod, IcpSettings, KdTree, Point3, StopReason,
};

/// The seeds every run uses (kept: a failing case is reproduced by its seed and index).
const SEEDS: [u64; 4] = [0x5eed_0001, 0x5eed_0002, 0x0bad_cafe, 0x1234_5678];

fn cases() -> usize {
    std::env::var("RANGEFUSE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(40)
}

/// The packets of one frame, as the camera sends them (start, middles, end).
fn packets(kind: StreamKind, frame: &[u8], payload: usize, seq0: u8, ts: u32) -> Vec<Vec<u8>> {
    let chunks: Vec<&[u8]> = frame.chunks(payload).collect();
    let n = chunks.len();
    chunks
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let pos = if i == 0 {
                0x01
            } else if i == n - 1 {
                0x05
            } else {
                0x02
            };
            let mut p = vec![b'R', b'B', 0, kind.flag_base() | pos, 0, seq0.wrapping_add(i as u8)];
            p.extend_from_slice(&[0, 0]);
            p.extend_from_slice(&ts.to_le_bytes());
            p.extend_from_slice(c);
            p
        })
        .collect()
}

/// One mutation of a packet stream that touches headers and packet boundaries only (the
/// payload bytes carry no checksum: a flipped payload bit cannot be detected by anyone).
fn mutate_stream(rng: &mut ChaCha8Rng, stream: &mut Vec<Vec<u8>>) {
    if stream.is_empty() {
        return;
    }
    let i = rng.random_range(0..stream.len());
    match rng.random_range(0..8) {
        0 => {
            stream.remove(i);
        }
        1 => {
            let p = stream[i].clone();
            stream.insert(i, p);
        }
        2 => {
            let j = rng.random_range(0..stream.len());
            stream.swap(i, j);
        }
        3 if !stream[i].is_empty() => {
            let cut = rng.random_range(0..stream[i].len());
            stream[i].truncate(cut);
        }
        4 if !stream[i].is_empty() => {
            let b = rng.random_range(0..HEADER_LEN.min(stream[i].len()));
            stream[i][b] ^= 1 << rng.random_range(0..8);
        }
        3 | 4 => {}
        5 => {
            let extra = rng.random_range(1..64);
            stream[i].extend((0..extra).map(|_| rng.random::<u8>()));
        }
        6 => {
            let len = rng.random_range(0..40);
            stream.insert(i, (0..len).map(|_| rng.random::<u8>()).collect());
        }
        _ => {
            if stream[i].len() > 3 {
                stream[i][3] = rng.random();
            }
        }
    }
}

#[test]
fn assembler_returns_only_whole_original_frames_from_mutated_streams() {
    for seed in SEEDS {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for case in 0..cases() {
            let kind = if rng.random_bool(0.5) { StreamKind::Depth } else { StreamKind::Video };
            let payload = rng.random_range(4..40);
            // A frame is a start packet and an end packet at least (the camera's are 242+).
            let frame_len = rng.random_range(payload + 1..300);
            let frames: Vec<Vec<u8>> = (0..rng.random_range(1..6))
                .map(|_| (0..frame_len).map(|_| rng.random::<u8>()).collect())
                .collect();
            let mut stream = Vec::new();
            let mut seq = rng.random::<u8>();
            for f in &frames {
                let ps = packets(kind, f, payload, seq, rng.random());
                seq = seq.wrapping_add(ps.len() as u8);
                stream.extend(ps);
            }
            let mutations = rng.random_range(0..4);
            for _ in 0..mutations {
                mutate_stream(&mut rng, &mut stream);
            }
            let mut a = FrameAssembler::with_payload_len(kind, frame_len, payload).unwrap();
            let mut next = 0; // returned frames are the originals, in order
            for p in &stream {
                if let Some(f) = a.push(p) {
                    assert_eq!(f.data.len(), frame_len, "seed {seed:#x} case {case}");
                    let k = frames[next..].iter().position(|o| *o == f.data);
                    let Some(k) = k else {
                        panic!("seed {seed:#x} case {case}: a frame that was never sent");
                    };
                    next += k + 1;
                }
            }
            let s = a.stats();
            assert_eq!(s.packets, stream.len() as u64, "seed {seed:#x} case {case}");
            if mutations == 0 {
                assert_eq!(s.frames, frames.len() as u64, "seed {seed:#x} case {case}");
            }
        }
    }
}

#[test]
fn assembler_and_unpackers_take_arbitrary_bytes() {
    for seed in SEEDS {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xa5a5);
        for _ in 0..cases() {
            let frame_len = rng.random_range(1..5000);
            let mut a = FrameAssembler::new(StreamKind::Depth, frame_len).unwrap();
            let slot = rng.random_range(1..200);
            let n = rng.random_range(0..20);
            let buf: Vec<u8> = (0..rng.random_range(0..3000)).map(|_| rng.random()).collect();
            let lengths: Vec<usize> = (0..n).map(|_| rng.random_range(0..250)).collect();
            if let Ok(frames) = a.push_slots(&buf, slot, &lengths) {
                assert!(frames.iter().all(|f| f.data.len() == frame_len));
            }
            let data: Vec<u8> = (0..rng.random_range(0..100)).map(|_| rng.random()).collect();
            let px = rng.random_range(0..100);
            if let Ok(v) = unpack_11bit(&data, px) {
                assert_eq!(v.len(), px);
                assert!(v.iter().all(|&x| x < 2048));
                assert_eq!(pack_bits(&v, 11).unwrap()[..], data[..px * 11 / 8]);
            }
            if let Ok(v) = unpack_10bit(&data, px) {
                assert_eq!(v.len(), px);
                assert!(v.iter().all(|&x| x < 1024));
            }
        }
    }
}

/// A cloud of one of the shapes range data takes, and the ones it should not.
fn cloud(rng: &mut ChaCha8Rng) -> Vec<Point3> {
    let n = rng.random_range(0..200);
    let scale = [1e-9, 1e-3, 1.0, 1e3, 1e149, 1e200][rng.random_range(0..6)];
    let mut pts: Vec<Point3> = match rng.random_range(0..5) {
        0 => (0..n).map(|_| [rng.random(), rng.random(), rng.random()]).collect(),
        1 => (0..n).map(|_| [rng.random(), rng.random(), 0.0]).collect(), // a plane
        2 => (0..n).map(|i| [i as f64, 2.0 * i as f64, 0.0]).collect(),   // a line
        3 => vec![[0.5, 0.5, 0.5]; n],                                    // one point
        _ => (0..n)
            .map(|_| [rng.random_range(0..3) as f64, rng.random_range(0..3) as f64, 0.0])
            .collect(),
    };
    for p in &mut pts {
        for c in p.iter_mut() {
            *c *= scale;
        }
    }
    if !pts.is_empty() && rng.random_bool(0.1) {
        let i = rng.random_range(0..pts.len());
        pts[i][rng.random_range(0..3)] =
            [f64::NAN, f64::INFINITY, -f64::INFINITY][rng.random_range(0..3)];
    }
    pts
}

#[test]
fn core_entry_points_return_ok_or_an_error_on_odd_clouds() {
    for seed in SEEDS {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x3c3c);
        for case in 0..cases() {
            let a = cloud(&mut rng);
            let b = cloud(&mut rng);
            let ctx = format!("seed {seed:#x} case {case}");
            if let Ok(tree) = KdTree::new(&a) {
                if let Ok(r) = knn(&tree, &b, 1, Some(1)) {
                    // Finite inputs within the accepted range give finite distances.
                    assert!(r.sq_dists.iter().all(|d| d.is_finite()), "{ctx}");
                }
            }
            let _ = voxel_downsample(&a, [1e-3, 0.1, 0.0, -1.0][rng.random_range(0..4)]);
            let _ = estimate_normals(&a, rng.random_range(0..12), [0.0, 0.0, 10.0], Some(1));
            let _ = pca_align(&a, &b);
            let _ = delaunay_2_5d(&a, &DelaunaySettings::default(), Some(1));
            let method = if rng.random_bool(0.5) {
                IcpMethod::PointToPlane
            } else {
                IcpMethod::PointToPoint
            };
            let distance = [0.05, 1.0, 0.0, f64::NAN][rng.random_range(0..4)];
            let s = IcpSettings {
                num_threads: Some(1),
                max_iterations: 10,
                ..IcpSettings::new(method, distance)
            };
            if let Ok(r) = icp(&a, &b, &IDENTITY, None, &s) {
                // The result does not contradict itself: a pose the geometry fixes comes with
                // correspondences; a stop for too few of them comes without enough of them.
                if let StopReason::TooFewCorrespondences { found, needed } = r.stop_reason {
                    assert!(found < needed, "{ctx}");
                    assert!(!r.converged, "{ctx}");
                }
                assert!(r.fitness.is_nan() || (0.0..=1.0).contains(&r.fitness), "{ctx}");
            }
        }
    }
}
