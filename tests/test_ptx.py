"""Leica PTX read/write, E57 read, the grid intensity image."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from rangefuse import FileFormatError, MissingDependencyError
from rangefuse.ptx import (
    ReferenceScan,
    grid_intensity_image,
    read_e57,
    read_ptx,
    read_reference,
    write_ptx,
)


def _grid(rows=7, cols=5, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-5, 5, (rows, cols, 3))
    inten = rng.uniform(0.05, 1.0, (rows, cols)).astype(np.float32)
    xyz[2, 3] = 0.0  # a missing return
    inten[2, 3] = 0.0
    return ReferenceScan(xyz, inten)


# A hand-written 3 columns x 2 rows scan (the layout of Leica's documentation): identity
# registration but a translated matrix; column 0 first, each column bottom to top.
SMALL = """3
2
0 0 0
1 0 0
0 1 0
0 0 1
0 -1 0 0
1 0 0 0
0 0 1 0
10 20 30 1
1.0 0.0 -1.0 0.10
1.0 0.0 1.0 0.20
0 0 0 0.5
1.0 1.0 1.0 0.40
1.0 2.0 -1.0 0.50
1.0 2.0 1.0 0.60
"""


def test_small_file_reads_into_the_documented_grid(tmp_path):
    p = tmp_path / "small.ptx"
    p.write_text(SMALL)
    s = read_ptx(p)
    assert s.shape == (2, 3)
    # Row 0 is the top: the last point of each column.
    np.testing.assert_allclose(s.xyz[0, 0], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(s.xyz[1, 0], [1.0, 0.0, -1.0])
    np.testing.assert_allclose(s.xyz[0, 2], [1.0, 2.0, 1.0])
    assert not s.valid[1, 1] and s.valid.sum() == 5
    assert s.intensity[1, 1] == 0.0 and s.intensity[0, 2] == pytest.approx(0.6)
    # The matrix is written transposed (rows r11 r12 r13 0 ... tr 1): p_reg = R p + t.
    np.testing.assert_allclose(s.t_registered_scanner[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(s.t_registered_scanner[:3, 3], [10, 20, 30])
    top_down = read_ptx(p, rows_bottom_up=False)
    np.testing.assert_allclose(top_down.xyz[0, 0], [1.0, 0.0, -1.0])


def test_round_trip_keeps_grid_values_and_matrix(tmp_path):
    s = _grid()
    t = np.eye(4)
    c, si = np.cos(0.3), np.sin(0.3)
    t[:3, :3] = [[c, -si, 0], [si, c, 0], [0, 0, 1]]
    t[:3, 3] = [1.5, -2.0, 0.25]
    p = write_ptx(tmp_path / "scan.ptx", s, t_registered_scanner=t)
    back = read_ptx(p)
    assert back.shape == s.shape
    np.testing.assert_array_equal(back.valid, s.valid)
    np.testing.assert_allclose(back.xyz[s.valid], s.xyz[s.valid], atol=6e-6)
    np.testing.assert_allclose(back.intensity[s.valid], s.intensity[s.valid], atol=6e-5)
    np.testing.assert_allclose(back.t_registered_scanner, t, atol=1e-8)
    assert read_reference(p).shape == s.shape


def test_round_trip_of_a_simulated_scan(tmp_path):
    from rangefuse.simulate import TerrestrialScanner, terrain_scene

    scan = TerrestrialScanner(azimuth_deg=(-5, 5), elevation_deg=(-40, -30), step_deg=0.5).scan(
        terrain_scene(0)
    )
    back = read_ptx(write_ptx(tmp_path / "sim.ptx", scan))
    np.testing.assert_array_equal(back.valid, scan.valid)
    np.testing.assert_allclose(back.xyz, scan.xyz, atol=6e-6)


@pytest.mark.parametrize(
    "text, match",
    [
        ("abc\n2\n", "line 1"),
        ("3\n-2\n", "line 2"),
        ("3\n2\n0 0\n", "header line 3"),
        ("3\n2\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1\n", "header line 9"),
        ("3\n2\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 7\n", "0 0 0 1"),
    ],
)
def test_wrong_header_is_named(tmp_path, text, match):
    p = tmp_path / "bad.ptx"
    p.write_text(text)
    with pytest.raises(FileFormatError, match=match):
        read_ptx(p)


def test_truncated_rows_are_named(tmp_path):
    p = tmp_path / "short.ptx"
    p.write_text("\n".join(SMALL.splitlines()[:-2]) + "\n")
    with pytest.raises(FileFormatError, match=r"truncated PTX: 3 columns x 2 rows need 6 point"):
        read_ptx(p)


def test_bad_point_line_and_missing_file(tmp_path):
    p = tmp_path / "bad_point.ptx"
    p.write_text(SMALL.replace("1.0 1.0 1.0 0.40", "1.0 1.0 x 0.40"))
    with pytest.raises(FileFormatError, match="not 4 numbers"):
        read_ptx(p)
    with pytest.raises(FileFormatError, match="no such file"):
        read_ptx(tmp_path / "nothing.ptx")
    with pytest.raises(FileFormatError, match=r"\.ptx or \.e57"):
        read_reference(tmp_path / "scan.las")


def test_grid_intensity_image_stretches_valid_cells():
    inten = np.linspace(0.2, 0.4, 100).reshape(10, 10)
    valid = np.ones((10, 10), dtype=bool)
    valid[0, 0] = False
    img = grid_intensity_image(inten, valid)
    assert img.dtype == np.uint8 and img[0, 0] == 0
    assert img[valid].min() <= 2 and img[valid].max() >= 253
    assert np.all(np.diff(img[valid].astype(int)) >= 0)  # monotone


def test_e57_read_through_pye57(tmp_path):
    pye57 = pytest.importorskip("pye57")
    rows, cols = 4, 6
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    data = {
        "cartesianX": (c * 0.1).ravel().astype(np.float64),
        "cartesianY": (r * 0.2).ravel().astype(np.float64),
        "cartesianZ": np.full(rows * cols, 3.0),
        "intensity": np.linspace(0.1, 0.9, rows * cols),
        "rowIndex": r.ravel().astype(np.int32),
        "columnIndex": c.ravel().astype(np.int32),
    }
    path = tmp_path / "scan.e57"
    e57 = pye57.E57(str(path), mode="w")
    e57.write_scan_raw(data)
    e57.close()
    s = read_e57(path)
    assert s.shape == (rows, cols)
    np.testing.assert_allclose(s.xyz[2, 5], [0.5, 0.4, 3.0])
    np.testing.assert_allclose(s.intensity.ravel(), data["intensity"], atol=1e-6)


def test_e57_without_pye57_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pye57", None)  # import raises ImportError
    with pytest.raises(MissingDependencyError, match=r"rangefuse\[e57\]"):
        read_e57(tmp_path / "x.e57")
