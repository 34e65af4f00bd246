"""The `rangefuse` command line: help, dump-config, fuse on files, demo, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rangefuse import io as rio
from rangefuse.cli import EXIT_UNTRUSTED, EXIT_USAGE, main

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, cwd=None):
    """Run `python -m rangefuse.cli ARGS` in a subprocess: (returncode, stdout, stderr)."""
    p = subprocess.run(
        [sys.executable, "-m", "rangefuse.cli", *args],
        capture_output=True, text=True, cwd=cwd, timeout=280,
    )  # fmt: skip
    return p.returncode, p.stdout, p.stderr


def test_help_documents_every_option():
    code, out, _ = run_cli("--help")
    assert code == 0
    for word in ("demo", "fuse", "dump-config", "segment", "coreg", "evaluate", "capture"):
        assert word in out, word
    code, out, _ = run_cli("fuse", "--help")
    assert code == 0
    for word in ("--kinect", "--laser", "--mask", "--units", "--kinect-units", "--laser-units",
                 "--out", "--threshold", "--allow-untrusted", "--config", "--set",
                 "--json"):  # fmt: skip
        assert word in out, word


def test_dump_config_writes_commented_defaults_that_load_back(tmp_path):
    assert main(["dump-config", "--out", str(tmp_path / "c.toml")]) == 0
    text = (tmp_path / "c.toml").read_text()
    assert "threshold_m = 0.04" in text
    body = [ln for ln in text.splitlines() if ln and not ln.startswith(("#", "["))]
    lines = text.splitlines()
    for ln in body:  # every key is preceded by its comment
        assert lines[lines.index(ln) - 1].startswith("#"), ln
    from rangefuse.fusion import FusionConfig

    assert FusionConfig.load(tmp_path / "c.toml") == FusionConfig()


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    from rangefuse import simulate

    d = tmp_path_factory.mktemp("pair")
    pair = simulate.kinect_laser_pair(0, units="mm")
    rio.write_points(d / "kinect.pcd", pair.kinect.points())
    rio.write_points(d / "laser.ply", pair.laser.points)
    return d, pair


def test_fuse_on_files(pair_files, tmp_path):
    d, pair = pair_files
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        "fuse", "--kinect", str(d / "kinect.pcd"), "--laser", str(d / "laser.ply"),
        "--laser-units", "mm", "--out", str(out), "--quiet", "--obj", "--json",
    )  # fmt: skip
    assert code == 0, err
    rep = json.loads((out / "report.json").read_text())
    # --json: the report on stdout (even with --quiet), and where the outputs went
    summary = json.loads(stdout)
    assert summary["results"] == rep["results"] and summary["outputs"] == str(out)
    t = np.array(rep["results"]["t_kinect_laser_m"])
    d_t = np.linalg.inv(pair.t_kinect_laser) @ t
    assert np.linalg.norm(d_t[:3, 3]) < 0.5e-3
    assert rep["trust"]["trusted"] is True
    assert rep["inputs"]["laser"]["units"] == "mm"
    assert {"mesh.ply", "mesh.obj", "fused.ply", "report.json", "fused.png"} <= {
        p.name for p in out.iterdir()
    }
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries


def _assert_one_line_error(code, out_dir, stderr, *words):
    assert code != 0
    lines = [ln for ln in stderr.strip().splitlines() if not ln.startswith("rangefuse: warning")]
    assert len(lines) == 1 and lines[0].startswith("rangefuse: error:"), stderr
    assert "Traceback" not in stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out_dir.exists() or not any(out_dir.iterdir())  # nothing (half-)written


def test_missing_file(tmp_path, pair_files):
    d, _ = pair_files
    out = tmp_path / "out"
    code, _, err = run_cli("fuse", "--kinect", str(tmp_path / "nope.ply"), "--laser",
                           str(d / "laser.ply"), "--out", str(out))  # fmt: skip
    _assert_one_line_error(code, out, err, "nope.ply", "no such file")
    assert code == EXIT_USAGE


def test_truncated_file(tmp_path, pair_files):
    d, _ = pair_files
    bad = tmp_path / "laser.ply"
    data = (d / "laser.ply").read_bytes()
    bad.write_bytes(data[: len(data) // 3])
    out = tmp_path / "out"
    code, _, err = run_cli("fuse", "--kinect", str(d / "kinect.pcd"), "--laser", str(bad),
                           "--laser-units", "mm", "--out", str(out))  # fmt: skip
    _assert_one_line_error(code, out, err, str(bad))


def test_empty_and_non_point_cloud_files(tmp_path, pair_files):
    d, _ = pair_files
    (tmp_path / "empty.xyz").touch()
    (tmp_path / "text.ply").write_text("hello\n")
    for f, word in ((tmp_path / "empty.xyz", "empty"), (tmp_path / "text.ply", "PLY")):
        out = tmp_path / f"out-{f.stem}"
        code, _, err = run_cli("fuse", "--kinect", str(f), "--laser", str(d / "laser.ply"),
                               "--out", str(out))  # fmt: skip
        _assert_one_line_error(code, out, err, str(f), word)


def test_units_mistake_is_named(tmp_path, pair_files):
    d, _ = pair_files
    out = tmp_path / "out"
    code, _, err = run_cli("fuse", "--kinect", str(d / "kinect.pcd"), "--laser",
                           str(d / "laser.ply"), "--out", str(out))  # laser is in mm  # fmt: skip
    _assert_one_line_error(code, out, err, "laser", "mm", "--laser-units")


def test_untrusted_alignment_exit_code(tmp_path, pair_files):
    from rangefuse import simulate

    d, _ = pair_files
    other = simulate.kinect_laser_pair(5)
    rio.write_points(tmp_path / "other.ply", other.laser.points)
    out = tmp_path / "out"
    code, _, err = run_cli("fuse", "--kinect", str(d / "kinect.pcd"), "--laser",
                           str(tmp_path / "other.ply"), "--out", str(out))  # fmt: skip
    _assert_one_line_error(code, out, err, "cannot be trusted", "--allow-untrusted")
    assert code == EXIT_UNTRUSTED


def test_bad_option_value(tmp_path, pair_files):
    d, _ = pair_files
    out = tmp_path / "out"
    code, _, err = run_cli("fuse", "--kinect", str(d / "kinect.pcd"), "--laser",
                           str(d / "laser.ply"), "--laser-units", "mm", "--threshold", "-1",
                           "--out", str(out))  # fmt: skip
    _assert_one_line_error(code, out, err, "fine.threshold_m")
    code, _, err = run_cli("fuse", "--kinect", str(d / "kinect.pcd"), "--laser",
                           str(d / "laser.ply"), "--laser-units", "mm", "--threshold", "0.5",
                           "--out", str(out))  # fmt: skip
    _assert_one_line_error(code, out, err, "fine.threshold_m", "selects no fine region")


def test_demo_runs_and_reports_truth(tmp_path):
    code, out, err = run_cli("demo", "--out", str(tmp_path / "demo"), cwd=tmp_path)
    assert code == 0, err
    assert "transform error vs truth" in out
    rep = json.loads((tmp_path / "demo" / "report.json").read_text())
    truth = rep["results"]["truth"]
    assert truth["rotation_error_deg"] < 0.05 and truth["translation_error_mm"] < 0.5
    assert "simulate" in rep["timings_s"] and "icp" in rep["timings_s"]
    assert (tmp_path / "demo" / "overview.png").stat().st_size > 10_000
