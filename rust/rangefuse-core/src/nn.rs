//! Nearest-neighbour search over a point set: 1-NN, k-NN and radius queries, batched in
//! parallel.
//!
//! The index is kiddo's immutable k-d tree (kiddo 6: `ImmutableKdTree`, Eytzinger-ordered
//! stems, 32-point leaves): it is built once and queried many times, which is what ICP and
//! normal estimation do, and it accepts many points that share a coordinate (quantised range
//! data does). parry has no point k-NN, so it is kept for point-to-mesh distance
//! (`mesh_distance`).
//!
//! Batched k-NN runs over fixed chunks of [`KNN_CHUNK`] queries; inside a chunk each query
//! after the first is bounded by the previous one's answer ([`KnnCursor`]), which prunes the
//! search of spatially ordered queries (the normals of a Morton-sorted cloud). The chunks do
//! not depend on the thread count, so neither do the results.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::points::{sq_dist, validate_points, Point3};
use crate::pool::run_in_pool;

type Tree = ImmutableKdTree<f64, 3>;
type Sq = SquaredEuclidean<f64>;

/// Queries per chunk of a batched k-NN: the unit of parallel work and of the warm start.
pub const KNN_CHUNK: usize = 256;

/// One neighbour: its index in the indexed point set and its squared distance to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbor {
    /// Index of the neighbour in the indexed point set.
    pub index: usize,
    /// Squared Euclidean distance to the query, in squared data units.
    pub sq_dist: f64,
}

/// What a nearest-neighbour index can answer, so that structures can be swapped and benchmarked.
pub trait NearestNeighbors: Sync {
    /// The number of indexed points.
    fn len(&self) -> usize;
    /// Whether the index holds no point.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The nearest indexed point to `query`.
    fn nearest_one(&self, query: &Point3) -> Neighbor;
    /// The `k` nearest indexed points, closest first, written into `out` (cleared first).
    fn nearest_k(&self, query: &Point3, k: usize, out: &mut Vec<Neighbor>);
    /// The `k` nearest indexed points among those within `sq_radius` (squared, inclusive) of
    /// `query`, closest first, written into `out` (cleared first).
    fn nearest_k_within(&self, query: &Point3, k: usize, sq_radius: f64, out: &mut Vec<Neighbor>) {
        self.nearest_k(query, k, out);
        out.retain(|n| n.sq_dist <= sq_radius);
    }
    /// Every indexed point within `radius` of `query` (inclusive), closest first.
    fn within_radius(&self, query: &Point3, radius: f64, out: &mut Vec<Neighbor>);
}

/// A k-d tree over a point set, which keeps a copy of the points.
///
/// ```
/// use rangefuse_core::nn::{KdTree, NearestNeighbors};
/// let tree = KdTree::new(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]).unwrap();
/// let n = tree.nearest_one(&[0.9, 0.0, 0.0]);
/// assert_eq!(n.index, 1);
/// assert!((n.sq_dist - 0.01).abs() < 1e-12);
/// ```
pub struct KdTree {
    tree: Tree,
    points: Vec<Point3>,
}

impl KdTree {
    /// Builds the tree; the points must be finite and at least one.
    pub fn new(points: &[Point3]) -> Result<Self> {
        Self::new_named("points", points)
    }

    /// Builds the tree, naming the argument `arg` in errors.
    pub fn new_named(arg: &'static str, points: &[Point3]) -> Result<Self> {
        validate_points(arg, points, 1)?;
        if points.len() > u32::MAX as usize {
            return Err(Error::InvalidParameter {
                arg,
                value: points.len() as f64,
                expected: "at most 2^32 - 1 points",
            });
        }
        let tree = Tree::new_from_slice(points).map_err(|_| Error::InvalidParameter {
            arg,
            value: points.len() as f64,
            expected: "a point set kiddo's k-d tree can index",
        })?;
        Ok(Self { tree, points: points.to_vec() })
    }

    /// The indexed points, in the order given.
    pub fn points(&self) -> &[Point3] {
        &self.points
    }
}

impl NearestNeighbors for KdTree {
    fn len(&self) -> usize {
        self.points.len()
    }

    fn nearest_one(&self, query: &Point3) -> Neighbor {
        let n = self.tree.query(query).nearest_one::<Sq>().execute();
        Neighbor { index: n.item as usize, sq_dist: n.distance }
    }

    fn nearest_k(&self, query: &Point3, k: usize, out: &mut Vec<Neighbor>) {
        out.clear();
        if let Some(k) = NonZero::new(k.min(self.points.len())) {
            fill_sorted(out, self.tree.query(query).nearest_n::<Sq>(k).execute());
        }
    }

    fn nearest_k_within(&self, query: &Point3, k: usize, sq_radius: f64, out: &mut Vec<Neighbor>) {
        out.clear();
        if let Some(k) = NonZero::new(k.min(self.points.len())) {
            fill_sorted(out, self.tree.query(query).nearest_n::<Sq>(k).within(sq_radius).execute());
        }
    }

    fn within_radius(&self, query: &Point3, radius: f64, out: &mut Vec<Neighbor>) {
        out.clear();
        fill_sorted(out, self.tree.query(query).within::<Sq>(radius * radius).unsorted().execute());
    }
}

/// Appends kiddo's results to `out` as [`Neighbor`]s, closest first (ties by index).
fn fill_sorted(out: &mut Vec<Neighbor>, found: Vec<kiddo::QueryResultItem<(), u32, f64>>) {
    out.extend(found.into_iter().map(|n| Neighbor { index: n.item as usize, sq_dist: n.distance }));
    sort_neighbors(out);
}

/// Successive k-NN queries, each bounded by the answer to the one before.
///
/// The `k` neighbours of the previous query `p` lie within `d_k(p) + |q - p|` of the next query
/// `q` (triangle inequality), so the `k` nearest of `q` do too: bounding the search by that
/// radius prunes it without changing the answer. The bound is used when `q` is within `d_k(p)`
/// of `p` (spatially ordered queries); otherwise the search is unbounded.
///
/// ```
/// use rangefuse_core::nn::{KdTree, KnnCursor, NearestNeighbors};
/// let pts: Vec<[f64; 3]> = (0..100).map(|i| [i as f64, 0.0, 0.0]).collect();
/// let tree = KdTree::new(&pts).unwrap();
/// let (mut cursor, mut a, mut b) = (KnnCursor::default(), Vec::new(), Vec::new());
/// for q in &pts {
///     cursor.nearest_k(&tree, q, 5, &mut a);
///     tree.nearest_k(q, 5, &mut b);
///     assert_eq!(a, b);
/// }
/// ```
#[derive(Debug, Clone, Default)]
pub struct KnnCursor {
    prev: Option<(Point3, f64)>,
}

impl KnnCursor {
    /// The `k` nearest indexed points of `query`, closest first, into `out` (cleared first).
    pub fn nearest_k(
        &mut self,
        index: &impl NearestNeighbors,
        query: &Point3,
        k: usize,
        out: &mut Vec<Neighbor>,
    ) {
        let k = k.min(index.len());
        let bound = self.prev.and_then(|(p, dk)| {
            let (step, rk) = (sq_dist(&p, query).sqrt(), dk.sqrt());
            // A relative margin so that rounding never drops a neighbour at the bound.
            (step <= rk).then(|| ((rk + step) * (1.0 + 1e-9)).powi(2))
        });
        match bound {
            Some(r2) => index.nearest_k_within(query, k, r2, out),
            None => index.nearest_k(query, k, out),
        }
        if out.len() < k {
            // Cannot happen for an exact index; fall back rather than return too few.
            index.nearest_k(query, k, out);
        }
        self.prev = out.last().filter(|_| out.len() == k).map(|n| (*query, n.sq_dist));
    }
}

/// `f(query, its k nearest neighbours)` for every query, in order, in the current rayon pool:
/// fixed chunks of [`KNN_CHUNK`] queries, each walked with a [`KnnCursor`].
///
/// ```
/// use rangefuse_core::nn::{map_knn, KdTree};
/// let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]];
/// let tree = KdTree::new(&pts).unwrap();
/// let far = map_knn(&tree, &pts, 2, |_, n| n[1].sq_dist);
/// assert_eq!(far, vec![1.0, 1.0, 4.0]);
/// ```
pub fn map_knn<T, F>(index: &impl NearestNeighbors, queries: &[Point3], k: usize, f: F) -> Vec<T>
where
    T: Send,
    F: Fn(&Point3, &[Neighbor]) -> T + Sync,
{
    queries
        .par_chunks(KNN_CHUNK)
        .flat_map_iter(|chunk| {
            let (mut cursor, mut buf) = (KnnCursor::default(), Vec::with_capacity(k));
            chunk
                .iter()
                .map(|q| {
                    cursor.nearest_k(index, q, k, &mut buf);
                    f(q, &buf)
                })
                .collect::<Vec<T>>()
        })
        .collect()
}

/// Orders neighbours by distance, ties by index, so that results are reproducible.
fn sort_neighbors(out: &mut [Neighbor]) {
    out.sort_unstable_by(|a, b| a.sq_dist.total_cmp(&b.sq_dist).then(a.index.cmp(&b.index)));
}

/// The `k` nearest neighbours of each query, as flat row-major `(n_queries, k)` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct KnnResult {
    /// Neighbours per query.
    pub k: usize,
    /// Indices into the indexed set, `n_queries * k`, closest first per query.
    pub indices: Vec<u32>,
    /// Squared distances matching `indices`.
    pub sq_dists: Vec<f64>,
}

/// Finds the `k` nearest indexed points of every query point, in parallel.
///
/// `k` must be between 1 and the number of indexed points.
///
/// ```
/// use rangefuse_core::nn::{knn, KdTree};
/// let tree = KdTree::new(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]]).unwrap();
/// let r = knn(&tree, &[[0.9, 0.0, 0.0]], 2, None).unwrap();
/// assert_eq!(r.indices, vec![1, 0]);
/// ```
pub fn knn(
    index: &impl NearestNeighbors,
    queries: &[Point3],
    k: usize,
    num_threads: Option<usize>,
) -> Result<KnnResult> {
    validate_points("queries", queries, 0)?;
    if k == 0 || k > index.len() {
        return Err(Error::InvalidParameter {
            arg: "k",
            value: k as f64,
            expected: "between 1 and the number of indexed points",
        });
    }
    let mut indices = vec![0u32; queries.len() * k];
    let mut sq_dists = vec![0.0f64; queries.len() * k];
    run_in_pool(num_threads, || {
        if k == 1 {
            indices.par_iter_mut().zip(sq_dists.par_iter_mut()).zip(queries.par_iter()).for_each(
                |((i, d), q)| {
                    let n = index.nearest_one(q);
                    *i = n.index as u32;
                    *d = n.sq_dist;
                },
            );
        } else {
            indices
                .par_chunks_mut(KNN_CHUNK * k)
                .zip(sq_dists.par_chunks_mut(KNN_CHUNK * k))
                .zip(queries.par_chunks(KNN_CHUNK))
                .for_each(|((ic, dc), qs)| {
                    let (mut cursor, mut buf) = (KnnCursor::default(), Vec::with_capacity(k));
                    for (qi, q) in qs.iter().enumerate() {
                        cursor.nearest_k(index, q, k, &mut buf);
                        for (slot, n) in buf.iter().enumerate() {
                            ic[qi * k + slot] = n.index as u32;
                            dc[qi * k + slot] = n.sq_dist;
                        }
                    }
                });
        }
    })?;
    Ok(KnnResult { k, indices, sq_dists })
}

/// The neighbours of each query within a radius, in compressed rows: the neighbours of query
/// `i` are `indices[offsets[i]..offsets[i + 1]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RadiusResult {
    /// `n_queries + 1` offsets into `indices` and `sq_dists`.
    pub offsets: Vec<usize>,
    /// Indices into the indexed set, closest first per query.
    pub indices: Vec<u32>,
    /// Squared distances matching `indices`.
    pub sq_dists: Vec<f64>,
}

/// Finds every indexed point within `radius` of each query, in parallel, keeping at most
/// `max_neighbors` (the closest) per query when given.
///
/// ```
/// use rangefuse_core::nn::{radius_search, KdTree};
/// let tree = KdTree::new(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]]).unwrap();
/// let r = radius_search(&tree, &[[0.0, 0.0, 0.0]], 1.5, None, None).unwrap();
/// assert_eq!(r.offsets, vec![0, 2]);
/// assert_eq!(r.indices, vec![0, 1]);
/// ```
pub fn radius_search(
    index: &impl NearestNeighbors,
    queries: &[Point3],
    radius: f64,
    max_neighbors: Option<usize>,
    num_threads: Option<usize>,
) -> Result<RadiusResult> {
    validate_points("queries", queries, 0)?;
    if !(radius.is_finite() && radius >= 0.0) {
        return Err(Error::InvalidParameter {
            arg: "radius",
            value: radius,
            expected: "finite and >= 0",
        });
    }
    if max_neighbors == Some(0) {
        return Err(Error::InvalidParameter {
            arg: "max_neighbors",
            value: 0.0,
            expected: "None or >= 1",
        });
    }
    let per_query: Vec<Vec<Neighbor>> = run_in_pool(num_threads, || {
        queries
            .par_iter()
            .map(|q| {
                let mut out = Vec::new();
                index.within_radius(q, radius, &mut out);
                if let Some(m) = max_neighbors {
                    out.truncate(m);
                }
                out
            })
            .collect()
    })?;
    let total: usize = per_query.iter().map(Vec::len).sum();
    let mut offsets = Vec::with_capacity(queries.len() + 1);
    let mut indices = Vec::with_capacity(total);
    let mut sq_dists = Vec::with_capacity(total);
    offsets.push(0);
    for list in per_query {
        for n in list {
            indices.push(n.index as u32);
            sq_dists.push(n.sq_dist);
        }
        offsets.push(indices.len());
    }
    Ok(RadiusResult { offsets, indices, sq_dists })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::points::sq_dist;

    fn grid(n: usize) -> Vec<Point3> {
        let mut pts = Vec::new();
        for i in 0..n {
            for j in 0..n {
                pts.push([i as f64 * 0.1, j as f64 * 0.1, ((i * 7 + j * 3) % 5) as f64 * 0.01]);
            }
        }
        pts
    }

    #[test]
    fn knn_matches_brute_force() {
        let pts = grid(30);
        let tree = KdTree::new(&pts).unwrap();
        let queries: Vec<Point3> =
            (0..50).map(|i| [i as f64 * 0.05, 1.3 - i as f64 * 0.02, 0.02]).collect();
        let r = knn(&tree, &queries, 5, Some(2)).unwrap();
        for (qi, q) in queries.iter().enumerate() {
            let mut all: Vec<f64> = pts.iter().map(|p| sq_dist(p, q)).collect();
            all.sort_by(f64::total_cmp);
            for s in 0..5 {
                assert!((r.sq_dists[qi * 5 + s] - all[s]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let pts = grid(40);
        let tree = KdTree::new(&pts).unwrap();
        let a = knn(&tree, &pts, 8, Some(1)).unwrap();
        let b = knn(&tree, &pts, 8, Some(2)).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn many_duplicate_points_are_fine() {
        // Quantised range data: thousands of points on one coordinate.
        let mut pts = vec![[1.0, 1.0, 1.0]; 5000];
        pts.push([2.0, 2.0, 2.0]);
        let tree = KdTree::new(&pts).unwrap();
        assert_eq!(tree.nearest_one(&[2.1, 2.0, 2.0]).index, 5000);
        let r = radius_search(&tree, &[[1.0, 1.0, 1.0]], 0.1, None, None).unwrap();
        assert_eq!(r.indices.len(), 5000);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(matches!(KdTree::new(&[]), Err(Error::TooFewPoints { .. })));
        assert!(matches!(
            KdTree::new(&[[0.0, f64::INFINITY, 0.0]]),
            Err(Error::NonFinite { index: 0, .. })
        ));
        let tree = KdTree::new(&grid(3)).unwrap();
        assert!(knn(&tree, &[[0.0; 3]], 0, None).is_err());
        assert!(knn(&tree, &[[0.0; 3]], 10, None).is_err());
        assert!(radius_search(&tree, &[[0.0; 3]], -1.0, None, None).is_err());
        assert!(knn(&tree, &[[f64::NAN; 3]], 1, None).is_err());
    }
}
