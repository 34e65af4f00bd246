//! Triangle meshes, and the 2.5D Delaunay mesher: points triangulated on x-y, z kept.
//!
//! The triangulation is spade's (`DelaunayTriangulation::bulk_load`), which uses exact
//! geometric predicates, so nearly collinear or cocircular input does not break it. This is the
//! terrain paper's surface step ("To generate the surface, we apply the Delaunay algorithm to
//! the fused range data"; Singh, Venkatesh and Dutta, "Range Data Fusion for Accurate Surface
//! Generation from Heterogeneous Range Scanners", ICINCO 2015, section 2.3).

use std::collections::HashMap;

use rayon::prelude::*;
use spade::{DelaunayTriangulation, HasPosition, InsertionError, Point2, Triangulation};

use crate::error::{Error, Result};
use crate::points::{validate_points, Point3};
use crate::pool::run_in_pool;

/// A triangle mesh: vertices in data units and triangles as indices into them.
///
/// ```
/// use rangefuse_core::mesh::TriangleMesh;
/// let m = TriangleMesh::new(vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2]])
///     .unwrap();
/// assert!((m.area() - 0.5).abs() < 1e-12);
/// assert!(TriangleMesh::new(vec![[0.0; 3]], vec![[0, 0, 1]]).is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions, `(N, 3)`, in data units.
    pub vertices: Vec<Point3>,
    /// Triangles, `(M, 3)`, indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Checks that every vertex is finite and every index is in range, then builds the mesh.
    ///
    /// Degenerate triangles (repeated indices or zero area) are allowed.
    pub fn new(vertices: Vec<Point3>, triangles: Vec<[u32; 3]>) -> Result<Self> {
        validate_mesh(&vertices, &triangles)?;
        Ok(Self { vertices, triangles })
    }

    /// The total area of the triangles, in squared data units.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize]);
                let n = cross(&sub(&b, &a), &sub(&c, &a));
                0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
            })
            .sum()
    }
}

/// Checks mesh arrays: `vertices` finite (at least one), every index of `triangles` below
/// `vertices.len()`.
///
/// ```
/// use rangefuse_core::mesh::validate_mesh;
/// assert!(validate_mesh(&[[0.0; 3]], &[[0, 0, 0]]).is_ok());
/// assert!(validate_mesh(&[[0.0; 3]], &[[0, 0, 1]]).is_err());
/// ```
pub fn validate_mesh(vertices: &[Point3], triangles: &[[u32; 3]]) -> Result<()> {
    validate_points("vertices", vertices, 1)?;
    let len = vertices.len();
    if let Some(&index) = triangles.iter().flatten().find(|&&i| i as usize >= len) {
        return Err(Error::IndexOutOfRange { arg: "triangles", index: index as usize, len });
    }
    Ok(())
}

/// Which point of a group of merged x-y duplicates gives the vertex its position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DuplicatePolicy {
    /// The first point of the group in input order.
    #[default]
    First,
    /// The x-y of the first point and the mean z of the group: merged range samples of one
    /// spot average their elevations, and vertices stay on input x-y positions.
    Mean,
}

/// How [`DelaunaySettings::max_edge_length`] measures an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EdgeMetric {
    /// The length of the edge projected on x-y: the ground distance, what terrain users mean
    /// by a gap in the data.
    #[default]
    Xy,
    /// The length in 3D, which also drops triangles spanning steep jumps in z (occlusion
    /// shadows seen from a sensor).
    Xyz,
}

/// Settings of [`delaunay_2_5d`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelaunaySettings {
    /// Drop every triangle with an edge longer than this, in data units, so that holes in the
    /// data stay open instead of being bridged. `None` (the default) keeps the convex hull.
    pub max_edge_length: Option<f64>,
    /// How edges are measured for `max_edge_length`. Default x-y.
    pub edge_metric: EdgeMetric,
    /// Which point of a merged group gives the vertex's position. Default the first.
    pub duplicates: DuplicatePolicy,
    /// Points closer than this on x-y (inclusive) are merged into one vertex, in data units.
    /// Default 0: only exactly equal x-y are merged (a triangulation cannot hold two vertices
    /// at one x-y). With a positive distance, points are taken in input order and each joins
    /// the closest earlier kept point within the distance, or is kept.
    pub merge_distance: f64,
}

impl Default for DelaunaySettings {
    fn default() -> Self {
        Self {
            max_edge_length: None,
            edge_metric: EdgeMetric::Xy,
            duplicates: DuplicatePolicy::First,
            merge_distance: 0.0,
        }
    }
}

/// The result of [`delaunay_2_5d`].
#[derive(Debug, Clone, PartialEq)]
pub struct Delaunay25d {
    /// The mesh. Its vertices are the kept input points in input order (one per x-y group);
    /// vertices of triangles dropped by `max_edge_length` stay, unreferenced. Triangles are
    /// counter-clockwise seen from +z, each starting at its smallest index, in an order that
    /// is deterministic for a given input (sort them for a canonical order).
    pub mesh: TriangleMesh,
    /// For each input point, the index of the vertex it became or was merged into.
    pub vertex_of_input: Vec<u32>,
    /// The number of input points merged into an earlier one (`N - vertices.len()`).
    pub duplicates_merged: usize,
    /// The number of Delaunay triangles dropped by `max_edge_length`.
    pub triangles_dropped: usize,
}

/// A vertex as spade sees it: its x-y and its index in the output vertices.
#[derive(Debug, Clone, Copy)]
struct XyVertex {
    position: Point2<f64>,
    id: u32,
}

impl HasPosition for XyVertex {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.position
    }
}

/// Triangulates `points` on x-y (2.5D Delaunay): returns the mesh with z kept, the map from
/// input points to vertices and what was merged or dropped.
///
/// Needs at least 3 distinct x-y positions, not all collinear (else `Error::Degenerate` naming
/// `points`). Runs in a pool of `num_threads` threads (the caller's when `None`): from 200k
/// points (exact merging only) two halves are triangulated in parallel and stitched, with an
/// exact check and a one-piece fallback (see `triangulate_split` in the source); the merging
/// and the output are parallel too. The path depends on the input size only, so the result
/// does not depend on the thread count. Where the Delaunay triangulation is not unique
/// (cocircular points, e.g. a grid), either valid diagonal may be chosen.
///
/// ```
/// use rangefuse_core::mesh::{delaunay_2_5d, DelaunaySettings};
/// let pts = [[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [1.0, 1.0, 3.0], [0.0, 1.0, 4.0], [1.0, 0.0, 9.0]];
/// let r = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
/// assert_eq!(r.mesh.vertices.len(), 4);
/// assert_eq!(r.mesh.triangles.len(), 2);
/// assert_eq!(r.duplicates_merged, 1);
/// assert_eq!(r.vertex_of_input, vec![0, 1, 2, 3, 1]);
/// ```
pub fn delaunay_2_5d(
    points: &[Point3],
    settings: &DelaunaySettings,
    num_threads: Option<usize>,
) -> Result<Delaunay25d> {
    validate_points("points", points, 3)?;
    if points.len() > u32::MAX as usize {
        return Err(Error::InvalidParameter {
            arg: "points",
            value: points.len() as f64,
            expected: "at most 2^32 - 1 points",
        });
    }
    if let Some(m) = settings.max_edge_length {
        crate::points::require_positive("max_edge_length", m)?;
    }
    let tol = settings.merge_distance;
    if !(tol.is_finite() && tol >= 0.0) {
        return Err(Error::InvalidParameter {
            arg: "merge_distance",
            value: tol,
            expected: "finite and >= 0",
        });
    }
    if points
        .iter()
        .any(|p| p[0].abs() > spade::MAX_ALLOWED_VALUE || p[1].abs() > spade::MAX_ALLOWED_VALUE)
    {
        return Err(Error::Degenerate {
            arg: "points",
            reason: format!(
                "x or y beyond +-{:e}, which the exact predicates cannot handle",
                spade::MAX_ALLOWED_VALUE
            ),
        });
    }
    run_in_pool(num_threads, || triangulate(points, settings))?
}

fn triangulate(points: &[Point3], settings: &DelaunaySettings) -> Result<Delaunay25d> {
    // spade rejects |x| below 2^-142 (other than 0); moving such values to 0 changes a
    // position by less than 1.8e-43.
    let xy: Vec<[f64; 2]> = points
        .par_iter()
        .map(|p| {
            let q = spade::mitigate_underflow(Point2::new(p[0], p[1]));
            // + 0.0 turns -0.0 into 0.0, so that the two compare and sort as equal.
            [q.x + 0.0, q.y + 0.0]
        })
        .collect();
    // Collinear input would also make spade's bulk load quadratic: reject it first.
    let all: Vec<u32> = (0..xy.len() as u32).collect();
    check_not_collinear(&xy, &all)?;
    // spade's vertex data is the input index; vertex_of_input maps it to the output vertex.
    let (ids_triangles, merged) = if settings.merge_distance > 0.0 {
        let merged =
            Merged::new(points, &xy, merge_within(&xy, settings.merge_distance)?, settings);
        check_not_collinear(&xy, &merged.reps)?;
        (faces_of(&build_triangulation(&xy, &merged.reps)?), merged)
    } else if xy.len() >= SPLIT_MIN_POINTS {
        let (rep, sorted_reps) = merge_exact(&xy);
        let split_ok = longest_equal_x_run(&xy, &sorted_reps) <= sorted_reps.len() / 100;
        let (split, merged) = rayon::join(
            || if split_ok { triangulate_split(&xy, &sorted_reps) } else { Ok(None) },
            || Merged::new(points, &xy, rep, settings),
        );
        let tris = match split? {
            Some(t) => t,
            // The stitch could not be verified: triangulate in one piece.
            None => faces_of(&build_triangulation(&xy, &merged.reps)?),
        };
        (tris, merged)
    } else {
        // spade drops exact duplicates itself (one survives, any), so the triangulation of all
        // points runs in parallel with the bookkeeping of which point is kept.
        let (dt, merged) = rayon::join(
            || build_triangulation(&xy, &all),
            || Merged::new(points, &xy, merge_exact(&xy).0, settings),
        );
        (faces_of(&dt?), merged)
    };
    drop(all);
    if ids_triangles.is_empty() {
        return Err(Error::Degenerate {
            arg: "points",
            reason: "all x-y positions are collinear, so there is no triangle".into(),
        });
    }
    let Merged { vertex_of_input, vertices, .. } = merged;
    let raw: Vec<[u32; 3]> =
        ids_triangles.par_iter().map(|t| t.map(|i| vertex_of_input[i as usize])).collect();
    drop(ids_triangles);

    let limit_sq = settings.max_edge_length.map(|m| m * m);
    let metric = settings.edge_metric;
    let triangles: Vec<[u32; 3]> = raw
        .par_iter()
        .filter(|t| match limit_sq {
            None => true,
            Some(l) => {
                let len_sq = |a: u32, b: u32| {
                    let (p, q) = (vertices[a as usize], vertices[b as usize]);
                    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                    let dz = if metric == EdgeMetric::Xyz { p[2] - q[2] } else { 0.0 };
                    dx * dx + dy * dy + dz * dz
                };
                len_sq(t[0], t[1]) <= l && len_sq(t[1], t[2]) <= l && len_sq(t[2], t[0]) <= l
            }
        })
        .map(|t| {
            // Rotating keeps the orientation; starting at the smallest index makes each
            // triangle's spelling canonical.
            let k = (0..3).min_by_key(|&k| t[k]).unwrap_or(0);
            [t[k], t[(k + 1) % 3], t[(k + 2) % 3]]
        })
        .collect();
    let triangles_dropped = raw.len() - triangles.len();
    let duplicates_merged = points.len() - vertices.len();
    Ok(Delaunay25d {
        mesh: TriangleMesh { vertices, triangles },
        vertex_of_input,
        duplicates_merged,
        triangles_dropped,
    })
}

/// Which input points became vertices, and where every input point went.
struct Merged {
    /// For each input point, the index of its vertex.
    vertex_of_input: Vec<u32>,
    /// The input index of each vertex's representative, in input order.
    reps: Vec<u32>,
    /// The vertex positions.
    vertices: Vec<Point3>,
}

impl Merged {
    fn new(
        points: &[Point3],
        xy: &[[f64; 2]],
        rep_of_input: Vec<u32>,
        settings: &DelaunaySettings,
    ) -> Self {
        let mut vertex_of_rep = vec![u32::MAX; points.len()];
        let mut reps: Vec<u32> = Vec::new();
        for (i, &r) in rep_of_input.iter().enumerate() {
            if r as usize == i {
                vertex_of_rep[i] = reps.len() as u32;
                reps.push(i as u32);
            }
        }
        let vertex_of_input: Vec<u32> =
            rep_of_input.par_iter().map(|&r| vertex_of_rep[r as usize]).collect();
        let vertices = vertex_positions(points, xy, &reps, &vertex_of_input, settings.duplicates);
        Self { vertex_of_input, reps, vertices }
    }
}

/// spade's Delaunay triangulation of the x-y positions `xy[i]` for `i` in `ids`, each vertex
/// carrying its input index.
fn build_triangulation(xy: &[[f64; 2]], ids: &[u32]) -> Result<DelaunayTriangulation<XyVertex>> {
    let vertices: Vec<XyVertex> = ids
        .iter()
        .map(|&i| {
            let [x, y] = xy[i as usize];
            XyVertex { position: Point2::new(x, y), id: i }
        })
        .collect();
    DelaunayTriangulation::bulk_load(vertices).map_err(|e| Error::Degenerate {
        arg: "points",
        reason: match e {
            InsertionError::TooLarge => "a coordinate is too large to triangulate".into(),
            other => format!("spade could not triangulate it ({other:?})"),
        },
    })
}

/// The triangles of `dt` as input indices, counter-clockwise (spade lists a face's vertices
/// counter-clockwise, x right and y up: seen from +z).
fn faces_of(dt: &DelaunayTriangulation<XyVertex>) -> Vec<[u32; 3]> {
    // The input index of each spade vertex, read in spade's storage order (a streaming pass).
    let id: Vec<u32> = dt.vertices().map(|v| v.data().id).collect();
    let faces: Vec<_> = dt.fixed_inner_faces().collect();
    faces.par_iter().map(|&f| dt.face(f).vertices().map(|v| id[v.fix().index()])).collect()
}

/// From this many points on, [`triangulate_split`] triangulates two halves in parallel.
const SPLIT_MIN_POINTS: usize = 200_000;

/// One half of a split triangulation: its triangles that are Delaunay for the whole set, the
/// points next to the seam, and the boundary of the final triangles.
struct Half {
    /// Triangles whose circumcircle lies strictly on this side of the split (input indices).
    final_triangles: Vec<[u32; 3]>,
    /// Vertices of the other triangles and of the half's convex hull.
    seam_points: Vec<u32>,
    /// Directed edges `(from, to, opposite)` of final triangles whose neighbour across the
    /// edge is not final (or is outside the half's hull).
    boundary: Vec<(u32, u32, u32)>,
}

/// The Delaunay triangulation of the distinct positions `sorted` (sorted by x, then y) built
/// as two halves in parallel and stitched, or `None` when the stitch cannot be verified.
///
/// A triangle of one half whose circumcircle lies strictly on its side of the split line holds
/// no point of the other half either, so it is Delaunay for the whole set ("final"). The rest
/// (a strip along the split, plus gaps between the hulls) is the Delaunay triangulation of the
/// points around it: the vertices of the non-final triangles and of both hulls, whose hull is
/// the whole set's. Of that small triangulation, the triangles that would not be final are
/// kept. The result is then checked exactly, before it is returned: the boundary of the union
/// of all triangles, as a chain of directed edges, must be the convex hull, and their number
/// `2 n - 2 - h`; every triangle being counter-clockwise, this makes it a triangulation of all
/// points (coverage is the winding number of the boundary: 1 inside). The edges where final
/// and stitched triangles meet are checked to be locally Delaunay, which with the others makes
/// the triangulation Delaunay (Delaunay's lemma).
fn triangulate_split(xy: &[[f64; 2]], sorted: &[u32]) -> Result<Option<Vec<[u32; 3]>>> {
    let mid = sorted.len() / 2;
    let xs = xy[sorted[mid] as usize][0];
    let (left, right) = sorted.split_at(mid);
    let (l, r) = rayon::join(|| half(xy, left, xs, true), || half(xy, right, xs, false));
    let (Some(l), Some(r)) = (l, r) else { return Ok(None) };
    let mut is_left = vec![false; xy.len()];
    for &i in left {
        is_left[i as usize] = true;
    }
    let mut seam: Vec<u32> = l.seam_points.iter().chain(&r.seam_points).copied().collect();
    seam.sort_unstable();
    seam.dedup();
    let dt = build_triangulation(xy, &seam)?;
    let stitched: Vec<[u32; 3]> = faces_of(&dt)
        .into_iter()
        .filter(|t| {
            let side = is_left[t[0] as usize];
            let one_side = t.iter().all(|&i| is_left[i as usize] == side);
            !(one_side && circle_clear_of(xy, t, xs, side))
        })
        .collect();
    let hull: Vec<(u32, u32)> = dt
        .convex_hull()
        .map(|e| {
            let e = if e.face().is_outer() { e.rev() } else { e };
            (e.from().data().id, e.to().data().id)
        })
        .collect();
    drop(dt);
    let total = l.final_triangles.len() + r.final_triangles.len() + stitched.len();
    if total + 2 + hull.len() != 2 * sorted.len() {
        return Ok(None);
    }
    // The boundary chain: directed edges that do not meet their reverse.
    let mut open: std::collections::HashMap<(u32, u32), (u32, bool)> =
        std::collections::HashMap::new();
    let stitched_edges = stitched
        .iter()
        .flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3], t[(k + 2) % 3], true)));
    let final_edges = l.boundary.iter().chain(&r.boundary).map(|&(a, b, c)| (a, b, c, false));
    for (a, b, opposite, is_stitched) in stitched_edges.chain(final_edges) {
        if let Some((other, other_stitched)) = open.remove(&(b, a)) {
            // Where a stitched and a final triangle meet, the edge must be locally Delaunay.
            if is_stitched != other_stitched && in_circle(xy, [a, b, opposite], other) {
                return Ok(None);
            }
        } else if open.insert((a, b), (opposite, is_stitched)).is_some() {
            return Ok(None); // one directed edge twice: overlapping triangles
        }
    }
    if open.len() != hull.len() || hull.iter().any(|e| !open.contains_key(e)) {
        return Ok(None);
    }
    let mut out = l.final_triangles;
    out.extend(r.final_triangles);
    out.extend(stitched);
    Ok(Some(out))
}

/// The largest number of points sharing one x, for points sorted by x.
///
/// A half made mostly of one vertical line of points is a near-collinear set, on which spade's
/// bulk load degrades towards quadratic time; such inputs (scan lines) are not split.
fn longest_equal_x_run(xy: &[[f64; 2]], sorted: &[u32]) -> usize {
    let mut best = 0;
    let mut run = 0;
    for (w, &i) in sorted.iter().enumerate() {
        run = if w > 0 && xy[i as usize][0] == xy[sorted[w - 1] as usize][0] { run + 1 } else { 1 };
        best = best.max(run);
    }
    best
}

/// Triangulates one half and sorts its triangles into final ones and the seam.
fn half(xy: &[[f64; 2]], ids: &[u32], xs: f64, left: bool) -> Option<Half> {
    // A collinear half (a scan line) would make spade's bulk load quadratic.
    check_not_collinear(xy, ids).ok()?;
    let dt = build_triangulation(xy, ids).ok()?;
    if dt.num_inner_faces() == 0 {
        return None;
    }
    let mut is_final = vec![false; dt.num_all_faces()];
    let mut final_triangles = Vec::with_capacity(dt.num_inner_faces());
    let mut seam = vec![false; dt.num_vertices()];
    for f in dt.inner_faces() {
        let v = f.vertices().map(|v| *v.data());
        let t = v.map(|v| v.id);
        if circle_clear_of_positions(&v.map(|v| [v.position.x, v.position.y]), xs, left) {
            is_final[f.fix().index()] = true;
            final_triangles.push(t);
        } else {
            for v in f.vertices() {
                seam[v.fix().index()] = true;
            }
        }
    }
    let mut boundary = Vec::new();
    for e in dt.convex_hull() {
        seam[e.from().fix().index()] = true;
        let inner = if e.face().is_outer() { e.rev() } else { e };
        if inner.face().as_inner().is_some_and(|f| is_final[f.fix().index()]) {
            let c = inner.opposite_vertex().map_or(u32::MAX, |v| v.data().id);
            boundary.push((inner.from().data().id, inner.to().data().id, c));
        }
    }
    for f in dt.inner_faces().filter(|f| !is_final[f.fix().index()]) {
        for e in f.adjacent_edges() {
            // The final triangle across the edge sees it reversed.
            let across = e.rev();
            if across.face().as_inner().is_some_and(|g| is_final[g.fix().index()]) {
                let c = across.opposite_vertex().map_or(u32::MAX, |v| v.data().id);
                boundary.push((across.from().data().id, across.to().data().id, c));
            }
        }
    }
    let seam_points =
        dt.vertices().filter(|v| seam[v.fix().index()]).map(|v| v.data().id).collect();
    Some(Half { final_triangles, seam_points, boundary })
}

/// Whether the circumcircle of triangle `t` lies strictly on one side of the line `x = xs`
/// (left of it when `left`), with a margin for the rounding of the circumcentre.
fn circle_clear_of(xy: &[[f64; 2]], t: &[u32; 3], xs: f64, left: bool) -> bool {
    circle_clear_of_positions(&t.map(|i| xy[i as usize]), xs, left)
}

/// [`circle_clear_of`] for a triangle given by its positions.
fn circle_clear_of_positions(p: &[[f64; 2]; 3], xs: f64, left: bool) -> bool {
    let [a, b, c] = *p;
    // The circumcentre relative to a, u = (nx, ny) / d (local coordinates keep it accurate);
    // squared radius |u|^2. Written without a square root: this runs for every triangle.
    let (bx, by, cx, cy) = (b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]);
    let (b2, c2) = (bx * bx + by * by, cx * cx + cy * cy);
    let inv_d = 0.5 / (bx * cy - by * cx);
    let ux = (cy * b2 - by * c2) * inv_d;
    let uy = (bx * c2 - cx * b2) * inv_d;
    let r2 = ux * ux + uy * uy;
    // Distance from the centre to the line, positive on the triangle's side.
    let gap = if left { xs - (a[0] + ux) } else { (a[0] + ux) - xs };
    let margin = 1e-9 * (xs.abs() + a[0].abs() + ux.abs() + gap.abs());
    let room = gap - margin;
    // NaN (degenerate triangles) fails the comparisons, which is the safe answer.
    room > 0.0 && r2 < room * room
}

/// Whether point `d` lies clearly inside the circumcircle of the counter-clockwise triangle
/// `t`, beyond a relative tolerance (cocircular points are not inside).
fn in_circle(xy: &[[f64; 2]], t: [u32; 3], d: u32) -> bool {
    if d == u32::MAX {
        return false;
    }
    let p = xy[d as usize];
    let [a, b, c] = t.map(|i| {
        let q = xy[i as usize];
        [q[0] - p[0], q[1] - p[1]]
    });
    let (a2, b2, c2) =
        (a[0] * a[0] + a[1] * a[1], b[0] * b[0] + b[1] * b[1], c[0] * c[0] + c[1] * c[1]);
    let terms = [
        a[0] * (b[1] * c2 - b2 * c[1]),
        -a[1] * (b[0] * c2 - b2 * c[0]),
        a2 * (b[0] * c[1] - b[1] * c[0]),
    ];
    let det: f64 = terms.iter().sum();
    let scale = (a[0].abs() + a[1].abs()) * (b[0].abs() + b[1].abs()) * (c2 + b2 + a2);
    det > 1e-10 * scale
}

/// Fails with `Error::Degenerate` unless the points `xy[i]`, `i` in `ids`, hold 3 positions
/// that are not collinear beyond rounding.
///
/// Collinearity is judged against the line through the first point and the point farthest
/// from it, with the error bound of a floating-point orientation test (Shewchuk, "Adaptive
/// precision floating-point arithmetic and fast robust geometric predicates", 1997: 3.3e-16
/// times the magnitude of the two products, here 1e-15 for margin): points within it of the
/// line count as on it.
fn check_not_collinear(xy: &[[f64; 2]], ids: &[u32]) -> Result<()> {
    let a = xy[ids[0] as usize];
    let sq = |p: &[f64; 2]| (p[0] - a[0]).powi(2) + (p[1] - a[1]).powi(2);
    let far = ids
        .par_iter()
        .map(|&i| (sq(&xy[i as usize]), std::cmp::Reverse(i)))
        .max_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    let b = match far {
        Some((d, std::cmp::Reverse(i))) if d > 0.0 => xy[i as usize],
        _ => {
            return Err(Error::Degenerate {
                arg: "points",
                reason: "all points have the same x-y, so there is no triangle".into(),
            })
        }
    };
    let (ux, uy) = (b[0] - a[0], b[1] - a[1]);
    let off_line = ids.par_iter().any(|&i| {
        let p = xy[i as usize];
        let (l, r) = (ux * (p[1] - a[1]), uy * (p[0] - a[0]));
        (l - r).abs() > 1e-15 * (l.abs() + r.abs())
    });
    if off_line {
        Ok(())
    } else {
        Err(Error::Degenerate {
            arg: "points",
            reason: "all x-y positions are collinear (to rounding), so there is no triangle".into(),
        })
    }
}

/// For each point, the index of the first point with exactly the same x-y; and those first
/// points sorted by (x, y).
fn merge_exact(xy: &[[f64; 2]]) -> (Vec<u32>, Vec<u32>) {
    // Sorting the keys themselves, not indices into `xy`, keeps the sort cache-friendly.
    let mut keyed: Vec<(f64, f64, u32)> =
        xy.par_iter().enumerate().map(|(i, p)| (p[0], p[1], i as u32)).collect();
    keyed.par_sort_unstable_by(|a, b| {
        a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2))
    });
    let mut rep = vec![0u32; xy.len()];
    let mut sorted_reps = Vec::with_capacity(xy.len());
    let mut first = 0u32;
    for (w, &(x, y, i)) in keyed.iter().enumerate() {
        if w == 0 || x != keyed[w - 1].0 || y != keyed[w - 1].1 {
            first = i;
            sorted_reps.push(i);
        }
        rep[i as usize] = first;
    }
    (rep, sorted_reps)
}

/// For each point in input order, the closest earlier kept point within `tol` on x-y (the
/// lowest index on ties), or itself, which is then kept.
fn merge_within(xy: &[[f64; 2]], tol: f64) -> Result<Vec<u32>> {
    let inv = 1.0 / tol;
    const LIMIT: f64 = 4_503_599_627_370_496.0; // 2^52: beyond, the cells are meaningless
    if !inv.is_finite() || xy.iter().flatten().any(|c| (c * inv).abs() >= LIMIT) {
        return Err(Error::InvalidParameter {
            arg: "merge_distance",
            value: tol,
            expected: "large enough that |coordinate / merge_distance| < 2^52",
        });
    }
    let cell = |p: &[f64; 2]| ((p[0] * inv).floor() as i64, (p[1] * inv).floor() as i64);
    let mut grid: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
    let mut rep = vec![0u32; xy.len()];
    let tol_sq = tol * tol;
    for (i, p) in xy.iter().enumerate() {
        let (cx, cy) = cell(p);
        let mut best: Option<(f64, u32)> = None;
        for gx in cx - 1..=cx + 1 {
            for gy in cy - 1..=cy + 1 {
                let Some(list) = grid.get(&(gx, gy)) else { continue };
                for &j in list {
                    let q = xy[j as usize];
                    let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    let better = match best {
                        None => true,
                        Some((bd, bj)) => d < bd || (d == bd && j < bj),
                    };
                    if d <= tol_sq && better {
                        best = Some((d, j));
                    }
                }
            }
        }
        match best {
            Some((_, j)) => rep[i] = j,
            None => {
                rep[i] = i as u32;
                grid.entry((cx, cy)).or_default().push(i as u32);
            }
        }
    }
    Ok(rep)
}

/// The position of each vertex: the representative's x-y, and its z or the group's mean z.
fn vertex_positions(
    points: &[Point3],
    xy: &[[f64; 2]],
    reps: &[u32],
    vertex_of_input: &[u32],
    policy: DuplicatePolicy,
) -> Vec<Point3> {
    let mut vertices: Vec<Point3> = reps
        .iter()
        .map(|&i| {
            let [x, y] = xy[i as usize];
            [x, y, points[i as usize][2]]
        })
        .collect();
    if policy == DuplicatePolicy::Mean && reps.len() < points.len() {
        // Sums of offsets from the representative's z, in input order: deterministic and
        // precise far from the origin.
        let mut sums = vec![(0.0f64, 0u32); reps.len()];
        for (p, &v) in points.iter().zip(vertex_of_input) {
            let s = &mut sums[v as usize];
            s.0 += p[2] - vertices[v as usize][2];
            s.1 += 1;
        }
        for (vert, (s, n)) in vertices.iter_mut().zip(sums) {
            vert[2] += s / n as f64;
        }
    }
    vertices
}

fn sub(a: &Point3, b: &Point3) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_terrain(n: usize, seed: u64) -> Vec<Point3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let (x, y): (f64, f64) = (rng.random(), rng.random());
                [x, y, (6.0 * x).sin() * (4.0 * y).cos() * 0.1]
            })
            .collect()
    }

    fn orient2d(a: &Point3, b: &Point3, c: &Point3) -> f64 {
        (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    }

    /// Whether `p` is strictly inside the circumcircle of the ccw triangle (a, b, c), with a
    /// relative tolerance.
    fn in_circle(a: &Point3, b: &Point3, c: &Point3, p: &Point3) -> f64 {
        let (adx, ady) = (a[0] - p[0], a[1] - p[1]);
        let (bdx, bdy) = (b[0] - p[0], b[1] - p[1]);
        let (cdx, cdy) = (c[0] - p[0], c[1] - p[1]);
        let ad = adx * adx + ady * ady;
        let bd = bdx * bdx + bdy * bdy;
        let cd = cdx * cdx + cdy * cdy;
        adx * (bdy * cd - bd * cdy) - ady * (bdx * cd - bd * cdx) + ad * (bdx * cdy - bdy * cdx)
    }

    #[test]
    fn grid_triangulation_has_the_expected_counts_and_orientation() {
        let (nx, ny) = (20, 15);
        let mut pts = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                pts.push([i as f64 * 0.5, j as f64 * 0.5, (i + j) as f64 * 0.01]);
            }
        }
        let r = delaunay_2_5d(&pts, &DelaunaySettings::default(), Some(2)).unwrap();
        // A triangulated (nx x ny) grid has 2 (nx - 1)(ny - 1) triangles.
        assert_eq!(r.mesh.triangles.len(), 2 * (nx - 1) * (ny - 1));
        assert_eq!(r.mesh.vertices, pts);
        assert_eq!(r.vertex_of_input, (0..pts.len() as u32).collect::<Vec<_>>());
        let area_xy: f64 = r
            .mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| pts[i as usize]);
                let o = orient2d(&a, &b, &c);
                assert!(o > 0.0, "triangle {t:?} is not counter-clockwise");
                0.5 * o
            })
            .sum();
        assert!((area_xy - 9.5 * 7.0).abs() < 1e-9);
        // Each cell's two triangles are half-cells: every edge is a side or a diagonal.
        for t in &r.mesh.triangles {
            for k in 0..3 {
                let (p, q) = (pts[t[k] as usize], pts[t[(k + 1) % 3] as usize]);
                let l = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                assert!((l - 0.5).abs() < 1e-12 || (l - 0.5 * 2f64.sqrt()).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn random_points_have_empty_circumcircles() {
        let pts = random_terrain(3000, 1);
        let r = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
        // Euler: a triangulation of n points with h on the hull has 2n - 2 - h triangles.
        assert!(r.mesh.triangles.len() > 2 * 3000 - 2 - 200);
        let v = &r.mesh.vertices;
        for t in r.mesh.triangles.iter().step_by(7) {
            let [a, b, c] = t.map(|i| v[i as usize]);
            for (i, p) in v.iter().enumerate() {
                if t.contains(&(i as u32)) {
                    continue;
                }
                assert!(in_circle(&a, &b, &c, p) <= 1e-12, "point {i} inside circle of {t:?}");
            }
        }
    }

    #[test]
    fn duplicates_are_merged_first_or_mean() {
        let mut pts = random_terrain(500, 2);
        pts.push([pts[10][0], pts[10][1], 5.0]);
        pts.push([pts[10][0], pts[10][1], 7.0]);
        pts.push([pts[3][0], pts[3][1], -1.0]);
        let first = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
        assert_eq!(first.duplicates_merged, 3);
        assert_eq!(first.mesh.vertices.len(), 500);
        assert_eq!(&first.vertex_of_input[500..], &[10, 10, 3]);
        assert_eq!(first.mesh.vertices[10], pts[10]);
        let settings = DelaunaySettings { duplicates: DuplicatePolicy::Mean, ..Default::default() };
        let mean = delaunay_2_5d(&pts, &settings, None).unwrap();
        assert!((mean.mesh.vertices[10][2] - (pts[10][2] + 12.0) / 3.0).abs() < 1e-12);
        assert!((mean.mesh.vertices[3][2] - (pts[3][2] - 1.0) / 2.0).abs() < 1e-12);
        assert_eq!(mean.mesh.triangles, first.mesh.triangles);
        // -0.0 and 0.0 are the same x.
        let signed = [[0.0, 0.0, 0.0], [-0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let r = delaunay_2_5d(&signed, &DelaunaySettings::default(), None).unwrap();
        assert_eq!(r.duplicates_merged, 1);
    }

    #[test]
    fn heavily_quantised_input_maps_every_point_to_its_vertex() {
        // Range data quantised to a 1 cm grid: most points share their x-y with others.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pts: Vec<Point3> = (0..40_000)
            .map(|_| {
                let (x, y): (f64, f64) = (rng.random(), rng.random());
                [(x * 50.0).floor() / 100.0, (y * 50.0).floor() / 100.0, rng.random()]
            })
            .collect();
        let r = delaunay_2_5d(&pts, &DelaunaySettings::default(), Some(2)).unwrap();
        assert_eq!(r.mesh.vertices.len(), 2500);
        assert_eq!(r.duplicates_merged, 40_000 - 2500);
        for (p, &v) in pts.iter().zip(&r.vertex_of_input) {
            let q = r.mesh.vertices[v as usize];
            assert_eq!((p[0], p[1]), (q[0], q[1]));
        }
        // Each vertex is its group's first point.
        let mut seen = vec![false; 2500];
        for (p, &v) in pts.iter().zip(&r.vertex_of_input) {
            if !seen[v as usize] {
                seen[v as usize] = true;
                assert_eq!(r.mesh.vertices[v as usize][2], p[2]);
            }
        }
        assert_eq!(r.mesh.triangles.len(), 2 * 49 * 49);
        assert!(
            (r.mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| r.mesh.vertices[i as usize]);
                    orient2d(&a, &b, &c)
                })
                .sum::<f64>()
                - 2.0 * 0.49 * 0.49)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn nearly_collinear_points_are_degenerate() {
        // Off the line by far less than rounding: collinear for every practical purpose.
        let pts: Vec<Point3> = (0..1000)
            .map(|i| {
                let x = i as f64 * 0.37;
                [x, 3.0 * x + if i == 500 { 1e-300 } else { 0.0 }, 0.0]
            })
            .collect();
        assert!(matches!(
            delaunay_2_5d(&pts, &DelaunaySettings::default(), None),
            Err(Error::Degenerate { arg: "points", .. })
        ));
        // Merging can leave too few positions even when the input had enough.
        let near = [[0.0, 0.0, 0.0], [1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [5.0, 5.0, 0.0]];
        let s = DelaunaySettings { merge_distance: 1e-3, ..Default::default() };
        assert!(matches!(delaunay_2_5d(&near, &s, None), Err(Error::Degenerate { .. })));
    }

    /// The split-and-stitch triangulation of `pts`, checked against the one-piece one: the same
    /// triangle set where the Delaunay triangulation is unique, else a valid Delaunay one.
    fn check_split(pts: &[Point3], unique: bool) -> bool {
        let xy: Vec<[f64; 2]> = pts.iter().map(|p| [p[0], p[1]]).collect();
        let (_, sorted) = merge_exact(&xy);
        let Some(split) = triangulate_split(&xy, &sorted).unwrap() else { return false };
        let one: Vec<u32> = (0..xy.len() as u32).collect();
        let whole = faces_of(&build_triangulation(&xy, &one).unwrap());
        let canon = |t: &[[u32; 3]]| {
            let mut v: Vec<[u32; 3]> = t
                .iter()
                .map(|t| {
                    let k = (0..3).min_by_key(|&k| t[k]).unwrap();
                    [t[k], t[(k + 1) % 3], t[(k + 2) % 3]]
                })
                .collect();
            v.sort_unstable();
            v
        };
        assert_eq!(split.len(), whole.len());
        if unique {
            assert_eq!(canon(&split), canon(&whole));
        }
        for t in &split {
            let [a, b, c] = t.map(|i| pts[i as usize]);
            assert!(orient2d(&a, &b, &c) > 0.0);
        }
        // Empty circumcircles, against every point, for a sample of triangles.
        let scale = pts.iter().map(|p| p[0].abs().max(p[1].abs())).fold(0.0, f64::max);
        for t in split.iter().step_by(11) {
            let [a, b, c] = t.map(|i| pts[i as usize]);
            for (i, p) in pts.iter().enumerate() {
                if !t.contains(&(i as u32)) {
                    assert!(in_circle(&a, &b, &c, p) <= 1e-9 * scale.powi(4), "{t:?} {i}");
                }
            }
        }
        true
    }

    #[test]
    fn split_triangulation_matches_the_one_piece_one() {
        assert!(check_split(&random_terrain(6000, 21), true));
        // Clusters far apart: the stitch spans a wide gap between the two hulls.
        let mut clusters = random_terrain(3000, 22);
        for p in clusters.iter_mut().skip(1500) {
            p[0] += 7.0;
            p[1] += 3.0;
        }
        assert!(check_split(&clusters, true));
        // A thin strip: most triangles touch the hull.
        let strip: Vec<Point3> =
            random_terrain(4000, 23).iter().map(|p| [p[0] * 50.0, p[1], 0.0]).collect();
        assert!(check_split(&strip, true));
    }

    #[test]
    fn split_triangulation_of_grids_and_shared_x_is_delaunay() {
        // Cocircular grid cells: the Delaunay triangulation is not unique.
        let grid: Vec<Point3> =
            (0..3600).map(|i| [(i % 60) as f64 * 0.5, (i / 60) as f64 * 0.5, 0.0]).collect();
        assert!(check_split(&grid, false));
        // Scan lines: many points share the split's x.
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        let lines: Vec<Point3> =
            (0..4000).map(|i| [(i % 8) as f64, rng.random::<f64>() * 8.0, 0.0]).collect();
        assert!(check_split(&lines, true));
    }

    #[test]
    fn large_inputs_take_the_split_path_and_agree() {
        let mut pts = random_terrain(SPLIT_MIN_POINTS + 50_000, 25);
        // Quantise a quarter of them onto a coarse grid: duplicates across the split too.
        for p in pts.iter_mut().step_by(4) {
            p[0] = (p[0] * 300.0).round() / 300.0;
            p[1] = (p[1] * 300.0).round() / 300.0;
        }
        let r = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
        let xy: Vec<[f64; 2]> = pts.iter().map(|p| [p[0], p[1]]).collect();
        let (_, sorted) = merge_exact(&xy);
        assert!(triangulate_split(&xy, &sorted).unwrap().is_some());
        let whole = faces_of(&build_triangulation(&xy, &sorted).unwrap());
        let canon = |t: &mut Vec<[u32; 3]>| {
            for t in t.iter_mut() {
                let k = (0..3).min_by_key(|&k| t[k]).unwrap();
                *t = [t[k], t[(k + 1) % 3], t[(k + 2) % 3]];
            }
            t.sort_unstable();
        };
        let mut whole: Vec<[u32; 3]> =
            whole.iter().map(|t| t.map(|i| r.vertex_of_input[i as usize])).collect();
        let mut got = r.mesh.triangles.clone();
        canon(&mut whole);
        canon(&mut got);
        // The quantised points sit on a grid: cocircular quadruples there may be split either
        // way, so compare counts and all triangles off the grid.
        assert_eq!(got.len(), whole.len());
        let same = got.iter().filter(|t| whole.binary_search(t).is_ok()).count();
        assert!(same as f64 > 0.999 * got.len() as f64, "{same} of {}", got.len());
    }

    #[test]
    fn scan_lines_are_not_split() {
        // Two vertical lines of points: a half would be nearly collinear, which spade's bulk
        // load handles in quadratic time, so the split is skipped.
        let mut rng = ChaCha8Rng::seed_from_u64(26);
        let xy: Vec<[f64; 2]> = (0..1000).map(|i| [(i % 2) as f64, rng.random::<f64>()]).collect();
        let (_, sorted) = merge_exact(&xy);
        assert_eq!(longest_equal_x_run(&xy, &sorted), 500);
        let grid: Vec<[f64; 2]> =
            (0..10_000).map(|i| [(i % 100) as f64, (i / 100) as f64]).collect();
        let (_, sorted) = merge_exact(&grid);
        assert_eq!(longest_equal_x_run(&grid, &sorted), 100);
    }

    #[test]
    fn merge_distance_merges_near_duplicates() {
        let pts = [
            [0.0, 0.0, 1.0],
            [1e-4, 0.0, 3.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [1.0 + 2e-4, 1.0, 0.0],
        ];
        let settings = DelaunaySettings {
            merge_distance: 1e-3,
            duplicates: DuplicatePolicy::Mean,
            ..Default::default()
        };
        let r = delaunay_2_5d(&pts, &settings, None).unwrap();
        assert_eq!(r.duplicates_merged, 2);
        assert_eq!(r.vertex_of_input, vec![0, 0, 1, 2, 3, 3]);
        assert_eq!(r.mesh.vertices[0], [0.0, 0.0, 2.0]);
        assert_eq!(r.mesh.triangles.len(), 2);
        let exact = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
        assert_eq!(exact.duplicates_merged, 0);
    }

    #[test]
    fn max_edge_length_opens_holes() {
        // A grid of spacing 1 with the centre cells removed: the hole's triangles have edges
        // longer than 1.5 on x-y.
        let mut pts = Vec::new();
        for j in 0..10 {
            for i in 0..10 {
                if !(3..=6).contains(&i) || !(3..=6).contains(&j) {
                    pts.push([i as f64, j as f64, 0.0]);
                }
            }
        }
        let all = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
        let settings = DelaunaySettings { max_edge_length: Some(1.5), ..Default::default() };
        let open = delaunay_2_5d(&pts, &settings, None).unwrap();
        assert!((all.mesh.area() - 81.0).abs() < 1e-9);
        // The hole spans the 5 x 5 cells between rows and columns 2 and 7, less the four
        // corner half-cells (legs 1, hypotenuse 1.41), which are Delaunay and short enough.
        assert!(
            (open.mesh.area() - (81.0 - 25.0 + 4.0 * 0.5)).abs() < 1e-9,
            "{}",
            open.mesh.area()
        );
        assert_eq!(open.triangles_dropped, all.mesh.triangles.len() - open.mesh.triangles.len());
        assert_eq!(open.mesh.vertices.len(), pts.len());
        // In 3D, a step in z also counts.
        let stepped: Vec<Point3> = (0..4)
            .flat_map(|j| (0..4).map(move |i| [i as f64, j as f64, if i >= 2 { 5.0 } else { 0.0 }]))
            .collect();
        let settings = DelaunaySettings {
            max_edge_length: Some(1.5),
            edge_metric: EdgeMetric::Xyz,
            ..Default::default()
        };
        let r = delaunay_2_5d(&stepped, &settings, None).unwrap();
        assert!((r.mesh.area() - 6.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let degenerate = |pts: &[Point3]| {
            matches!(
                delaunay_2_5d(pts, &DelaunaySettings::default(), None),
                Err(Error::Degenerate { arg: "points", .. })
            )
        };
        assert!(degenerate(&[[1.0, 2.0, 0.0]; 10]));
        assert!(degenerate(&[[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 5.0], [1.0, 1.0, 2.0]]));
        let line: Vec<Point3> = (0..50).map(|i| [i as f64, 2.0 * i as f64 + 1.0, 0.0]).collect();
        assert!(degenerate(&line));
        assert!(degenerate(&[[0.0, 0.0, 0.0], [1e61, 0.0, 0.0], [0.0, 1.0, 0.0]]));
        assert!(matches!(
            delaunay_2_5d(&[[0.0; 3], [1.0; 3]], &DelaunaySettings::default(), None),
            Err(Error::TooFewPoints { arg: "points", .. })
        ));
        let ok = random_terrain(10, 3);
        for bad in [0.0, -1.0, f64::NAN] {
            let s = DelaunaySettings { max_edge_length: Some(bad), ..Default::default() };
            assert!(matches!(
                delaunay_2_5d(&ok, &s, None),
                Err(Error::InvalidParameter { arg: "max_edge_length", .. })
            ));
        }
        let s = DelaunaySettings { merge_distance: -1.0, ..Default::default() };
        assert!(matches!(
            delaunay_2_5d(&ok, &s, None),
            Err(Error::InvalidParameter { arg: "merge_distance", .. })
        ));
    }

    #[test]
    fn tiny_coordinates_are_triangulated() {
        let pts = [[1e-50, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let r = delaunay_2_5d(&pts, &DelaunaySettings::default(), None).unwrap();
        assert_eq!(r.mesh.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn result_does_not_depend_on_thread_count() {
        let pts = random_terrain(20_000, 4);
        let s = DelaunaySettings { max_edge_length: Some(0.02), ..Default::default() };
        let a = delaunay_2_5d(&pts, &s, Some(1)).unwrap();
        let b = delaunay_2_5d(&pts, &s, Some(2)).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn mesh_validation() {
        assert!(matches!(
            TriangleMesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 3]]),
            Err(Error::IndexOutOfRange { arg: "triangles", index: 3, len: 3 })
        ));
        assert!(matches!(
            TriangleMesh::new(vec![[0.0, f64::INFINITY, 0.0]], vec![]),
            Err(Error::NonFinite { arg: "vertices", index: 0 })
        ));
        assert!(TriangleMesh::new(vec![[0.0; 3]; 3], vec![[0, 0, 0]]).is_ok());
    }
}
