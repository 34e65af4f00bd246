//! Point-to-triangle-mesh distance: unsigned and signed distances, closest points, the
//! closest triangle, and (for terrain) the vertical offset to the surface, for many points in
//! parallel.
//!
//! Culling uses parry's bounding-volume hierarchy (`parry3d::partitioning::Bvh`, the tree behind
//! its `TriMesh`), and the geometry is computed in `f64`. parry3d is the `f32` build of parry,
//! so its own `TriMesh` projection would round vertices to `f32` (0.5 m steps at georeferenced
//! coordinates of 5e6 m). Here the tree holds `f32` boxes of the triangles around the mesh's
//! centre, rounded outwards so that they contain the `f64` triangles, and every distance is
//! computed in `f64` from the original vertices: the result is the exact `f64` closest
//! triangle, not an `f32` approximation.

use std::cell::Cell;

use nalgebra::Point3 as NaPoint3;
use parry3d::bounding_volume::Aabb;
use parry3d::partitioning::{Bvh, BvhBuildStrategy, BvhNode};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::mesh::validate_mesh;
use crate::normals::morton_order;
use crate::points::{validate_points, Point3};
use crate::pool::run_in_pool;

/// The relative slack added to boxes and bounds to cover the rounding of `p - centre` in f64.
const SHIFT_SLACK: f64 = 1.0 / (1u64 << 50) as f64;

/// Which feature of a triangle a closest point lies on; edge `k` joins vertices `k`, `k + 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Feature {
    Vertex(u8),
    Edge(u8),
    Face,
}

/// The closest point of one triangle to a query.
#[derive(Debug, Clone, Copy)]
struct Hit {
    sq_dist: f64,
    degenerate: bool,
    triangle: u32,
    point: Point3,
    feature: Feature,
}

impl Hit {
    /// Orders hits by distance, then non-degenerate first, then triangle index, so that the
    /// closest triangle is unique and independent of the traversal order.
    fn better_than(&self, other: &Hit) -> bool {
        (self.sq_dist, self.degenerate, self.triangle)
            < (other.sq_dist, other.degenerate, other.triangle)
    }
}

/// The result of [`MeshIndex::distances`], one entry per query point.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshDistances {
    /// The Euclidean distance to the closest point of the mesh, in data units.
    pub distances: Vec<f64>,
    /// `distances` signed by the side of the surface: positive on the side the triangles'
    /// normals point to (counter-clockwise triangles seen from +z: above a terrain mesh). The
    /// side is that of the angle-weighted pseudo-normal of the closest feature (face, edge or
    /// vertex; Baerentzen and Aanaes, "Signed distance computation using the angle weighted
    /// pseudonormal", IEEE TVCG 11(3), 2005), which is correct at edges and vertices too,
    /// where the face normal alone can give the wrong sign. 0 on the surface.
    pub signed_distances: Vec<f64>,
    /// The closest point of the mesh to each query, in data units.
    pub closest_points: Vec<Point3>,
    /// The index of the triangle holding the closest point (the lowest index on ties).
    pub triangle_indices: Vec<u32>,
    /// When asked for: `z - z_mesh(x, y)`, the vertical offset of each query to the surface
    /// directly above or below it (the triangle whose x-y footprint contains the query's x-y;
    /// of several, the one with the smallest offset), NaN outside the mesh's footprint. This is
    /// the elevation difference of terrain evaluations.
    pub vertical_offsets: Option<Vec<f64>>,
}

/// A triangle mesh prepared for distance queries: a bounding-volume hierarchy over its
/// triangles and the pseudo-normals of its faces, edges and vertices.
///
/// ```
/// use rangefuse_core::mesh_distance::MeshIndex;
/// // The unit square at z = 0, two counter-clockwise triangles.
/// let v = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
/// let index = MeshIndex::new(v, vec![[0, 1, 2], [0, 2, 3]]).unwrap();
/// let r = index.distances(&[[0.25, 0.5, 2.0], [2.0, 0.5, -1.0]], true, None).unwrap();
/// assert!((r.distances[0] - 2.0).abs() < 1e-12);
/// assert!((r.signed_distances[1] + 2f64.sqrt()).abs() < 1e-12);
/// assert_eq!(r.closest_points[1], [1.0, 0.5, 0.0]);
/// let vert = r.vertical_offsets.unwrap();
/// assert!((vert[0] - 2.0).abs() < 1e-12 && vert[1].is_nan());
/// ```
pub struct MeshIndex {
    vertices: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    bvh: Bvh,
    /// The centre of the vertices' bounding box: the origin of the `f32` boxes.
    centre: Point3,
    /// Unit face normals, zero for degenerate triangles.
    face_normals: Vec<[f64; 3]>,
    /// Per triangle, the index of each of its edges into `edge_normals`.
    edge_of_triangle: Vec<[u32; 3]>,
    /// Sum of the unit normals of the faces sharing each edge.
    edge_normals: Vec<[f64; 3]>,
    /// Sum of the unit normals of the faces around each vertex, weighted by their angles.
    vertex_normals: Vec<[f64; 3]>,
}

impl MeshIndex {
    /// Validates the mesh (finite vertices, at least one triangle, indices in range) and builds
    /// the index. Degenerate triangles are allowed: they act as segments or points.
    pub fn new(vertices: Vec<Point3>, triangles: Vec<[u32; 3]>) -> Result<Self> {
        validate_mesh(&vertices, &triangles)?;
        if triangles.is_empty() {
            return Err(Error::ShapeMismatch {
                arg: "triangles",
                expected: "(M, 3) with M >= 1".into(),
                got: "(0, 3)".into(),
            });
        }
        if triangles.len() > u32::MAX as usize {
            return Err(Error::InvalidParameter {
                arg: "triangles",
                value: triangles.len() as f64,
                expected: "at most 2^32 - 1 triangles",
            });
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for v in &vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        let centre: Point3 = std::array::from_fn(|k| 0.5 * lo[k] + 0.5 * hi[k]);
        if (0..3).any(|k| hi[k] - lo[k] > 1e37) {
            return Err(Error::Degenerate {
                arg: "vertices",
                reason: "the mesh spans more than 1e37 data units".into(),
            });
        }
        let aabbs: Vec<Aabb> = triangles
            .par_iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                let mut mins = NaPoint3::origin();
                let mut maxs = NaPoint3::origin();
                for k in 0..3 {
                    let slack = SHIFT_SLACK
                        * (a[k].abs().max(b[k].abs()).max(c[k].abs()) + centre[k].abs());
                    let lo = a[k].min(b[k]).min(c[k]) - centre[k] - slack;
                    let hi = a[k].max(b[k]).max(c[k]) - centre[k] + slack;
                    mins[k] = f32_down(lo);
                    maxs[k] = f32_up(hi);
                }
                Aabb::new(mins, maxs)
            })
            .collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs);
        drop(aabbs);

        let face_normals: Vec<[f64; 3]> = triangles
            .par_iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                normalize_or_zero(cross(&sub(&b, &a), &sub(&c, &a)))
            })
            .collect();
        let (edge_of_triangle, edge_normals) = edge_pseudo_normals(&triangles, &face_normals);
        let vertex_normals = vertex_pseudo_normals(&vertices, &triangles, &face_normals);
        Ok(Self {
            vertices,
            triangles,
            bvh,
            centre,
            face_normals,
            edge_of_triangle,
            edge_normals,
            vertex_normals,
        })
    }

    /// The mesh's vertices, `(N, 3)`, in data units.
    pub fn vertices(&self) -> &[Point3] {
        &self.vertices
    }

    /// The mesh's triangles, `(M, 3)`, indices into the vertices.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Distances from each of `points` to the mesh, in parallel in a pool of `num_threads`
    /// threads (the caller's when `None`), with the vertical offsets when `vertical` is set.
    /// The result does not depend on the thread count.
    pub fn distances(
        &self,
        points: &[Point3],
        vertical: bool,
        num_threads: Option<usize>,
    ) -> Result<MeshDistances> {
        validate_points("points", points, 0)?;
        run_in_pool(num_threads, || {
            // Queries in Morton order walk the tree coherently (about 3x faster for points in
            // random order, on a cache-bound tree); results go back to input order.
            let order = morton_order(points);
            let sorted: Vec<(f64, f64, Point3, u32)> = order
                .par_iter()
                .map(|&i| {
                    let p = &points[i as usize];
                    let h = self.closest(p);
                    let d = h.sq_dist.sqrt();
                    let side = dot(&sub(p, &h.point), &self.pseudo_normal(&h));
                    (d, if side < 0.0 { -d } else { d }, h.point, h.triangle)
                })
                .collect();
            let n = points.len();
            let mut distances = vec![0.0; n];
            let mut signed_distances = vec![0.0; n];
            let mut closest_points = vec![[0.0; 3]; n];
            let mut triangle_indices = vec![0u32; n];
            for (&i, &(d, s, q, t)) in order.iter().zip(&sorted) {
                let i = i as usize;
                distances[i] = d;
                signed_distances[i] = s;
                closest_points[i] = q;
                triangle_indices[i] = t;
            }
            let vertical_offsets = vertical.then(|| {
                let sorted: Vec<f64> =
                    order.par_iter().map(|&i| self.vertical_offset(&points[i as usize])).collect();
                let mut out = vec![0.0; n];
                for (&i, &v) in order.iter().zip(&sorted) {
                    out[i as usize] = v;
                }
                out
            });
            MeshDistances {
                distances,
                signed_distances,
                closest_points,
                triangle_indices,
                vertical_offsets,
            }
        })
    }

    fn pseudo_normal(&self, h: &Hit) -> [f64; 3] {
        let t = h.triangle as usize;
        match h.feature {
            Feature::Face => self.face_normals[t],
            Feature::Edge(k) => self.edge_normals[self.edge_of_triangle[t][k as usize] as usize],
            Feature::Vertex(k) => self.vertex_normals[self.triangles[t][k as usize] as usize],
        }
    }

    /// The closest triangle and point: best-first search of the tree with `f32` costs that are
    /// lower bounds of the `f64` distances, so that no triangle that could be closer is pruned.
    fn closest(&self, p: &Point3) -> Hit {
        let local: Point3 = std::array::from_fn(|k| p[k] - self.centre[k]);
        let slack: f64 =
            (0..3).map(|k| SHIFT_SLACK * (p[k].abs() + self.centre[k].abs())).fold(0.0, f64::max)
                * 2.0;
        let best: Cell<Option<Hit>> = Cell::new(None);
        // Costs are squared distances (no square root per node), as f32 rounded down.
        let aabb_cost = |node: &BvhNode, _: f32| -> f32 {
            let (mins, maxs) = (node.mins(), node.maxs());
            let mut sq = 0.0;
            for k in 0..3 {
                // The slack per axis makes this a lower bound of the f64 distance.
                let d = (mins[k] as f64 - local[k]).max(local[k] - maxs[k] as f64) - slack;
                let d = d.max(0.0);
                sq += d * d;
            }
            // The largest f32 strictly below a rounded-down bound: with leaf costs rounded
            // down too, a node is visited whenever its bound is <= the best distance.
            f32_strictly_below(f32_down(sq))
        };
        let leaf_cost = |leaf: u32, _: f32| -> Option<f32> {
            let hit = self.triangle_hit(leaf, p);
            let cost = f32_down(hit.sq_dist);
            match best.get() {
                Some(b) if !hit.better_than(&b) => {}
                _ => best.set(Some(hit)),
            }
            Some(cost)
        };
        let _ = self.bvh.find_best(f32::INFINITY, aabb_cost, leaf_cost);
        // The tree holds every triangle and the search starts from an infinite bound, so a
        // hit is always found; the fallback only guards against a parry change.
        best.get().unwrap_or_else(|| self.triangle_hit(0, p))
    }

    fn triangle_hit(&self, t: u32, p: &Point3) -> Hit {
        let [a, b, c] = self.triangles[t as usize].map(|i| self.vertices[i as usize]);
        let (point, feature, degenerate) = closest_on_triangle(p, &a, &b, &c);
        Hit { sq_dist: sq_dist(p, &point), degenerate, triangle: t, point, feature }
    }

    /// `z - z_mesh(x, y)` over the triangles whose x-y footprint holds the query's x-y.
    fn vertical_offset(&self, p: &Point3) -> f64 {
        let (lx, ly) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let slack =
            SHIFT_SLACK * (p[0].abs() + p[1].abs() + self.centre[0].abs() + self.centre[1].abs());
        let mut best: Option<(f64, u32)> = None;
        let hits_footprint = |node: &BvhNode| {
            let (mins, maxs) = (node.mins(), node.maxs());
            mins.x as f64 - slack <= lx
                && lx <= maxs.x as f64 + slack
                && mins.y as f64 - slack <= ly
                && ly <= maxs.y as f64 + slack
        };
        for leaf in self.bvh.leaves(hits_footprint) {
            let [a, b, c] = self.triangles[leaf as usize].map(|i| self.vertices[i as usize]);
            let Some(z) = height_at(p[0], p[1], &a, &b, &c) else { continue };
            let off = p[2] - z;
            let better = match best {
                None => true,
                Some((bo, bl)) => off.abs() < bo.abs() || (off.abs() == bo.abs() && leaf < bl),
            };
            if better {
                best = Some((off, leaf));
            }
        }
        best.map_or(f64::NAN, |(off, _)| off)
    }
}

/// Distances from `points` to the mesh `(vertices, triangles)`: builds a [`MeshIndex`] and
/// queries it once. Build the index yourself to query one mesh many times.
///
/// ```
/// use rangefuse_core::mesh_distance::mesh_distance;
/// let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
/// let r = mesh_distance(&v, &[[0, 1, 2]], &[[0.2, 0.2, -0.5]], None).unwrap();
/// assert!((r.signed_distances[0] + 0.5).abs() < 1e-12);
/// ```
pub fn mesh_distance(
    vertices: &[Point3],
    triangles: &[[u32; 3]],
    points: &[Point3],
    num_threads: Option<usize>,
) -> Result<MeshDistances> {
    validate_points("points", points, 0)?;
    run_in_pool(num_threads, || {
        MeshIndex::new(vertices.to_vec(), triangles.to_vec())?.distances(points, false, None)
    })?
}

/// The closest point of triangle (a, b, c) to `p`, the feature it lies on, and whether the
/// triangle is degenerate (then treated as its three edges).
///
/// The Voronoi-region walk of Ericson, "Real-Time Collision Detection" (2005), section 5.1.5.
fn closest_on_triangle(p: &Point3, a: &Point3, b: &Point3, c: &Point3) -> (Point3, Feature, bool) {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let n = cross(&ab, &ac);
    let n_sq = dot(&n, &n);
    // sin(angle) below 1e-12 at vertex a, or a zero-length side: the triangle is a segment or a
    // point, and the face formula below would divide by (nearly) zero.
    if n_sq.is_nan() || n_sq <= 1e-24 * dot(&ab, &ab) * dot(&ac, &ac) {
        let mut best: Option<(f64, Point3, Feature)> = None;
        for (k, (s, e)) in [(a, b), (b, c), (c, a)].into_iter().enumerate() {
            let (q, f) = closest_on_segment(p, s, e, k as u8);
            let d = sq_dist(p, &q);
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, q, f));
            }
        }
        let (_, q, f) = best.unwrap_or((0.0, *a, Feature::Vertex(0)));
        return (q, f, true);
    }
    let ap = sub(p, a);
    let d1 = dot(&ab, &ap);
    let d2 = dot(&ac, &ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (*a, Feature::Vertex(0), false);
    }
    let bp = sub(p, b);
    let d3 = dot(&ab, &bp);
    let d4 = dot(&ac, &bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (*b, Feature::Vertex(1), false);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (add_scaled(a, &ab, v), Feature::Edge(0), false);
    }
    let cp = sub(p, c);
    let d5 = dot(&ab, &cp);
    let d6 = dot(&ac, &cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (*c, Feature::Vertex(2), false);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (add_scaled(a, &ac, w), Feature::Edge(2), false);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (add_scaled(b, &sub(c, b), w), Feature::Edge(1), false);
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    let q =
        [a[0] + ab[0] * v + ac[0] * w, a[1] + ab[1] * v + ac[1] * w, a[2] + ab[2] * v + ac[2] * w];
    (q, Feature::Face, false)
}

/// The closest point of segment (s, e) to `p`; the segment is edge `k` of its triangle.
fn closest_on_segment(p: &Point3, s: &Point3, e: &Point3, k: u8) -> (Point3, Feature) {
    let d = sub(e, s);
    let len_sq = dot(&d, &d);
    if len_sq == 0.0 {
        return (*s, Feature::Vertex(k));
    }
    let t = dot(&sub(p, s), &d) / len_sq;
    if t <= 0.0 {
        (*s, Feature::Vertex(k))
    } else if t >= 1.0 {
        (*e, Feature::Vertex((k + 1) % 3))
    } else {
        (add_scaled(s, &d, t), Feature::Edge(k))
    }
}

/// The height at (x, y) of the plane of triangle (a, b, c), if (x, y) lies in its x-y
/// footprint (boundary included, to a relative tolerance of 1e-12); `None` for triangles
/// that are vertical or degenerate on x-y.
fn height_at(x: f64, y: f64, a: &Point3, b: &Point3, c: &Point3) -> Option<f64> {
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    let scale =
        ((b[0] - a[0]).abs() + (b[1] - a[1]).abs()) * ((c[0] - a[0]).abs() + (c[1] - a[1]).abs());
    if area.is_nan() || area.abs() <= 1e-12 * scale {
        return None;
    }
    let w_a = ((b[0] - x) * (c[1] - y) - (b[1] - y) * (c[0] - x)) / area;
    let w_b = ((c[0] - x) * (a[1] - y) - (c[1] - y) * (a[0] - x)) / area;
    let w_c = 1.0 - w_a - w_b;
    let tol = -1e-12;
    (w_a >= tol && w_b >= tol && w_c >= tol).then(|| w_a * a[2] + w_b * b[2] + w_c * c[2])
}

/// Per triangle the index of each edge into a list of unique edges, and for each unique edge
/// the sum of the unit normals of the faces that share it.
fn edge_pseudo_normals(
    triangles: &[[u32; 3]],
    face_normals: &[[f64; 3]],
) -> (Vec<[u32; 3]>, Vec<[f64; 3]>) {
    let mut edges: Vec<(u64, u32)> = triangles
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, tri)| {
            (0..3).map(move |k| {
                let (i, j) = (tri[k], tri[(k + 1) % 3]);
                let key = (u64::from(i.min(j)) << 32) | u64::from(i.max(j));
                (key, (t * 3 + k) as u32)
            })
        })
        .collect();
    // (key, slot) pairs are unique, so the unstable sort is deterministic.
    edges.par_sort_unstable();
    let mut edge_of_triangle = vec![[0u32; 3]; triangles.len()];
    let mut edge_normals: Vec<[f64; 3]> = Vec::new();
    let mut start = 0;
    while start < edges.len() {
        let mut end = start;
        let mut sum = [0.0; 3];
        while end < edges.len() && edges[end].0 == edges[start].0 {
            let slot = edges[end].1 as usize;
            let n = face_normals[slot / 3];
            for k in 0..3 {
                sum[k] += n[k];
            }
            edge_of_triangle[slot / 3][slot % 3] = edge_normals.len() as u32;
            end += 1;
        }
        edge_normals.push(sum);
        start = end;
    }
    (edge_of_triangle, edge_normals)
}

/// For each vertex the sum of the unit normals of its faces weighted by the face's angle at
/// the vertex (Baerentzen and Aanaes 2005, Eq. (1) there).
fn vertex_pseudo_normals(
    vertices: &[Point3],
    triangles: &[[u32; 3]],
    face_normals: &[[f64; 3]],
) -> Vec<[f64; 3]> {
    let mut sums = vec![[0.0; 3]; vertices.len()];
    for (tri, n) in triangles.iter().zip(face_normals) {
        for k in 0..3 {
            let o = vertices[tri[k] as usize];
            let u = sub(&vertices[tri[(k + 1) % 3] as usize], &o);
            let v = sub(&vertices[tri[(k + 2) % 3] as usize], &o);
            let x = cross(&u, &v);
            let angle = dot(&x, &x).sqrt().atan2(dot(&u, &v));
            let s = &mut sums[tri[k] as usize];
            for j in 0..3 {
                s[j] += angle * n[j];
            }
        }
    }
    sums
}

/// The largest `f32` not above `x` (`f32::MAX` for `x` beyond the `f32` range).
fn f32_down(x: f64) -> f32 {
    if x >= f32::MAX as f64 {
        return f32::MAX;
    }
    if x <= -(f32::MAX as f64) {
        return -f32::MAX;
    }
    let r = x as f32;
    if (r as f64) > x {
        f32_strictly_below(r)
    } else {
        r
    }
}

/// The smallest `f32` not below `x`.
fn f32_up(x: f64) -> f32 {
    -f32_down(-x)
}

/// The largest `f32` strictly below a finite `x`.
fn f32_strictly_below(x: f32) -> f32 {
    if x == 0.0 {
        -f32::from_bits(1)
    } else if x > 0.0 {
        f32::from_bits(x.to_bits() - 1)
    } else {
        f32::from_bits(x.to_bits() + 1)
    }
}

fn sub(a: &Point3, b: &Point3) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn add_scaled(a: &Point3, d: &[f64; 3], t: f64) -> Point3 {
    [a[0] + d[0] * t, a[1] + d[1] * t, a[2] + d[2] * t]
}

fn sq_dist(a: &Point3, b: &Point3) -> f64 {
    crate::points::sq_dist(a, b)
}

fn normalize_or_zero(v: [f64; 3]) -> [f64; 3] {
    let n = dot(&v, &v).sqrt();
    if n > 0.0 && n.is_finite() {
        [v[0] / n, v[1] / n, v[2] / n]
    } else {
        [0.0; 3]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::mesh::{delaunay_2_5d, DelaunaySettings};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The closed axis-aligned box [0, 2] x [0, 1] x [0, 3] as 12 outward-facing triangles.
    fn box_mesh() -> (Vec<Point3>, Vec<[u32; 3]>) {
        let (sx, sy, sz) = (2.0, 1.0, 3.0);
        let v: Vec<Point3> = (0..8)
            .map(|i| [(i & 1) as f64 * sx, ((i >> 1) & 1) as f64 * sy, ((i >> 2) & 1) as f64 * sz])
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = 0, facing -z
            [4, 5, 7, 6], // z = sz, +z
            [0, 1, 5, 4], // y = 0, -y
            [2, 6, 7, 3], // y = sy, +y
            [0, 4, 6, 2], // x = 0, -x
            [1, 3, 7, 5], // x = sx, +x
        ];
        let t = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        (v, t)
    }

    /// The signed distance to the box, analytically (negative inside).
    fn box_sdf(p: &Point3) -> f64 {
        let h = [1.0, 0.5, 1.5];
        let c = [1.0, 0.5, 1.5];
        let q: Vec<f64> = (0..3).map(|k| (p[k] - c[k]).abs() - h[k]).collect();
        let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
        let inside = q.iter().copied().fold(f64::NEG_INFINITY, f64::max).min(0.0);
        outside + inside
    }

    #[test]
    fn box_distances_match_the_analytic_signed_distance() {
        let (v, t) = box_mesh();
        let index = MeshIndex::new(v, t).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pts: Vec<Point3> = (0..5000)
            .map(|_| {
                [
                    rng.random::<f64>() * 6.0 - 2.0,
                    rng.random::<f64>() * 5.0 - 2.0,
                    rng.random::<f64>() * 7.0 - 2.0,
                ]
            })
            .collect();
        let r = index.distances(&pts, false, Some(2)).unwrap();
        for (i, p) in pts.iter().enumerate() {
            let sdf = box_sdf(p);
            assert!(
                (r.signed_distances[i] - sdf).abs() < 1e-12,
                "{p:?}: {} vs {sdf}",
                r.signed_distances[i]
            );
            assert!((r.distances[i] - sdf.abs()).abs() < 1e-12);
            let q = r.closest_points[i];
            assert!((sq_dist(p, &q).sqrt() - r.distances[i]).abs() < 1e-12);
            assert!(box_sdf(&q).abs() < 1e-12);
        }
        // Points exactly at the box's corners and edges, out along the diagonals: the vertex
        // and edge pseudo-normals give the right sign where face normals disagree.
        let corner =
            index.distances(&[[-1.0, -1.0, -1.0], [1.0, -1.0, -1.0]], false, None).unwrap();
        assert!((corner.signed_distances[0] - 3f64.sqrt()).abs() < 1e-12);
        assert!((corner.signed_distances[1] - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn terrain_distances_match_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let pts: Vec<Point3> = (0..2000)
            .map(|_| {
                let (x, y): (f64, f64) = (rng.random(), rng.random());
                [x, y, (5.0 * x).sin() * 0.2 + y * y * 0.1]
            })
            .collect();
        let mesh = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap().mesh;
        let index = MeshIndex::new(mesh.vertices.clone(), mesh.triangles.clone()).unwrap();
        let queries: Vec<Point3> = (0..500)
            .map(|_| {
                [
                    rng.random::<f64>() * 1.4 - 0.2,
                    rng.random::<f64>() * 1.4 - 0.2,
                    rng.random::<f64>() - 0.5,
                ]
            })
            .collect();
        let r = index.distances(&queries, true, None).unwrap();
        let vert = r.vertical_offsets.as_ref().unwrap();
        for (i, q) in queries.iter().enumerate() {
            let mut best = (f64::INFINITY, 0usize);
            for (t, tri) in mesh.triangles.iter().enumerate() {
                let [a, b, c] = tri.map(|k| mesh.vertices[k as usize]);
                let (cp, _, _) = closest_on_triangle(q, &a, &b, &c);
                let d = sq_dist(q, &cp);
                if d < best.0 {
                    best = (d, t);
                }
            }
            assert!((r.distances[i] - best.0.sqrt()).abs() < 1e-14, "{i}");
            assert_eq!(r.triangle_indices[i] as usize, best.1);
            // Vertical offsets: brute force over the footprints.
            let brute = mesh
                .triangles
                .iter()
                .filter_map(|tri| {
                    let [a, b, c] = tri.map(|k| mesh.vertices[k as usize]);
                    height_at(q[0], q[1], &a, &b, &c)
                })
                .map(|z| q[2] - z)
                .min_by(|a, b| a.abs().total_cmp(&b.abs()));
            match brute {
                None => assert!(vert[i].is_nan()),
                Some(o) => assert!((vert[i] - o).abs() < 1e-14),
            }
            // Above the surface (by the vertical offset) is the positive side.
            if vert[i].is_finite() && vert[i].abs() > 1e-3 {
                assert_eq!(r.signed_distances[i] > 0.0, vert[i] > 0.0, "{i}");
            }
        }
    }

    #[test]
    fn georeferenced_coordinates_keep_f64_precision() {
        // A plane 1 mm below the queries, 5e6 m from the origin: f32 would round to 0.5 m.
        let o = [500_000.0, 5_000_000.0, 250.0];
        let v: Vec<Point3> = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
            .iter()
            .map(|q| [o[0] + q[0], o[1] + q[1], o[2]])
            .collect();
        let index = MeshIndex::new(v, vec![[0, 1, 2], [0, 2, 3]]).unwrap();
        let q = [[o[0] + 3.3, o[1] + 7.7, o[2] + 0.001], [o[0] + 5.0, o[1] + 5.0, o[2] - 0.0005]];
        let r = index.distances(&q, true, None).unwrap();
        assert!((r.signed_distances[0] - 0.001).abs() < 1e-9);
        assert!((r.signed_distances[1] + 0.0005).abs() < 1e-9);
        assert!((r.vertical_offsets.unwrap()[0] - 0.001).abs() < 1e-9);
    }

    #[test]
    fn degenerate_triangles_act_as_segments() {
        // A collinear triangle (a segment from 0 to 2 on x) and a point-triangle.
        let v = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [5.0, 5.0, 5.0]];
        let index = MeshIndex::new(v, vec![[0, 1, 2], [3, 3, 3]]).unwrap();
        let r = index
            .distances(&[[1.5, 1.0, 0.0], [3.0, 0.0, 0.0], [5.0, 5.0, 6.0]], false, None)
            .unwrap();
        assert!((r.distances[0] - 1.0).abs() < 1e-12);
        assert_eq!(r.closest_points[0], [1.5, 0.0, 0.0]);
        assert!((r.distances[1] - 1.0).abs() < 1e-12);
        assert!((r.distances[2] - 1.0).abs() < 1e-12);
        assert_eq!(r.triangle_indices[2], 1);
        assert!(r.distances.iter().all(|d| d.is_finite()));
    }

    #[test]
    fn bad_meshes_and_points_are_errors() {
        let v = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!(matches!(
            MeshIndex::new(v.clone(), vec![[0, 1, 3]]),
            Err(Error::IndexOutOfRange { arg: "triangles", index: 3, len: 3 })
        ));
        assert!(matches!(
            MeshIndex::new(v.clone(), vec![]),
            Err(Error::ShapeMismatch { arg: "triangles", .. })
        ));
        assert!(matches!(
            MeshIndex::new(vec![[f64::NAN; 3]], vec![[0, 0, 0]]),
            Err(Error::NonFinite { arg: "vertices", .. })
        ));
        let index = MeshIndex::new(v, vec![[0, 1, 2]]).unwrap();
        assert!(matches!(
            index.distances(&[[0.0, f64::INFINITY, 0.0]], false, None),
            Err(Error::NonFinite { arg: "points", index: 0 })
        ));
        assert!(index.distances(&[], false, None).unwrap().distances.is_empty());
        // Far-away (finite) queries still get an exact answer, up to the coordinates whose
        // squared distances stay finite; beyond them the query is refused.
        let r = index.distances(&[[1e149, 0.0, 0.0]], false, None).unwrap();
        assert_eq!(r.closest_points[0], [1.0, 0.0, 0.0]);
        assert!(matches!(
            index.distances(&[[1e200, 0.0, 0.0]], false, None),
            Err(Error::CoordinateTooLarge { arg: "points", index: 0, .. })
        ));
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let (v, t) = box_mesh();
        let index = MeshIndex::new(v, t).unwrap();
        let pts: Vec<Point3> = (0..3000)
            .map(|i| {
                [
                    (i % 17) as f64 * 0.2 - 1.0,
                    (i % 13) as f64 * 0.2 - 1.0,
                    (i % 11) as f64 * 0.4 - 1.0,
                ]
            })
            .collect();
        let a = index.distances(&pts, true, Some(1)).unwrap();
        let b = index.distances(&pts, true, Some(2)).unwrap();
        assert_eq!(a.distances, b.distances);
        assert_eq!(a.triangle_indices, b.triangle_indices);
        assert_eq!(a.signed_distances, b.signed_distances);
    }

    #[test]
    fn f32_rounding_is_outward() {
        for x in [0.1f64, -0.1, 1e-40, -1e-40, 0.0, 3.0, 1e37, -1e37, 16_777_217.0] {
            assert!((f32_down(x) as f64) <= x);
            assert!((f32_up(x) as f64) >= x);
            assert!(f32_strictly_below(f32_down(x)) < f32_down(x));
        }
    }
}
