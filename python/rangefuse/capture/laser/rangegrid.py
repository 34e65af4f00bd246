"""Organized range grids: :mod:`rangefuse.rangegrid`, re-exported beside the laser scanner."""

from __future__ import annotations

from ...rangegrid import RangeGrid, read_range_grid

__all__ = ["RangeGrid", "read_range_grid"]
