"""Type stubs of the compiled module `rangefuse._core` (private: import from `rangefuse`)."""

import os
from typing import Any, Optional, Tuple, final

import numpy as np
import numpy.typing as npt

__version__: str
__all__ = [
    "__version__",
    "KdTree",
    "icp",
    "estimate_normals",
    "local_covariances",
    "fpfh",
    "register",
    "principal_frame",
    "pca_align",
    "delaunay_2_5d",
    "MeshIndex",
    "voxel_downsample",
    "remove_statistical_outliers",
    "fit_surface",
    "apply_transform",
    "grid_cells",
    "depth_to_points_f32",
    "depth_to_points_f64",
    "depth_to_points_u16",
    "project_points",
]

_F64 = npt.NDArray[np.float64]
_U32 = npt.NDArray[np.uint32]

# --- nearest neighbours (rust/rangefuse-py/src/nn.rs) ---
@final
class KdTree:
    def __new__(cls, points: _F64) -> KdTree: ...
    def __len__(self) -> int: ...
    @property
    def points(self) -> _F64: ...
    def knn(
        self, queries: _F64, k: int, num_threads: Optional[int] = None
    ) -> Tuple[_F64, npt.NDArray[np.uint32]]: ...
    def radius(
        self,
        queries: _F64,
        radius: float,
        max_neighbors: Optional[int] = None,
        num_threads: Optional[int] = None,
    ) -> Tuple[npt.NDArray[np.int64], _F64, npt.NDArray[np.uint32]]: ...

# --- registration (rust/rangefuse-py/src/registration.rs) ---
def icp(
    source: _F64,
    target: _F64,
    method: str,
    max_correspondence_distance: float,
    max_iterations: int,
    init: Optional[_F64],
    robust_kernel: str,
    robust_scale: Optional[float],
    voxel_sizes: Optional[list[float]],
    level_distances: Optional[list[float]],
    relative_rmse: float,
    relative_rotation: float,
    relative_translation: float,
    target_normals: Optional[_F64],
    normal_neighbors: int,
    num_threads: Optional[int],
) -> dict[str, object]: ...
def estimate_normals(
    points: _F64, k: int, viewpoint: Tuple[float, float, float], num_threads: Optional[int] = None
) -> Tuple[_F64, _F64]: ...
def local_covariances(points: _F64, k: int, num_threads: Optional[int] = None) -> _F64: ...

# --- FPFH and global registration (rust/rangefuse-py/src/global.rs) ---
def fpfh(
    points: _F64,
    normals: _F64,
    radius: float,
    max_neighbors: Optional[int] = None,
    num_threads: Optional[int] = None,
) -> npt.NDArray[np.float32]: ...
def register(
    source: _F64,
    target: _F64,
    voxel_size: Optional[float],
    feature_radius_factor: float,
    max_feature_neighbors: Optional[int],
    mutual_filter: bool,
    ratio: float,
    ransac_distance_factor: float,
    max_hypotheses: int,
    confidence: float,
    max_ambiguity: float,
    min_conditioning: float,
    icp_distance_factor: float,
    fine_distance_factor: float,
    icp_max_iterations: int,
    min_fitness: float,
    source_viewpoint: Optional[Tuple[float, float, float]],
    target_viewpoint: Optional[Tuple[float, float, float]],
    normal_neighbors: int,
    seed: int,
    num_threads: Optional[int],
) -> dict[str, object]: ...

# --- geometry (rust/rangefuse-py/src/geometry.rs) ---

def principal_frame(points: _F64) -> Tuple[_F64, _F64, _F64, _F64]: ...
def pca_align(
    source: _F64, target: _F64, num_threads: Optional[int] = None
) -> Tuple[_F64, _F64, int]: ...
def delaunay_2_5d(
    points: _F64,
    max_edge_length: Optional[float],
    edge_metric: str,
    duplicates: str,
    merge_distance: float,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, _U32, _U32, int, int]: ...

@final
class MeshIndex:
    def __new__(cls, vertices: _F64, triangles: _U32) -> MeshIndex: ...
    def distances(
        self, points: _F64, vertical: bool = False, num_threads: Optional[int] = None
    ) -> Tuple[_F64, _F64, _F64, _U32, Optional[_F64]]: ...

def voxel_downsample(
    points: _F64, voxel_size: float, num_threads: Optional[int] = None
) -> Tuple[_F64, _U32, _U32]: ...
def remove_statistical_outliers(
    points: _F64, k: int, std_ratio: float, num_threads: Optional[int] = None
) -> Tuple[npt.NDArray[np.bool_], _F64, float]: ...
def fit_surface(
    points: _F64,
    weights: _F64,
    k: int,
    noise_sigma: Optional[float] = None,
    iterations: int = 3,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, _F64, _F64, npt.NDArray[np.bool_], float]: ...
def apply_transform(points: _F64, t: _F64, num_threads: Optional[int] = None) -> _F64: ...
def grid_cells(
    points: _F64,
    t: Optional[_F64],
    origin_x: float,
    origin_y: float,
    cell: float,
    rows: int,
    cols: int,
    num_threads: Optional[int] = None,
) -> npt.NDArray[np.int64]: ...

# --- depth (rust/rangefuse-py/src/depth.rs) ---
def depth_to_points_f32(
    depth: npt.NDArray[np.float32],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    depth_scale: float = 1.0,
    min_depth: float = 0.0,
    max_depth: float = ...,
    stride: int = 1,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, npt.NDArray[np.uint32]]: ...
def depth_to_points_f64(
    depth: _F64,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    depth_scale: float = 1.0,
    min_depth: float = 0.0,
    max_depth: float = ...,
    stride: int = 1,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, npt.NDArray[np.uint32]]: ...
def depth_to_points_u16(
    depth: npt.NDArray[np.uint16],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    depth_scale: float = 1.0,
    min_depth: float = 0.0,
    max_depth: float = ...,
    stride: int = 1,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, npt.NDArray[np.uint32]]: ...
def project_points(
    points: _F64, fx: float, fy: float, cx: float, cy: float, num_threads: Optional[int] = None
) -> _F64: ...

# --- capture (rust/rangefuse-py/src/capture.rs) ---
from typing import Dict, List, Sequence  # noqa: E402

__all__ += ["KinectStreamAssembler", "unpack_kinect_depth", "pack_kinect_depth", "lzf_decompress"]

@final
class KinectStreamAssembler:
    def __new__(
        cls, stream: str, frame_len: int, payload_len: Optional[int] = None
    ) -> KinectStreamAssembler: ...
    @property
    def frame_len(self) -> int: ...
    def push(self, packet: bytes) -> Optional[Tuple[bytes, int]]: ...
    def push_slots(
        self, buffer: bytes, slot_len: int, lengths: Sequence[int]
    ) -> List[Tuple[bytes, int]]: ...
    def stats(self) -> Dict[str, int]: ...

def unpack_kinect_depth(
    data: bytes, width: int, height: int, bits: int
) -> npt.NDArray[np.uint16]: ...
def pack_kinect_depth(values: npt.NDArray[np.uint16], bits: int) -> bytes: ...
def lzf_decompress(data: bytes, out_len: int) -> bytes: ...

# --- coreg (rust/rangefuse-py/src/coreg.rs) ---
from typing import Union  # noqa: E402

__all__ += ["synthetic_depth", "mesh_depth", "FrameStack"]

def synthetic_depth(
    points: Union[_F64, npt.NDArray[np.float32]],
    t_device_reference: _F64,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    distortion: Sequence[float],
    nearest: bool = False,
    front_tolerance: Optional[float] = None,
    min_depth: float = 0.0,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, _U32, _F64]: ...
def mesh_depth(
    vertices: _F64,
    triangles: npt.NDArray[np.uint32],
    t_camera_mesh: _F64,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    min_depth: float = 1e-6,
    num_threads: Optional[int] = None,
) -> _F64: ...

@final
class FrameStack:
    def __new__(cls, width: int, height: int, num_threads: Optional[int] = None) -> FrameStack: ...
    @property
    def shape(self) -> Tuple[int, int]: ...
    @property
    def frames(self) -> int: ...
    def push_u16(self, frame: npt.NDArray[np.uint16], depth_scale: float) -> None: ...
    def push_f32(self, frame: npt.NDArray[np.float32], depth_scale: float) -> None: ...
    def push_f64(self, frame: _F64, depth_scale: float) -> None: ...
    def statistics(self, min_count: int) -> Tuple[_U32, _F64, _F64]: ...

# --- segment (rust/rangefuse-py/src/segment.rs) ---
__all__ += ["SegmentFrame", "segment_nearest"]

@final
class SegmentFrame:
    def __new__(
        cls,
        features: npt.NDArray[np.float32],
        mask: npt.NDArray[np.uint8],
        width: int,
        coupling_scale: Optional[npt.NDArray[np.float32]] = None,
    ) -> SegmentFrame: ...
    def sweep(
        self,
        gb: npt.NDArray[np.float32],
        gb2: npt.NDArray[np.float32],
        memberships: npt.NDArray[np.float32],
        coupling: npt.NDArray[np.float32],
        terms: dict[str, object],
        biased: Sequence[bool],
        lam: float,
        num_threads: Optional[int] = None,
    ) -> Tuple[npt.NDArray[np.float32], float, float, float, _F64, int]: ...
    def stats(
        self,
        gb: npt.NDArray[np.float32],
        gb2: npt.NDArray[np.float32],
        memberships: npt.NDArray[np.float32],
        biased: Sequence[bool],
        diagonal: bool,
        num_threads: Optional[int] = None,
    ) -> _F64: ...
    def bias_terms(
        self,
        memberships: npt.NDArray[np.float32],
        terms: dict[str, object],
        biased: Sequence[bool],
        factor: int,
        num_threads: Optional[int] = None,
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...

def segment_nearest(
    points: npt.NDArray[np.float32],
    mask: npt.NDArray[np.uint8],
    centres: _F64,
    num_threads: Optional[int] = None,
) -> npt.NDArray[np.int32]: ...

# --- window (rust/rangefuse-py/src/window.rs) ---
__all__ += ["grid_mesh", "window_normal_equations", "window_refine"]

def grid_mesh(
    points: _F64, grid: npt.NDArray[np.int64], max_edge: float
) -> npt.NDArray[np.uint32]: ...
def window_normal_equations(
    model: _F64,
    depth: _F64,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    gate: float,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, _F64, int, float]: ...
def window_refine(
    points: _F64,
    grid: npt.NDArray[np.int64],
    max_edge: float,
    t_camera_mesh: _F64,
    depth: _F64,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    window_px: int,
    gate: float,
    max_steps: int,
    num_threads: Optional[int] = None,
) -> Tuple[_F64, str, int, int, float]: ...

# --- ptx (rust/rangefuse-py/src/ptx.rs) ---
__all__ += ["read_ptx", "ptx_headers", "orient_grid"]

def read_ptx(
    path: Union[str, "os.PathLike[str]"], scan: int = 0, num_threads: Optional[int] = None
) -> Tuple[
    Dict[str, Any],
    _F64,
    npt.NDArray[np.float32],
    Optional[npt.NDArray[np.uint8]],
    List[Dict[str, Any]],
]: ...
def ptx_headers(path: Union[str, "os.PathLike[str]"]) -> List[Dict[str, Any]]: ...
def orient_grid(
    data: npt.NDArray[np.uint8],
    a: int,
    b: int,
    cell_bytes: int,
    elevation_axis: int,
    rows_flipped: bool,
    columns_flipped: bool,
    num_threads: Optional[int] = None,
) -> npt.NDArray[np.uint8]: ...

# --- elevation (rust/rangefuse-py/src/elevation.rs) ---
__all__ += ["register_elevation"]

def register_elevation(
    fixed: _F64,
    moving: _F64,
    coarse_cell: float = 0.02,
    coarse_yaw_step_deg: float = 3.0,
    levels: List[Tuple[float, float]] = ...,
    hypotheses: int = 4,
    min_overlap: float = 0.3,
    num_threads: Optional[int] = None,
) -> _F64: ...
