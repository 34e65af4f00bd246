"""`rangefuse survey` end to end on a simulated site: a worker killed in the middle of a pair's
fusion is replaced, its task runs again, and the site comes out as a serial run's; a pair whose
laser scan is of another site fails its trust check and is reported and left out."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest
from rangefuse.fusion import FusionConfig
from rangefuse.surveys import SurveyConfig, simulated_site, survey, write_site

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("site")
    truth = simulated_site(6, bad=(5,))
    full = write_site(truth, tmp / "in", poses=True)
    # Three of the six pairs (two good ones and the bad one), to keep the test short.
    lines = full.read_text().splitlines()
    pairs = tmp / "in" / "three.csv"
    pairs.write_text("\n".join([lines[0], lines[1], lines[2], lines[6]]) + "\n")
    return truth, pairs, tmp


def _killer(client, done, killed):
    """Kill the worker process running a fuse task once one is running."""
    while not done.is_set():
        for addr, keys in client.processing().items():
            if any(str(k).startswith("fuse-") for k in keys):
                time.sleep(0.5)  # well inside the fusion
                pid = client.run(os.getpid, workers=[addr])[addr]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.05)


@pytest.fixture(scope="module")
def runs(site):
    truth, pairs, tmp = site
    cfg = SurveyConfig(fusion=FusionConfig().replace(num_threads=1))
    serial = survey(pairs, tmp / "serial", cfg, workers=0, truth=truth)
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    with cluster, distributed.Client(cluster) as client:
        done, killed = threading.Event(), []
        th = threading.Thread(target=_killer, args=(client, done, killed), daemon=True)
        th.start()
        try:
            dask = survey(pairs, tmp / "dask", cfg, client=client)
        finally:
            done.set()
            th.join(5)
    return serial, dask, killed, tmp


@pytest.mark.timeout(900)
def test_killed_worker_gives_the_serial_result(runs) -> None:
    serial, dask, killed, tmp = runs
    assert killed, "no worker was killed"
    a, b = serial.report["results"], dask.report["results"]
    assert [p["status"] for p in a["pairs"]] == [p["status"] for p in b["pairs"]]
    assert a["pairs"][2]["status"] == "untrusted" and not a["pairs"][2]["used"]
    assert serial.report["trust"]["left_out"] == ["stop-05"]
    assert a["site"]["pairs_used"] == 2 and a["site"]["triangles"] > 0
    assert len(serial.tiles) == len(dask.tiles)
    for x, y in zip(serial.tiles, dask.tiles):
        with open(x.path, "rb") as fx, open(y.path, "rb") as fy:
            assert fx.read() == fy.read(), f"tile {x.key} differs"
    # Against the truth (poses given): the site surface within a few millimetres.
    assert a["truth"]["surface"]["all"]["rms_mm"] < 5.0
    index = json.loads((tmp / "dask" / "index.json").read_text())
    assert sorted(t["file"] for t in index["tiles"]) == sorted(
        f
        for f in json.loads((tmp / "dask" / "report.json").read_text())["files"]
        if f.startswith("tiles/")
    )


def test_stitched_site_is_edge_manifold(runs) -> None:
    mesh = runs[0].report["results"]["mesh"]
    assert mesh["written"] and mesh["triangles"] > 100_000
    assert mesh["nonmanifold_edges"] == 0 and mesh["max_triangles_per_edge"] == 2
    assert mesh["duplicate_triangles"] == 0
