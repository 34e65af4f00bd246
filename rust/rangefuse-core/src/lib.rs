//! rangefuse-core: the kernels of rangefuse, in pure Rust.
//!
//! Nearest-neighbour search, normals, ICP, the PCA principal frame, 2.5D Delaunay meshing,
//! point-to-mesh distance and point-cloud filters, each parallel with rayon in a pool the call
//! owns. Point sets are slices of `[x, y, z]` in `f64`; transforms are rigid and named for the
//! frames they map between (`t_target_source` maps source points into the target frame).
#![forbid(unsafe_code)]

pub mod depth;
pub mod elevation;
pub mod error;
mod fastmath;
pub mod filter;
pub mod fpfh;
pub mod global;
pub mod grid;
pub mod icp;
pub mod kinect_stream;
pub mod lzf;
pub mod mesh;
pub mod mesh_distance;
pub mod nn;
pub mod normals;
pub mod pca;
pub mod points;
pub mod pool;
pub mod ptx;
pub mod raster;
pub mod render;
pub mod segment;
pub mod surface_fit;
pub mod transform;
pub mod window;

pub use elevation::{register_elevation, ElevationImage, ElevationMatch, ElevationSettings};
pub use error::{Error, Result};
pub use filter::{remove_statistical_outliers, voxel_downsample, OutlierMask, VoxelDownsample};
pub use fpfh::{fpfh, Fpfh, FPFH_DIM};
pub use global::{
    default_voxel_size, median_spacing, register, GlobalMethod, RegisterResult, RegisterSettings,
};
pub use icp::{
    icp, IcpMethod, IcpResult, IcpSettings, IterationStats, PyramidLevel, RobustKernel, StopReason,
};
pub use lzf::lzf_decompress;
pub use mesh::{
    delaunay_2_5d, Delaunay25d, DelaunaySettings, DuplicatePolicy, EdgeMetric, TriangleMesh,
};
pub use mesh_distance::{mesh_distance, MeshDistances, MeshIndex};
pub use nn::{knn, radius_search, KdTree, KnnResult, NearestNeighbors, Neighbor, RadiusResult};
pub use normals::{estimate_normals, local_covariances, SurfaceNormals};
pub use pca::{pca_align, principal_frame, PrincipalFrame};
pub use points::Point3;
pub use pool::run_in_pool;
