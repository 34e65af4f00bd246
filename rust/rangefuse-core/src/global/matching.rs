//! Feature matching: each source descriptor's nearest target descriptor, kept when the match
//! is mutual and passes the ratio test.
//!
//! The nearest neighbours in descriptor space come from a k-d tree over the 33-dimensional
//! descriptors (kiddo's immutable tree, as for points). A mutual match (each descriptor is the
//! other's nearest) removes most of the many-to-one matches of repetitive surfaces; the ratio
//! test (Lowe, "Distinctive image features from scale-invariant keypoints", IJCV 2004,
//! Sec. 7.1) keeps a match whose nearest distance is below `ratio` times the second nearest,
//! so that descriptors with two near-equal candidates do not vote.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::fpfh::{Fpfh, FPFH_DIM};

type FeatureTree = ImmutableKdTree<f32, FPFH_DIM>;

/// A match between source descriptor `source` and target descriptor `target`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Correspondence {
    /// Index into the source points.
    pub source: u32,
    /// Index into the target points.
    pub target: u32,
}

/// How matches are filtered; see [`match_features`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchSettings {
    /// Keep only matches that are each other's nearest (default true).
    pub mutual: bool,
    /// Keep a match when its nearest distance is below `ratio` times the second nearest; 1 or
    /// more turns the test off (default 0.95: FPFH descriptors of neighbouring points are
    /// close, so a strict ratio rejects most correct matches).
    pub ratio: f64,
}

impl Default for MatchSettings {
    fn default() -> Self {
        Self { mutual: true, ratio: DEFAULT_RATIO }
    }
}

/// The default ratio of [`MatchSettings`].
pub const DEFAULT_RATIO: f64 = 0.95;

/// The filtered matches of every source descriptor, in source order. Descriptors that are all
/// zero (no neighbour with a normal) are never matched.
///
/// ```
/// use rangefuse_core::global::{match_features, MatchSettings};
/// let mut a = [[0.0f32; 33]; 3];
/// let mut b = [[0.0f32; 33]; 3];
/// for i in 0..3 {
///     a[i][i] = 10.0;
///     b[2 - i][i] = 10.5;
/// }
/// let m = match_features(&a, &b, &MatchSettings::default()).unwrap();
/// assert_eq!(m.iter().map(|c| (c.source, c.target)).collect::<Vec<_>>(), [(0, 2), (1, 1), (2, 0)]);
/// ```
pub fn match_features(
    source: &[Fpfh],
    target: &[Fpfh],
    settings: &MatchSettings,
) -> Result<Vec<Correspondence>> {
    if !(settings.ratio.is_finite() && settings.ratio > 0.0) {
        return Err(Error::InvalidParameter {
            arg: "ratio",
            value: settings.ratio,
            expected: "finite and > 0",
        });
    }
    let (src_idx, src) = nonzero(source);
    let (tgt_idx, tgt) = nonzero(target);
    if src.len() < 2 || tgt.len() < 2 {
        return Ok(Vec::new());
    }
    let tree_t = build(&tgt, "target")?;
    let forward = nearest_two(&tree_t, &src);
    let backward = if settings.mutual {
        let tree_s = build(&src, "source")?;
        Some(nearest_two(&tree_s, &tgt))
    } else {
        None
    };
    let ratio_sq = (settings.ratio * settings.ratio) as f32;
    Ok(forward
        .iter()
        .enumerate()
        .filter(|(i, &(j, d1, d2))| {
            let mutual = backward.as_ref().is_none_or(|b| b[j as usize].0 as usize == *i);
            let distinct = settings.ratio >= 1.0 || d1 < ratio_sq * d2;
            mutual && distinct
        })
        .map(|(i, &(j, _, _))| Correspondence { source: src_idx[i], target: tgt_idx[j as usize] })
        .collect())
}

/// The descriptors that are not all zero, with their original indices.
fn nonzero(features: &[Fpfh]) -> (Vec<u32>, Vec<Fpfh>) {
    features
        .iter()
        .enumerate()
        .filter(|(_, f)| f.iter().any(|&v| v != 0.0))
        .map(|(i, f)| (i as u32, *f))
        .unzip()
}

fn build(features: &[Fpfh], arg: &'static str) -> Result<FeatureTree> {
    FeatureTree::new_from_slice(features).map_err(|_| Error::InvalidParameter {
        arg,
        value: features.len() as f64,
        expected: "descriptors kiddo's k-d tree can index",
    })
}

/// `(nearest index, squared distance, second squared distance)` of each query.
fn nearest_two(tree: &FeatureTree, queries: &[Fpfh]) -> Vec<(u32, f32, f32)> {
    let two = NonZero::new(2).unwrap_or(NonZero::<usize>::MIN);
    queries
        .par_iter()
        .map(|q| {
            let mut found = tree.query(q).nearest_n::<SquaredEuclidean<f32>>(two).execute();
            found.sort_by(|a, b| a.distance.total_cmp(&b.distance).then(a.item.cmp(&b.item)));
            let first = found.first().map_or((0, f32::INFINITY), |n| (n.item, n.distance));
            let second = found.get(1).map_or(f32::INFINITY, |n| n.distance);
            (first.0, first.1, second)
        })
        .collect()
}
