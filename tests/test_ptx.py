"""Leica PTX read/write, E57 read, the grid intensity image."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from rangefuse import FileFormatError, InvalidInputError, MissingDependencyError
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


def test_small_file_reads_into_the_view_from_the_scanner(tmp_path):
    p = tmp_path / "small.ptx"
    p.write_text(SMALL)
    s = read_ptx(p)
    assert s.shape == (2, 3)
    # Each column runs bottom up (z grows) and the columns turn towards +y (azimuth grows, to
    # the left seen from the scanner): row 0 is the top, the file's last column the left one.
    assert s.grid_order.to_dict()["rows"] == "bottom-up"
    assert s.grid_order.to_dict()["columns"] == "right-to-left"
    np.testing.assert_allclose(s.xyz[0, 2], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(s.xyz[1, 2], [1.0, 0.0, -1.0])
    np.testing.assert_allclose(s.xyz[0, 0], [1.0, 2.0, 1.0])
    assert not s.valid[1, 1] and s.valid.sum() == 5
    assert s.intensity[1, 1] == 0.0 and s.intensity[0, 0] == pytest.approx(0.6)
    # The matrix is written transposed (rows r11 r12 r13 0 ... tr 1): p_reg = R p + t.
    np.testing.assert_allclose(s.t_registered_scanner[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(s.t_registered_scanner[:3, 3], [10, 20, 30])
    # The explicit override stays: the file's layout taken as given.
    as_given = read_ptx(p, rows_bottom_up=False, columns_right_to_left=False)
    assert as_given.grid_order.source == "override"
    np.testing.assert_allclose(as_given.xyz[0, 0], [1.0, 0.0, -1.0])


def test_round_trip_keeps_grid_values_and_matrix(tmp_path):
    s = _grid()
    t = np.eye(4)
    c, si = np.cos(0.3), np.sin(0.3)
    t[:3, :3] = [[c, -si, 0], [si, c, 0], [0, 0, 1]]
    t[:3, 3] = [1.5, -2.0, 0.25]
    p = write_ptx(tmp_path / "scan.ptx", s, t_registered_scanner=t)
    # Random points are no scan: their order is given, not read from them.
    back = read_ptx(p, rows_bottom_up=True, columns_right_to_left=False)
    assert back.shape == s.shape
    np.testing.assert_array_equal(back.valid, s.valid)
    np.testing.assert_allclose(back.xyz[s.valid], s.xyz[s.valid], atol=6e-6)
    np.testing.assert_allclose(back.intensity[s.valid], s.intensity[s.valid], atol=6e-5)
    np.testing.assert_allclose(back.t_registered_scanner, t, atol=1e-8)
    assert read_reference(p, rows_bottom_up=True, columns_right_to_left=False).shape == s.shape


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
        ("abc\n2\n", r"bad.ptx:1: .*number of columns"),
        ("3\n-2\n", r"bad.ptx:2: .*number of rows"),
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


def test_lines_short_of_or_beyond_the_counts_name_file_and_line(tmp_path):
    p = tmp_path / "short.ptx"
    p.write_text("\n".join(SMALL.splitlines()[:-2]) + "\n")
    with pytest.raises(FileFormatError, match=r"short.ptx:14: truncated PTX: scan 0 .* 3 "
                       r"columns x 2 rows = 6 point lines, the file ends after 4"):  # fmt: skip
        read_ptx(p)
    p = tmp_path / "long.ptx"
    p.write_text(SMALL + "1.0 2.0 1.0 0.60\n")
    with pytest.raises(FileFormatError, match=r"long.ptx:17: a point line beyond scan 0"):
        read_ptx(p)


def test_bad_point_line_and_missing_file(tmp_path):
    p = tmp_path / "bad_point.ptx"
    p.write_text(SMALL.replace("1.0 1.0 1.0 0.40", "1.0 1.0 x 0.40"))
    with pytest.raises(FileFormatError, match=r"bad_point.ptx:14: a PTX point line is not 4"):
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
    # A plane overhead shows no sweep: the file's grid is kept as given.
    s = read_e57(path, rows_bottom_up=False, columns_right_to_left=False)
    assert s.shape == (rows, cols)
    np.testing.assert_allclose(s.xyz[2, 5], [0.5, 0.4, 3.0])
    np.testing.assert_allclose(s.intensity.ravel(), data["intensity"], atol=1e-6)


def test_e57_without_pye57_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pye57", None)  # import raises ImportError
    with pytest.raises(MissingDependencyError, match=r"rangefuse\[e57\]"):
        read_e57(tmp_path / "x.e57")


# ---- orientation from the points, any stored order ------------------------------------------


@pytest.fixture(scope="module")
def room_scan():
    from rangefuse.simulate import TerrestrialScanner
    from rangefuse.simulate.room import room_scene

    t_ws = np.eye(4)
    t_ws[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    t_ws[2, 3] = 1.5
    scanner = TerrestrialScanner(t_world_scanner=t_ws, azimuth_deg=(-30, 30),
                                 elevation_deg=(-35, 20), step_deg=1.0)  # fmt: skip
    return scanner.scan(room_scene(3), seed=3)


@pytest.mark.parametrize("bottom_up", [True, False])
@pytest.mark.parametrize("right_to_left", [True, False])
@pytest.mark.parametrize("transposed", [True, False])
def test_any_stored_order_reads_back_as_the_view(tmp_path, room_scan, bottom_up, right_to_left,
                                                 transposed):  # fmt: skip
    p = write_ptx(tmp_path / "scan.ptx", room_scan, rows_bottom_up=bottom_up,
                  columns_right_to_left=right_to_left, transposed=transposed)  # fmt: skip
    back = read_ptx(p)
    order = back.grid_order.to_dict()
    assert order["from"] == "points"
    assert order["transposed"] == transposed
    assert order["rows"] == ("bottom-up" if bottom_up else "top-down")
    assert order["columns"] == ("right-to-left" if right_to_left else "left-to-right")
    np.testing.assert_array_equal(back.valid, room_scan.valid)
    np.testing.assert_allclose(back.xyz, room_scan.xyz, atol=6e-6)
    assert order["elevation_step_deg"] == pytest.approx(-1.0, abs=0.01)


def test_orientation_survives_dropouts(tmp_path, room_scan):
    from rangefuse.grid_order import detect_grid_order

    rng = np.random.default_rng(5)
    xyz = room_scan.xyz.copy()
    drop = rng.random(room_scan.shape) < 0.4
    xyz[drop] = 0.0
    stored = xyz[::-1].swapaxes(0, 1)  # PTX layout, columns bottom up
    order = detect_grid_order(stored, np.any(stored != 0, axis=2))
    assert (order.elevation_axis, order.rows_flipped, order.columns_flipped) == (1, True, False)


def test_core_orientation_is_numpys_view_copied():
    from rangefuse.grid_order import GridOrder, orient_grid, oriented_copy

    rng = np.random.default_rng(8)
    grids = [rng.normal(size=(5, 7, 3)), rng.random((5, 7)) < 0.5,
             rng.integers(0, 255, (5, 7, 3), dtype=np.uint8),
             rng.random((5, 7)).astype(np.float32)]  # fmt: skip
    for axis in (0, 1):
        for rows_flipped in (False, True):
            for cols_flipped in (False, True):
                order = GridOrder(axis, rows_flipped, cols_flipped, "override")
                for g in grids:
                    got = oriented_copy(g, order, num_threads=2)
                    assert got.flags.c_contiguous and got.dtype == g.dtype
                    np.testing.assert_array_equal(got, orient_grid(g, order))


# ---- several scans ------------------------------------------------------------------------


def test_every_scan_of_a_multi_scan_file(tmp_path, room_scan):
    from rangefuse import list_scans

    t = np.eye(4)
    t[:3, 3] = [5.0, -2.0, 0.5]
    second = ReferenceScan(room_scan.xyz[:20, :30].copy(), room_scan.intensity[:20, :30].copy(), t)
    p = write_ptx(tmp_path / "two.ptx", [room_scan, second], rows_bottom_up=False)
    infos = list_scans(p)
    assert [(i.rows, i.columns) for i in infos] == [room_scan.shape, (20, 30)]
    assert infos[1].first_line == 11 + room_scan.xyz.shape[0] * room_scan.xyz.shape[1]
    with pytest.raises(InvalidInputError, match=r"holds 2 scans.*--scan N.*\n  scan 0.*\n  scan 1"):
        read_ptx(p)
    with pytest.raises(InvalidInputError, match=r"no scan 2; the file holds 2"):
        read_ptx(p, scan=2)
    s1 = read_ptx(p, scan=1)
    assert (s1.scan_index, s1.scan_count) == (1, 2)
    np.testing.assert_allclose(s1.xyz, second.xyz, atol=6e-6)
    np.testing.assert_allclose(s1.t_registered_scanner, t, atol=1e-8)
    np.testing.assert_allclose(read_ptx(p, scan=0).xyz, room_scan.xyz, atol=6e-6)
    # A header's count one short: the next scan's header is read as points, and named.
    text = p.read_text().splitlines()
    text[0] = str(int(text[0]) - 1)
    bad = tmp_path / "bad.ptx"
    bad.write_text("\n".join(text) + "\n")
    with pytest.raises(FileFormatError, match=r"bad.ptx:\d+: a point line beyond scan 0"):
        read_ptx(bad, scan=1)


def test_e57_of_several_scans(tmp_path):
    pye57 = pytest.importorskip("pye57")
    rows, cols = 4, 6
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    path = tmp_path / "two.e57"
    e57 = pye57.E57(str(path), mode="w")
    for z in (3.0, 4.0):
        e57.write_scan_raw({
            "cartesianX": np.full(rows * cols, z), "cartesianY": (-c * 0.1).ravel() * z,
            "cartesianZ": (-r * 0.1).ravel() * z, "intensity": np.linspace(0.1, 0.9, rows * cols),
            "rowIndex": r.ravel().astype(np.int32), "columnIndex": c.ravel().astype(np.int32),
        })  # fmt: skip
    e57.close()
    with pytest.raises(InvalidInputError, match="holds 2 scans"):
        read_e57(path)
    s = read_e57(path, 1)
    assert s.shape == (rows, cols) and s.scan_index == 1
    np.testing.assert_allclose(s.xyz[0, 0, 0], 4.0)
