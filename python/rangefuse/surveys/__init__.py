"""Surveys: a site of many Kinect + laser pairs, fused in parallel on Dask and stitched by tiles.

One room per concern:

- :mod:`~rangefuse.surveys.pairs`: the pairs file (PAIRS.csv) read and checked;
- :mod:`~rangefuse.surveys.inputs`: a pair's clouds read with bounded memory (LAS/LAZ in chunks);
- :mod:`~rangefuse.surveys.tasks`: the per-pair tasks (fuse one pair; register two);
- :mod:`~rangefuse.surveys.chain` and :mod:`~rangefuse.surveys.posegraph`: the pairs' poses,
  given or chained by registration and closed by a pose-graph adjustment;
- :mod:`~rangefuse.surveys.tiles` and :mod:`~rangefuse.surveys.stitch`: the site surface per
  x-y tile with a halo, each triangle owned by exactly one tile, the tiles welded;
- :mod:`~rangefuse.surveys.runner`: where the tasks run (serially, or on dask.distributed);
- :mod:`~rangefuse.surveys.site`: :func:`survey`, the stages in order, the outputs;
- :mod:`~rangefuse.surveys.simsite` and :mod:`~rangefuse.surveys.truth`: a simulated site
  and its errors against the truth.
"""

from .config import SurveyConfig
from .pairs import PairSpec, read_pairs
from .simsite import SimulatedSite, simulated_site, write_site
from .site import SurveyResult, survey

__all__ = [
    "PairSpec",
    "SimulatedSite",
    "SurveyConfig",
    "SurveyResult",
    "read_pairs",
    "simulated_site",
    "survey",
    "write_site",
]
