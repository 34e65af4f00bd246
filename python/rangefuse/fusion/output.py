"""The outputs of a fusion run: the mesh, the fused cloud, the figures and report.json."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Union

import numpy as np

from ..geometry import apply_transform

if TYPE_CHECKING:  # pragma: no cover
    from .result import FusionResult


def write_outputs(
    result: FusionResult, out_dir: Union[str, Path], *, report: Optional[Any] = None
) -> Dict[str, Path]:
    """Write mesh.ply, mesh.obj, fused.ply, the figures and report.json into ``out_dir``.

    The mesh and the cloud are in :attr:`FusionResult.output_units` (the Kinect input's by
    default: mm in, mm out), which their headers say (:func:`header_comments`); the cloud's
    per-point uncertainty is ``sigma_<units>`` in them too. Every file is written atomically;
    report.json comes last, so its presence means the run's outputs are complete.

    Parameters
    ----------
    result : FusionResult
    out_dir : str or Path
        Created if needed.
    report : Report, optional
        The report to complete and write (default: ``result.report()``).

    Returns
    -------
    dict of str -> Path
        The paths written, by name.
    """
    from ..io import unit_scale, write_mesh, write_points

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = result.config.output
    units = result.output_units
    per_m = 1.0 / unit_scale(units, "output.units")  # output units per metre
    t_out = result.output_transform()
    comments = header_comments(result)
    paths: Dict[str, Path] = {}
    t0 = time.perf_counter()
    verts = apply_transform(t_out, np.asarray(result.mesh.vertices)) * per_m
    tris = np.asarray(result.mesh.triangles)
    paths["mesh.ply"] = write_mesh(
        out / "mesh.ply", verts, tris, vertex_fields={"source": result.mesh_source},
        comments=comments,
    )  # fmt: skip
    if cfg.obj:
        paths["mesh.obj"] = write_mesh(out / "mesh.obj", verts, tris, comments=comments)
    fields = {
        "source": result.source, f"sigma_{units}": result.sigma_m * per_m, "region": result.region
    }  # fmt: skip
    paths["fused.ply"] = write_points(
        out / "fused.ply", apply_transform(t_out, result.points) * per_m, fields,
        comments=comments,
    )  # fmt: skip
    t1 = time.perf_counter()
    if cfg.figures:
        from .figures import fusion_figures

        paths.update(fusion_figures(result, out))
    t2 = time.perf_counter()
    rep = report if report is not None else result.report()
    rep.timings_s["write_files"] = t1 - t0
    if cfg.figures:
        rep.timings_s["write_figures"] = t2 - t1
    rep.results["files"] = sorted([*paths, "report.json"])
    paths["report.json"] = rep.write(out / "report.json")
    return paths


def header_comments(result: FusionResult) -> List[str]:
    """The header comments of the written PLY and OBJ files: their units and frame."""
    frame = result.config.output.frame
    where = "the Kinect's camera frame" if frame == "kinect" else "the ground frame (z up)"
    return [f"units: {result.output_units}", f"frame: {frame} ({where})"]


__all__ = ["header_comments", "write_outputs"]
