"""Every command killed at random moments (SIGKILL and SIGINT) into a folder that holds an
earlier run's complete outputs: afterwards the folder holds the old complete set, the new
complete set, or no report.json; a recording holds no frame file its index does not list.

Each trial runs the command in a process forked from a server that has imported rangefuse
already (multiprocessing's forkserver), so a trial costs the run, not the imports. The kill
moment is drawn uniformly over the command's measured run time, from fixed seeds.

By default every command (fuse, segment, capture kinect and laser, evaluate, coreg, demo) gets
one SIGKILL and one SIGINT trial (a lean CI run). ``RANGEFUSE_KILL_TRIALS=20 python -m pytest
tests/test_kill.py`` runs 20 of each signal per command instead (many minutes; benches/README.md
gives its result).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

#: Trials of each signal per command.
PER_COMMAND = int(os.environ.get("RANGEFUSE_KILL_TRIALS", "1"))


#: What the fork server imports once for every trial.
PRELOAD = [
    "rangefuse", "rangefuse.cli", "rangefuse.fusion", "rangefuse.segmentation",
    "rangefuse.coregistration", "rangefuse.evaluation", "rangefuse.capture.kinect",
    "rangefuse.capture.simdevice", "cv2", "matplotlib.pyplot",
]  # fmt: skip


def _child(argv):
    """The command in the forked process; its exit code as the process's."""
    import sys

    signal.signal(signal.SIGINT, signal.default_int_handler)
    fd = os.open(os.devnull, os.O_WRONLY)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    from rangefuse.cli import main

    code = main(argv)
    sys.stdout.flush()
    os._exit(code)


@pytest.fixture(scope="module")
def ctx():
    # The server forks with one thread: BLAS pools started at import would be lost in the
    # children (a fork keeps only the calling thread) and hang their first matrix product.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    c = mp.get_context("forkserver")
    c.set_forkserver_preload(PRELOAD)
    return c


def _run(ctx, argv, kill_after=None, sig=None):
    """Run ``argv``; with ``kill_after``, send ``sig`` then. Returns (exit code, seconds, pid)."""
    p = ctx.Process(target=_child, args=(argv,))
    t0 = time.perf_counter()
    p.start()
    if kill_after is not None:
        p.join(kill_after)
        if p.exitcode is None:
            os.kill(p.pid, sig)
    limit = 600 if kill_after is None else 90  # a whole run on a busy machine; after a signal
    p.join(limit)
    if p.exitcode is None:
        p.kill()
        p.join()
        pytest.fail(f"{' '.join(argv)}: no exit {limit} s after start or {sig}: a hang")
    return p.exitcode, time.perf_counter() - t0, p.pid


def _digest(folder: Path):
    """name -> sha256 of every visible file (report.json: its parameters and file list)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if not p.is_file() or any(part.startswith(".") for part in Path(rel).parts):
            continue
        if p.name == "report.json":
            doc = json.loads(p.read_text())
            key = json.dumps([doc.get("parameters"), doc.get("files")], sort_keys=True)
            out[rel] = hashlib.sha256(key.encode()).hexdigest()
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _check_outputs(out: Path, old, new, what):
    if not (out / "report.json").exists():
        return "none"
    got = _digest(out)
    if got == old:
        return "old"
    assert got == new, f"{what}: report.json beside outputs of neither run: {sorted(got)}"
    return "new"


def _check_recording(rec: Path, what, report: Path | None = None):
    """No frame file the index does not list; a report.json (``rec``'s, or ``report``)
    counts exactly the index's frames, and their files are all there."""
    from rangefuse.capture.recording import Recording

    if not (rec / "index.jsonl").exists():
        return "none"
    r = Recording(rec)
    keys = ("depth", "raw", "rgb", "ir", "profile")
    listed = {e[k] for e in r.entries for k in keys if k in e}
    files = {p.relative_to(rec).as_posix() for p in rec.rglob("[0-9]*.*")
             if p.parent.name in ("depth", "raw", "rgb", "ir", "profiles")}  # fmt: skip
    assert files <= listed, f"{what}: orphan frame files {sorted(files - listed)}"
    rep = report or rec / "report.json"
    if not rep.exists():
        return "none"
    assert r.torn_lines == 0, what
    assert json.loads(rep.read_text())["results"]["frames"] == len(r), what
    assert listed <= files, f"{what}: report.json with missing frames {sorted(listed - files)}"
    return "complete"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Small inputs of every command."""
    import cv2
    from rangefuse import io as rio
    from rangefuse import simulate

    d = tmp_path_factory.mktemp("kill_inputs")
    pair = simulate.kinect_laser_pair(0)
    rio.write_points(d / "kinect.ply", pair.kinect.points()[::10])
    rio.write_points(d / "laser.ply", pair.laser.points[::10])
    rng = np.random.default_rng(0)
    img = np.full((48, 64, 3), 60, np.uint8)
    img[10:30, 16:40] = 190
    cv2.imwrite(str(d / "img.png"), np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(
        np.uint8))  # fmt: skip
    from rangefuse.simulate.room import write_coreg_inputs

    paths = write_coreg_inputs(d / "coreg", frames=3, seed=0)
    (d / "pose.txt").write_text(
        "\n".join(" ".join(repr(v) for v in row) for row in
                  json.loads(paths["truth"].read_text())["t_device_reference"]) + "\n"
    )  # fmt: skip
    return d, paths


def _commands(inputs):
    """name -> (old argv, new argv, kind): argv without --out."""
    d, c = inputs
    fuse = ["fuse", "--kinect", str(d / "kinect.ply"), "--laser", str(d / "laser.ply"), "-q",
            "--allow-untrusted"]  # fmt: skip
    seg = ["segment", "--image", str(d / "img.png"), "-q", "--n-classes"]
    cmds = {
        "fuse": (fuse + ["--threshold", "0.05"], fuse + ["--no-figures", "--obj"], "outputs"),
        "segment": (seg + ["3"], seg + ["2"], "outputs"),
        "capture kinect": (
            ["capture", "kinect", "--simulated", "--frames", "2", "-q", "--overwrite"],
            ["capture", "kinect", "--simulated", "--frames", "3", "-q", "--overwrite"],
            "recording",
        ),
        "capture laser": (
            ["capture", "laser", "--simulated", "--frames", "4", "-q", "--overwrite"],
            ["capture", "laser", "--simulated", "--frames", "6", "-q", "--overwrite"],
            "recording",
        ),
    }  # fmt: skip
    ev = ["evaluate", "--reference", str(c["reference"]), "--pose", str(d / "pose.txt"),
          "--frames", str(c["frames"]), "--intrinsics", str(c["intrinsics"]), "-q"]  # fmt: skip
    cmds["evaluate"] = (ev + ["--min-count", "2"], ev + ["--nearest"], "outputs")
    coreg = ["coreg", "--simulated", "kinect", "--frames", "2", "-q"]
    # coreg's and demo's old sets are segment's and fuse's: any complete set will do, and the
    # cheaper run saves CI time
    cmds["coreg"] = (cmds["segment"][0], coreg, "outputs")
    cmds["demo"] = (cmds["fuse"][0], ["demo", "-q"], "outputs")
    return cmds


#: The commands, in the order of their tests.
COMMANDS = ["fuse", "segment", "capture kinect", "capture laser", "evaluate", "coreg", "demo"]


def _check_trial(name, kind, out, ref, what):
    """The folder after a killed run: the old set, the new set or none (see the module doc)."""
    if kind == "outputs":
        return _check_outputs(out, ref["old"][0], ref["new"][0], what)
    rec = out if name == "capture kinect" else out / "recording"
    got = _check_recording(rec, what, out / "report.json")  # checked inside: wall-clock times
    if name == "capture laser" and got == "complete":
        from rangefuse import io as rio

        n = json.loads((out / "report.json").read_text())["results"]["points"]
        assert len(rio.read_points(out / "scan.ply")) == n, what
    return got


@pytest.mark.timeout(600 + 240 * PER_COMMAND)
@pytest.mark.parametrize("name", COMMANDS)
def test_killed_runs_leave_the_old_set_the_new_set_or_no_report(ctx, inputs, tmp_path, name):
    old, new, kind = _commands(inputs)[name]
    ref = {}
    for tag, argv in (("old", old), ("new", new)):
        code, secs, _ = _run(ctx, [*argv, "--out", str(tmp_path / tag)])
        assert code == 0, f"{name} {tag}: exit {code}"
        ref[tag] = (_digest(tmp_path / tag), secs)
    rng = np.random.default_rng([20261221, COMMANDS.index(name)])
    outcomes: dict = {}
    out = tmp_path / "trial"
    for sig in [signal.SIGKILL] * PER_COMMAND + [signal.SIGINT] * PER_COMMAND:
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(tmp_path / "old", out)
        kill_after = float(rng.uniform(0, ref["new"][1]))
        _, _, pid = _run(ctx, [*new, "--out", str(out)], kill_after=kill_after, sig=sig)
        what = f"{name} {signal.Signals(sig).name}"
        got = _check_trial(name, kind, out, ref, what)
        if sig == signal.SIGINT:  # Ctrl-C cleans up after itself (a SIGKILL's, the next run)
            assert not [p for p in tmp_path.iterdir() if f".staging-{pid}-" in p.name], what
        outcomes.setdefault(what, []).append(got)
    # the next run into the folder removes what killed runs left behind
    code, _, _ = _run(ctx, [*new, "--out", str(out)])
    assert code == 0
    assert not [p for p in tmp_path.iterdir() if ".staging-" in p.name], name
    assert not list(out.rglob(".*.tmp*")), name
    print({k: {o: v.count(o) for o in sorted(set(v))} for k, v in outcomes.items()})
