"""Stage 3, the global registration: hypotheses of ``t_kinect_laser`` to start ICP from.

The terrain paper's common frame (section 2.3) maps the laser's principal frame onto the
Kinect's (:func:`rangefuse.pca_align`); a laser that scanned only the fine regions has the
principal frame of those, so the Kinect's fine-region points give a second hypothesis.
:func:`hypotheses` returns them as a list of named :class:`Hypothesis`, the likelier first;
:func:`rangefuse.fusion.alignment.align_clouds` refines them by ICP, in that order, until one
lands on the Kinect's surface. Another source of hypotheses is one more function returning
:class:`Hypothesis` objects, appended to that list.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional

import numpy as np

from ..errors import InvalidInputError
from .config import AlignConfig
from .inputs import rms_size


@dataclass(frozen=True)
class Hypothesis:
    """A named candidate ``t_kinect_laser``, computed when first asked for.

    Attributes
    ----------
    name : str
        Where it comes from ("pca", "pca_fine", "identity", "given", ...): the report names it.
    compute : callable () -> (4, 4) float64
        Makes the transform (laser points, metres, into the Kinect frame, metres); a hypothesis
        that is not needed (an earlier one converged) is never computed.
    """

    name: str
    compute: Callable[[], np.ndarray] = field(repr=False, compare=False)
    _cache: Dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def fixed(cls, name: str, t_kinect_laser: np.ndarray) -> Hypothesis:
        """A hypothesis whose transform is known already."""
        t = np.asarray(t_kinect_laser, dtype=np.float64)
        return cls(name, lambda: t)

    @property
    def t_kinect_laser(self) -> np.ndarray:
        """The ``(4, 4)`` float64 transform (computed once)."""
        if "t" not in self._cache:
            self._cache["t"] = np.asarray(self.compute(), dtype=np.float64)
        return self._cache["t"]


def pca_hypotheses(
    laser: np.ndarray, kinect: np.ndarray, kinect_fine: Optional[np.ndarray] = None
) -> List[Hypothesis]:
    """The paper's common frame: the laser's principal frame onto the Kinect's ("pca"), and,
    with ``kinect_fine`` (the Kinect's points in the fine regions, ``(F, 3)`` metres), onto
    theirs ("pca_fine"), the first when the laser cloud is under 0.75x the Kinect's size (a
    laser that scanned the fine regions only, the slow sensor where it is needed).

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    kinect : (N, 3) float64, metres, Kinect frame
    kinect_fine : (F, 3) float64, optional

    Returns
    -------
    list of Hypothesis
        The likelier first.
    """
    from ..geometry import pca_align

    whole = Hypothesis("pca", lambda: pca_align(laser, kinect))
    if kinect_fine is None or not 100 <= len(kinect_fine) <= 0.9 * len(kinect):
        return [whole]
    fine = Hypothesis("pca_fine", lambda: pca_align(laser, kinect_fine))
    return [fine, whole] if rms_size(laser) < 0.75 * rms_size(kinect) else [whole, fine]


def hypotheses(
    laser: np.ndarray,
    kinect: np.ndarray,
    cfg: AlignConfig,
    kinect_fine: Optional[np.ndarray] = None,
) -> List[Hypothesis]:
    """The candidate ``t_kinect_laser`` to start ICP from, as ``cfg.initial`` asks: the PCA
    common frame (:func:`pca_hypotheses`), the identity, or the given ``cfg.init``.

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    kinect : (N, 3) float64, metres, Kinect frame
    cfg : AlignConfig
    kinect_fine : (F, 3) float64, optional
        The Kinect's points in the fine regions.

    Returns
    -------
    list of Hypothesis
        The likelier first.
    """
    if cfg.initial == "identity":
        return [Hypothesis.fixed("identity", np.eye(4))]
    if cfg.initial == "given":
        if cfg.init is None:
            raise InvalidInputError('`align.init` must be given when `align.initial` = "given"')
        from .._validate import as_matrix4

        return [Hypothesis.fixed("given", as_matrix4(np.asarray(cfg.init, float), "align.init"))]
    return pca_hypotheses(laser, kinect, kinect_fine)


__all__ = ["Hypothesis", "hypotheses", "pca_hypotheses"]
