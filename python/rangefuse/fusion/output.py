"""The outputs of a fusion run: the mesh, the fused cloud, the figures and report.json."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Union

import numpy as np

from ..geometry import apply_transform

if TYPE_CHECKING:  # pragma: no cover
    from .result import FusionResult


def write_outputs(
    result: FusionResult,
    out_dir: Union[str, Path],
    *,
    report: Optional[Any] = None,
    quiet: bool = True,
) -> Dict[str, Path]:
    """Write mesh.ply, fused.ply, the figures, mesh.obj (``output.obj``) and report.json into
    ``out_dir``.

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
    quiet : bool
        False: a progress bar on stderr advances per file.

    Returns
    -------
    dict of str -> Path
        The paths written, by name.
    """
    from ..io import unit_scale, write_mesh, write_points
    from ..progress import Stages

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = result.config.output
    units = result.output_units
    per_m = 1.0 / unit_scale(units, "output.units")  # output units per metre
    t_out = result.output_transform()
    comments = header_comments(result)
    paths: Dict[str, Path] = {}
    names = ["mesh.ply", "fused.ply"] + (["mesh.obj"] if cfg.obj else [])
    if cfg.figures:
        names += ["kinect.png", "laser.png", "fused.png", "fine_mask.png", "overview.png"]
    with Stages(names + ["report.json"], quiet=quiet, desc="write") as st:
        verts = apply_transform(t_out, np.asarray(result.mesh.vertices)) * per_m
        tris = np.asarray(result.mesh.triangles)
        with st.stage("mesh.ply"):
            paths["mesh.ply"] = write_mesh(
                out / "mesh.ply", verts, tris, vertex_fields={"source": result.mesh_source},
                comments=comments,
            )  # fmt: skip
        fields = {
            "source": result.source, f"sigma_{units}": result.sigma_m * per_m,
            "region": result.region,
        }  # fmt: skip
        with st.stage("fused.ply"):
            paths["fused.ply"] = write_points(
                out / "fused.ply", apply_transform(t_out, result.points) * per_m, fields,
                comments=comments,
            )  # fmt: skip
        if cfg.obj:
            with st.stage("mesh.obj"):
                paths["mesh.obj"] = write_mesh(out / "mesh.obj", verts, tris, comments=comments)
        if cfg.figures:
            from .figures import fusion_figures

            paths.update(fusion_figures(result, out, stages=st))
        rep = report if report is not None else result.report()
        files = [n for n in st.timings_s if n.endswith((".ply", ".obj"))]
        rep.timings_s["write_files"] = sum(st.timings_s[n] for n in files)
        if cfg.figures:
            rep.timings_s["write_figures"] = sum(
                v for n, v in st.timings_s.items() if n.endswith(".png")
            )
        rep.results["files"] = sorted([*paths, "report.json"])
        with st.stage("report.json"):
            paths["report.json"] = rep.write(out / "report.json")
    return paths


def header_comments(result: FusionResult) -> List[str]:
    """The header comments of the written PLY and OBJ files: their units and frame."""
    frame = result.config.output.frame
    where = "the Kinect's camera frame" if frame == "kinect" else "the ground frame (z up)"
    return [f"units: {result.output_units}", f"frame: {frame} ({where})"]


__all__ = ["header_comments", "write_outputs"]
