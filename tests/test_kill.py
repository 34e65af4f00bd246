"""Every command killed at random moments (SIGKILL and SIGINT) into a folder that holds an
earlier run's complete outputs: afterwards the folder holds the old complete set, the new
complete set, or no report.json; a recording holds no frame file its index does not list.

Each trial runs the command in a process forked from a server that has imported rangefuse
already (multiprocessing's forkserver), so a trial costs the run, not the imports. The kill
moment is drawn uniformly over the command's measured run time, from fixed seeds.

CI runs 20 SIGKILL and 20 SIGINT trials spread over fuse, segment and capture (kinect and
laser). The full sweep, 20 of each per command and evaluate and coreg too, is
``RANGEFUSE_KILL_TRIALS=20 python -m pytest tests/test_kill.py`` (many minutes; benches/README.md
gives its result). demo writes through the same staging as fuse.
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

PER_COMMAND = int(os.environ.get("RANGEFUSE_KILL_TRIALS", "0"))  # 0: the CI spread
CI_TRIALS = 20  # per signal, over all commands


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
    p.join(90)
    if p.exitcode is None:
        p.kill()
        p.join()
        pytest.fail(f"{' '.join(argv)}: no exit 90 s after start or {sig}: a hang")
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


def _check_recording(rec: Path, what, report: Path = None):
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
    """Small inputs of every command (the co-registration experiment only for the sweep)."""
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
    if not PER_COMMAND:
        return d, None
    from rangefuse.simulate.room import write_coreg_inputs

    paths = write_coreg_inputs(d / "coreg", frames=3, seed=0)
    (d / "pose.txt").write_text(
        "\n".join(" ".join(repr(v) for v in row) for row in
                  json.loads(paths["truth"].read_text())["t_device_reference"]) + "\n"
    )  # fmt: skip
    return d, paths


def _commands(inputs):
    """name -> (old argv, new argv, kind): argv without --out. The co-registration commands
    (seconds each, on a simulated room) only in the sweep."""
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
    if c is not None:
        ev = ["evaluate", "--reference", str(c["reference"]), "--pose", str(d / "pose.txt"),
              "--frames", str(c["frames"]), "--intrinsics", str(c["intrinsics"]), "-q"]  # fmt: skip
        cmds["evaluate"] = (ev + ["--min-count", "2"], ev + ["--nearest"], "outputs")
        coreg = ["coreg", "--simulated", "kinect", "--frames", "2", "-q"]
        cmds["coreg"] = (coreg + ["--seed", "1"], coreg, "outputs")
    return cmds


def _trials(names):
    """(command, signal) pairs: 20 of each signal per command with RANGEFUSE_KILL_TRIALS=20,
    else CI_TRIALS of each signal spread over the commands."""
    out = []
    for sig in (signal.SIGKILL, signal.SIGINT):
        if PER_COMMAND:
            out += [(n, sig) for n in names for _ in range(PER_COMMAND)]
        else:
            out += [(names[i % len(names)], sig) for i in range(CI_TRIALS)]
    return out


@pytest.mark.timeout(1800)
def test_killed_runs_leave_the_old_set_the_new_set_or_no_report(ctx, inputs, tmp_path):
    cmds = _commands(inputs)
    ref = {}
    for name, (old, new, kind) in cmds.items():
        base = tmp_path / name.replace(" ", "_")
        for tag, argv in (("old", old), ("new", new)):
            out = base / tag
            code, secs, _ = _run(ctx, [*argv, "--out", str(out)])
            assert code == 0, f"{name} {tag}: exit {code}"
            ref[name, tag] = (_digest(out), secs)
    rng = np.random.default_rng(20261221)
    outcomes: dict = {}
    for name, sig in _trials(list(cmds)):
        _, new, kind = cmds[name]
        base = tmp_path / name.replace(" ", "_")
        out = base / "trial"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(base / "old", out)
        secs = ref[name, "new"][1]
        _, _, pid = _run(
            ctx, [*new, "--out", str(out)], kill_after=float(rng.uniform(0, secs)), sig=sig
        )
        what = f"{name} {signal.Signals(sig).name}"
        rec = out if name == "capture kinect" else out / "recording"
        if kind == "recording":  # a recording's index has wall-clock times: checked inside
            got = _check_recording(rec, what, out / "report.json")
            if name == "capture laser" and got == "complete":
                from rangefuse import io as rio

                n = json.loads((out / "report.json").read_text())["results"]["points"]
                assert len(rio.read_points(out / "scan.ply")) == n, what
        else:
            got = _check_outputs(out, ref[name, "old"][0], ref[name, "new"][0], what)
        if sig == signal.SIGINT:  # Ctrl-C cleans up after itself (a SIGKILL's, the next run)
            assert not [p for p in base.iterdir() if f".staging-{pid}-" in p.name], what
        outcomes.setdefault(what, []).append(got)
    # the next run into the folder removes what killed runs left behind
    for name, (_, new, _) in cmds.items():
        base = tmp_path / name.replace(" ", "_")
        code, _, _ = _run(ctx, [*new, "--out", str(base / "trial")])
        assert code == 0
        assert not [p for p in base.iterdir() if ".staging-" in p.name], name
        assert not list((base / "trial").rglob(".*.tmp*")), name
    print({k: {o: v.count(o) for o in set(v)} for k, v in outcomes.items()})
