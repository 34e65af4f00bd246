"""All-or-nothing outputs: staging beside --out, report.json last, stale files removed,
capture's recordings (no orphan frame, --overwrite, Ctrl-C), and options checked before
anything is written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rangefuse import io as rio
from rangefuse.capture.recording import Recording, RecordingWriter
from rangefuse.cli import main
from rangefuse.errors import InvalidInputError
from rangefuse.outputs import OutputFolder
from rangefuse.report import Report


def _dead_pid() -> int:
    """The id of a process that has ended."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _write_set(stage: Path, names, tag: str) -> None:
    for n in names:
        (stage / n).parent.mkdir(parents=True, exist_ok=True)
        (stage / n).write_text(f"{tag}:{n}")
    Report("test", parameters={"tag": tag}).write(stage / "report.json")


def test_commit_replaces_the_set_and_removes_old_outputs_the_new_one_lacks(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out) as f:
        _write_set(f.stage, ["a.ply", "fig.png", "sub/x.npy"], "old")
    (out / "notes.txt").write_text("the user's")  # not an output: kept
    with OutputFolder(out) as f:
        assert f.stage.parent == out.parent and f.stage.name.startswith(".out.staging-")
        _write_set(f.stage, ["a.ply"], "new")
    doc = json.loads((out / "report.json").read_text())
    assert doc["parameters"] == {"tag": "new"}
    assert doc["files"] == ["a.ply", "report.json"]
    assert (out / "a.ply").read_text() == "new:a.ply"
    assert not (out / "fig.png").exists() and not (out / "sub" / "x.npy").exists()
    assert (out / "notes.txt").read_text() == "the user's"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging folder left


def test_a_failed_run_leaves_the_old_set_and_no_staging(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out) as f:
        _write_set(f.stage, ["a.ply"], "old")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), OutputFolder(out) as f:
            (f.stage / "a.ply").write_text("half")
            raise exc
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
        assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_stale_staging_and_temporaries_of_dead_runs_are_removed(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    dead, alive = _dead_pid(), os.getppid()
    (tmp_path / f".out.staging-{dead}-0123abcd").mkdir()
    (tmp_path / f".out.staging-{alive}-0123abcd").mkdir()
    (tmp_path / f".other.staging-{dead}-0123abcd").mkdir()  # another folder's
    (out / f".mesh.{dead}-89abcdef.tmp.ply").write_bytes(b"x" * 100)
    (out / ".mesh.89abcdef.tmp.ply").write_bytes(b"x")  # an older version's name
    (out / f".fused.{alive}-89abcdef.tmp.ply").write_bytes(b"x")
    (out / "sub").mkdir()
    (out / "sub" / f".f.{dead}-00000000.tmp.png").write_bytes(b"x")
    with OutputFolder(out) as f:
        _write_set(f.stage, ["a.ply"], "new")
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [f".other.staging-{dead}-0123abcd", f".out.staging-{alive}-0123abcd", "out"]
    assert sorted(p.name for p in out.iterdir()) == [
        f".fused.{alive}-89abcdef.tmp.ply", "a.ply", "report.json", "sub"
    ]  # fmt: skip
    assert not list((out / "sub").iterdir())


def test_output_folder_that_is_a_file_is_refused_before_anything(tmp_path):
    f = tmp_path / "out"
    f.write_text("x")
    with pytest.raises(InvalidInputError, match="--out.*not a folder"):
        OutputFolder(f)


def test_deferred_interrupt_holds_ctrl_c_until_the_block_ends():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with rio.deferred_interrupt():
            os.kill(os.getpid(), signal.SIGINT)
            done.append(1)  # still runs: the interrupt waits
    assert done == [1]


# --- segment: options checked before anything is written ------------------------------------
def _image(tmp_path: Path) -> Path:
    import cv2

    rng = np.random.default_rng(0)
    img = np.full((24, 32, 3), 60, np.uint8)
    img[6:18, 8:24] = 200
    img = np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)
    p = tmp_path / "img.png"
    cv2.imwrite(str(p), img)
    return p


def test_segment_bad_threshold_writes_nothing(tmp_path, capsys):
    img = _image(tmp_path)
    out = tmp_path / "seg"
    assert main(["segment", "--image", str(img), "--out", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["segment", "--image", str(img), "--out", str(out), "--threshold", "-1"]) == 2
    assert "--threshold" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    doc = json.loads((out / "report.json").read_text())
    assert set(doc["files"]) == set(before)


# --- capture: no orphan frame, --overwrite, Ctrl-C -------------------------------------------
class _Frames:
    """A sensor of n depth frames, raising KeyboardInterrupt when frame ``stop`` is read."""

    kind = "rgbd"

    def __init__(self, n: int, stop: int = -1) -> None:
        self.n, self.stop, self.i = n, stop, 0

    def info(self):
        return {"model": "test"}

    def read(self):
        from rangefuse.errors import EndOfStream

        if self.i == self.stop:
            raise KeyboardInterrupt
        if self.i >= self.n:
            raise EndOfStream("end")
        self.i += 1
        d = np.full((8, 10), 1000 + self.i, np.uint16)
        return type("F", (), {"depth_mm": d, "timestamp_ns": self.i})()


def _frame_files(rec: Path):
    return sorted(str(p.relative_to(rec)) for p in rec.rglob("*.png"))


def test_overwrite_removes_the_old_recording_beyond_the_new_count(tmp_path):
    rec = tmp_path / "rec"
    with RecordingWriter(rec, device={}) as w:
        for i in range(5):
            w.write(type("F", (), {"depth_mm": np.full((4, 4), i + 1, np.uint16)})())
    (rec / "report.json").write_text("{}")
    with RecordingWriter(rec, device={}, overwrite=True) as w:
        assert not (rec / "report.json").exists()  # removed first
        w.write(type("F", (), {"depth_mm": np.full((4, 4), 9, np.uint16)})())
    assert _frame_files(rec) == ["depth/000000.png"]
    assert len(Recording(rec)) == 1


def test_ctrl_c_during_capture_writes_a_report_of_what_was_recorded(tmp_path):
    from rangefuse.commands import capture as cap

    out = tmp_path / "rec"
    res = cap._record(_Frames(10, stop=3), out, 10, False, True, None, "test")
    assert res["frames"] == 3 and res["interrupted"]
    rep = Report("capture")
    args = type("A", (), {"quiet": True})()
    with pytest.raises(KeyboardInterrupt):
        cap._finish(args, rep, res, out)
    doc = json.loads((out / "report.json").read_text())
    assert doc["results"]["frames"] == 3 and doc["results"]["interrupted"] is True
    assert len(Recording(out)) == 3 and _frame_files(out) == [
        f"depth/00000{i}.png" for i in range(3)
    ]


def test_a_frame_file_exists_only_once_its_index_line_does(tmp_path, monkeypatch):
    import rangefuse.capture.recording as recmod

    seen = []

    def watch(entry):  # at the moment the index line is appended
        seen.append(sorted(p.name for p in (tmp_path / "rec" / "depth").glob("[0-9]*.png")))
        real(entry)

    w = RecordingWriter(tmp_path / "rec", device={})
    real = w._append
    monkeypatch.setattr(w, "_append", watch)
    for i in range(3):
        w.write(type("F", (), {"depth_mm": np.full((4, 4), i + 1, np.uint16)})())
    w.close()
    # before frame k's line is appended only frames < k are in place (k's file is temporary)
    assert seen == [[], ["000000.png"], ["000000.png", "000001.png"]]
    assert recmod.Recording(tmp_path / "rec").entries[2]["depth"] == "depth/000002.png"
