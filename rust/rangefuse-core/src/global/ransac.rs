//! RANSAC over feature correspondences (Fischler and Bolles 1981), with the cheap geometric
//! checks of Open3D's `registration_ransac_based_on_feature_matching` applied before a
//! hypothesis is scored.
//!
//! Each hypothesis draws three correspondences. A rigid motion preserves distances, so the
//! three source edges must match the three target edges to within `edge_length_ratio`
//! (rejected before any solve: most random triples fail here). The Kabsch solution of the three
//! must then map each sampled source point within `max_correspondence_distance` of its target.
//! A surviving hypothesis is scored by its inliers among all correspondences. Hypotheses are
//! drawn in fixed batches with a seeded generator per hypothesis index, so the result does not
//! depend on the thread count; sampling stops when the best inlier ratio `w` makes another
//! batch pointless at `confidence` (`1 - (1 - w^3)^k >= confidence`) or at `max_iterations`.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3, SVD};
use rayon::prelude::*;

use super::matching::Correspondence;
use crate::error::{Error, Result};
use crate::points::{require_positive, Point3};

/// How RANSAC samples and checks; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacSettings {
    /// A correspondence is an inlier when the hypothesis maps its source point within this
    /// distance of its target point, data units, > 0.
    pub max_correspondence_distance: f64,
    /// Sampled edges must agree in length to this ratio, in (0, 1) (default 0.9, Open3D's
    /// tutorial value).
    pub edge_length_ratio: f64,
    /// Most hypotheses drawn (default 100,000).
    pub max_iterations: usize,
    /// Stop once this probability of having drawn an all-inlier sample is reached (default
    /// 0.999).
    pub confidence: f64,
    /// The seed of the sampling (default 0).
    pub seed: u64,
}

impl RansacSettings {
    /// The defaults for an inlier distance.
    ///
    /// ```
    /// let s = rangefuse_core::global::RansacSettings::new(0.01);
    /// assert_eq!(s.max_iterations, 100_000);
    /// ```
    pub fn new(max_correspondence_distance: f64) -> Self {
        Self {
            max_correspondence_distance,
            edge_length_ratio: 0.9,
            max_iterations: 100_000,
            confidence: 0.999,
            seed: 0,
        }
    }

    fn validate(&self) -> Result<()> {
        require_positive("max_correspondence_distance", self.max_correspondence_distance)?;
        let open_unit = |arg: &'static str, v: f64| {
            if v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(Error::InvalidParameter { arg, value: v, expected: "in (0, 1)" })
            }
        };
        open_unit("edge_length_ratio", self.edge_length_ratio)?;
        open_unit("confidence", self.confidence)?;
        if self.max_iterations == 0 {
            return Err(Error::InvalidParameter {
                arg: "max_iterations",
                value: 0.0,
                expected: ">= 1",
            });
        }
        Ok(())
    }
}

/// A scored hypothesis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hypothesis {
    /// Maps source points into the target frame.
    pub t_target_source: Isometry3<f64>,
    /// Correspondences it maps within the inlier distance.
    pub inliers: usize,
}

/// The outcome of [`ransac`].
#[derive(Debug, Clone, PartialEq)]
pub struct RansacResult {
    /// The best hypothesis, refit (Kabsch) on its inliers until they stop changing.
    pub best: Hypothesis,
    /// Up to [`MAX_CANDIDATES`] - 1 more hypotheses, best first, each differing from `best`
    /// and from each other by more than [`DISTINCT_ANGLE_RAD`] or
    /// [`DISTINCT_DISTANCE_FACTOR`] inlier distances at the source points: the motions a
    /// symmetric, repetitive or partly overlapping surface leaves open, for a finer stage to
    /// decide between.
    pub others: Vec<Hypothesis>,
    /// Hypotheses drawn.
    pub hypotheses: usize,
    /// Hypotheses that passed the edge-length and distance checks and were scored.
    pub scored: usize,
    /// Indices into the correspondences of the inliers of `best`.
    pub inliers: Vec<u32>,
}

/// Hypotheses drawn per batch, between two stop tests.
pub const RANSAC_BATCH: usize = 1024;

/// Hypotheses kept for the search of distinct ones.
const KEPT: usize = 256;

/// The most distinct hypotheses returned, the best included.
pub const MAX_CANDIDATES: usize = 5;

/// A motion at least this far in rotation from the best is a distinct hypothesis (radians).
pub const DISTINCT_ANGLE_RAD: f64 = 0.1745; // 10 degrees

/// A motion moving the source's points at least this many inlier distances from where the
/// best puts them (RMS over the sampled points) is a distinct hypothesis.
pub const DISTINCT_DISTANCE_FACTOR: f64 = 5.0;

/// RANSAC over `correspondences` between `source` and `target` points.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::global::{ransac, Correspondence, RansacSettings};
/// use rangefuse_core::transform::transform_points;
/// let src: Vec<[f64; 3]> = (0..200)
///     .map(|i| { let f = i as f64; [(f * 0.37).sin(), (f * 0.71).cos(), (f * 0.13).sin()] })
///     .collect();
/// let t = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.3, -1.2, 2.0));
/// let tgt = transform_points(&t, &src);
/// // Half the correspondences wrong.
/// let c: Vec<Correspondence> = (0..200u32)
///     .map(|i| Correspondence { source: i, target: if i % 2 == 0 { i } else { (i * 7) % 200 } })
///     .collect();
/// let r = ransac(&src, &tgt, &c, &RansacSettings::new(0.01)).unwrap();
/// assert!(r.best.inliers >= 100);
/// assert!((r.best.t_target_source.translation.vector - t.translation.vector).norm() < 1e-9);
/// ```
pub fn ransac(
    source: &[Point3],
    target: &[Point3],
    correspondences: &[Correspondence],
    settings: &RansacSettings,
) -> Result<RansacResult> {
    settings.validate()?;
    let pairs: Vec<(Vector3<f64>, Vector3<f64>)> = correspondences
        .iter()
        .map(|c| {
            let s = source.get(c.source as usize);
            let t = target.get(c.target as usize);
            match (s, t) {
                (Some(s), Some(t)) => Ok((Vector3::from(*s), Vector3::from(*t))),
                _ => Err(Error::IndexOutOfRange {
                    arg: "correspondences",
                    index: c.source.max(c.target) as usize,
                    len: source.len().min(target.len()),
                }),
            }
        })
        .collect::<Result<_>>()?;
    if pairs.len() < 3 {
        return Err(Error::TooFewPoints { arg: "correspondences", min: 3, got: pairs.len() });
    }
    let sq_gate = settings.max_correspondence_distance.powi(2);
    let mut kept: Vec<(usize, Hypothesis)> = Vec::new();
    let (mut drawn, mut scored) = (0usize, 0usize);
    while drawn < settings.max_iterations {
        let batch = RANSAC_BATCH.min(settings.max_iterations - drawn);
        let found: Vec<(usize, Hypothesis)> = (drawn..drawn + batch)
            .into_par_iter()
            .filter_map(|k| {
                let t = sample_hypothesis(&pairs, settings, k)?;
                let inliers = pairs
                    .iter()
                    .filter(|(s, q)| {
                        (t * nalgebra::Point3::from(*s)).coords.metric_distance(q).powi(2)
                            <= sq_gate
                    })
                    .count();
                Some((k, Hypothesis { t_target_source: t, inliers }))
            })
            .collect();
        drawn += batch;
        scored += found.len();
        kept.extend(found);
        // Best first, ties by draw order, so the order of the parallel results never matters.
        kept.sort_by(|a, b| b.1.inliers.cmp(&a.1.inliers).then(a.0.cmp(&b.0)));
        kept.truncate(KEPT);
        if let Some((_, best)) = kept.first() {
            if drawn >= needed_iterations(best.inliers, pairs.len(), settings.confidence) {
                break;
            }
        }
    }
    let Some(&(_, first)) = kept.first() else {
        return Ok(RansacResult {
            best: Hypothesis { t_target_source: Isometry3::identity(), inliers: 0 },
            others: Vec::new(),
            hypotheses: drawn,
            scored,
            inliers: Vec::new(),
        });
    };
    let (best, inliers) = refit(&pairs, first, sq_gate);
    let sample: Vec<Vector3<f64>> =
        pairs.iter().step_by((pairs.len() / 256).max(1)).map(|p| p.0).collect();
    let mut others: Vec<Hypothesis> = Vec::new();
    for (_, h) in &kept {
        if others.len() + 1 >= MAX_CANDIDATES {
            break;
        }
        let new = std::iter::once(&best)
            .chain(&others)
            .all(|o| distinct(&o.t_target_source, &h.t_target_source, &sample, settings));
        if new {
            others.push(*h);
        }
    }
    Ok(RansacResult { best, others, hypotheses: drawn, scored, inliers })
}

/// The hypotheses needed for an all-inlier triple with probability `confidence` at the inlier
/// ratio `inliers / n`.
fn needed_iterations(inliers: usize, n: usize, confidence: f64) -> usize {
    let w = inliers as f64 / n.max(1) as f64;
    let all_in = w.powi(3);
    if all_in <= 0.0 {
        return usize::MAX;
    }
    if all_in >= 1.0 {
        return 1;
    }
    let k = (1.0 - confidence).ln() / (1.0 - all_in).ln();
    if k.is_finite() {
        k.ceil() as usize
    } else {
        usize::MAX
    }
}

/// Hypothesis `k`: three distinct correspondences drawn by a generator seeded with `k`, the
/// edge-length check, the Kabsch fit and the distance check; `None` when a check fails.
fn sample_hypothesis(
    pairs: &[(Vector3<f64>, Vector3<f64>)],
    settings: &RansacSettings,
    k: usize,
) -> Option<Isometry3<f64>> {
    let mut rng = SplitMix64::new(settings.seed ^ (k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let n = pairs.len() as u64;
    let a = rng.below(n) as usize;
    let b = rng.below(n) as usize;
    let c = rng.below(n) as usize;
    if a == b || b == c || a == c {
        return None;
    }
    let idx = [a, b, c];
    let r = settings.edge_length_ratio;
    for (i, j) in [(0, 1), (1, 2), (0, 2)] {
        let ds = (pairs[idx[i]].0 - pairs[idx[j]].0).norm();
        let dt = (pairs[idx[i]].1 - pairs[idx[j]].1).norm();
        if ds < r * dt || dt < r * ds {
            return None;
        }
    }
    let src: Vec<Vector3<f64>> = idx.iter().map(|&i| pairs[i].0).collect();
    let tgt: Vec<Vector3<f64>> = idx.iter().map(|&i| pairs[i].1).collect();
    let t = kabsch(&src, &tgt)?;
    let gate = settings.max_correspondence_distance;
    src.iter()
        .zip(&tgt)
        .all(|(s, q)| (t * nalgebra::Point3::from(*s)).coords.metric_distance(q) <= gate)
        .then_some(t)
}

/// Kabsch on the inliers of `h`, repeated while the inlier set grows (at most 10 times).
fn refit(
    pairs: &[(Vector3<f64>, Vector3<f64>)],
    h: Hypothesis,
    sq_gate: f64,
) -> (Hypothesis, Vec<u32>) {
    let inliers_of = |t: &Isometry3<f64>| -> Vec<u32> {
        (0..pairs.len() as u32)
            .filter(|&i| {
                let (s, q) = &pairs[i as usize];
                (t * nalgebra::Point3::from(*s)).coords.metric_distance(q).powi(2) <= sq_gate
            })
            .collect()
    };
    let mut best = h;
    let mut inliers = inliers_of(&h.t_target_source);
    for _ in 0..10 {
        let src: Vec<Vector3<f64>> = inliers.iter().map(|&i| pairs[i as usize].0).collect();
        let tgt: Vec<Vector3<f64>> = inliers.iter().map(|&i| pairs[i as usize].1).collect();
        let Some(t) = kabsch(&src, &tgt) else { break };
        let next = inliers_of(&t);
        if next.len() < inliers.len() {
            break;
        }
        let grew = next.len() > inliers.len();
        best = Hypothesis { t_target_source: t, inliers: next.len() };
        inliers = next;
        if !grew {
            break;
        }
    }
    (best, inliers)
}

/// Whether `b` is a motion distinct from `a`: rotated by more than [`DISTINCT_ANGLE_RAD`]
/// from it, or moving the `sample` points by more than [`DISTINCT_DISTANCE_FACTOR`] inlier
/// distances (RMS) from where `a` puts them.
pub fn distinct(
    a: &Isometry3<f64>,
    b: &Isometry3<f64>,
    sample: &[Vector3<f64>],
    settings: &RansacSettings,
) -> bool {
    let d = a.inverse() * b;
    if d.rotation.angle() > DISTINCT_ANGLE_RAD {
        return true;
    }
    let sq: f64 = sample
        .iter()
        .map(|s| (a * nalgebra::Point3::from(*s) - b * nalgebra::Point3::from(*s)).norm_squared())
        .sum::<f64>()
        / sample.len().max(1) as f64;
    sq.sqrt() > DISTINCT_DISTANCE_FACTOR * settings.max_correspondence_distance
}

/// The least-squares rigid motion mapping `src` onto `dst` (Arun, Huang and Blostein 1987,
/// with Umeyama's 1991 reflection fix); `None` for fewer than 3 points or collinear ones.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::global::kabsch;
/// let t = Isometry3::new(Vector3::new(1.0, 0.0, -2.0), Vector3::new(0.2, 0.1, -0.4));
/// let src = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 2.0, 1.0)];
/// let dst: Vec<_> = src.iter().map(|s| (t * nalgebra::Point3::from(*s)).coords).collect();
/// let e = kabsch(&src, &dst).unwrap();
/// assert!((e.translation.vector - t.translation.vector).norm() < 1e-12);
/// ```
pub fn kabsch(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    if src.len() < 3 || src.len() != dst.len() {
        return None;
    }
    let n = src.len() as f64;
    let ms = src.iter().sum::<Vector3<f64>>() / n;
    let md = dst.iter().sum::<Vector3<f64>>() / n;
    let h: Matrix3<f64> = src.iter().zip(dst).map(|(s, d)| (s - ms) * (d - md).transpose()).sum();
    let svd = SVD::new(h, true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut sv: [f64; 3] = svd.singular_values.into();
    sv.sort_by(|a, b| b.total_cmp(a));
    if !(sv[0] > 0.0) || sv[1] <= 1e-9 * sv[0] {
        return None;
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Some(Isometry3::from_parts(Translation3::from(md - rotation * ms), rotation))
}

/// SplitMix64 (Steele, Lea and Flood, "Fast splittable pseudorandom number generators",
/// OOPSLA 2014): a tiny seeded generator, one per hypothesis.
struct SplitMix64(u64);

impl SplitMix64 {
    fn new(seed: u64) -> Self {
        Self(seed)
    }

    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (Lemire's multiply-shift; the bias is below 2^-32 for our `n`).
    fn below(&mut self, n: u64) -> u64 {
        ((self.next() as u128 * n as u128) >> 64) as u64
    }
}
