"""The outputs of a fusion run: the mesh, the fused cloud, the figures and report.json."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, Optional, Union

import numpy as np

from ..geometry import apply_transform

if TYPE_CHECKING:  # pragma: no cover
    from .result import FusionResult


def write_outputs(
    result: FusionResult, out_dir: Union[str, Path], *, report: Optional[Any] = None
) -> Dict[str, Path]:
    """Write mesh.ply, mesh.obj, fused.ply, the figures and report.json into ``out_dir``.

    Every file is written atomically; report.json comes last, so its presence means the run's
    outputs are complete.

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
    from ..io import write_mesh, write_points

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = result.config.output
    t_out = result.output_transform()
    paths: Dict[str, Path] = {}
    t0 = time.perf_counter()
    verts = apply_transform(t_out, np.asarray(result.mesh.vertices))
    tris = np.asarray(result.mesh.triangles)
    paths["mesh.ply"] = write_mesh(
        out / "mesh.ply", verts, tris, vertex_fields={"source": result.mesh_source}
    )
    if cfg.obj:
        paths["mesh.obj"] = write_mesh(out / "mesh.obj", verts, tris)
    paths["fused.ply"] = write_points(
        out / "fused.ply",
        apply_transform(t_out, result.points),
        {"source": result.source, "sigma_m": result.sigma_m, "region": result.region},
    )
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


__all__ = ["write_outputs"]
