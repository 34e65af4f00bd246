"""All-or-nothing output folders: a command's files are staged beside ``--out`` and moved in
at the end, ``report.json`` last.

A command writes its whole set of outputs into a staging folder next to the output folder
(``.<name>.staging-<pid>-<hex>``, on the same file system, so the moves are renames). Only once
every file is complete does :meth:`OutputFolder.commit` touch the output folder:

1. the old ``report.json`` is removed (from here on the folder no longer claims to be complete),
2. each new file is renamed into place,
3. the files the old report listed that the new set does not have are removed,
4. the new ``report.json`` (with ``files``, the list of the set) is renamed into place last.

So a ``report.json`` present always describes complete outputs of the run that wrote it: a run
killed at any moment (SIGKILL, power loss after the ``fsync`` of the folder, Ctrl-C) leaves the
old complete set, the new complete set, or a folder without ``report.json``. Staging folders
and temporary files that a killed run left behind are removed by the next run into the same
folder (those of a process still alive are left alone).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional

from .errors import InvalidInputError, RangefuseError
from .io import (
    PathLike,
    _process_alive,
    deferred_interrupt,
    remove_stale_temporaries,
    write_text_atomic,
)

REPORT = "report.json"

_STAGING = re.compile(r"^\.(?P<name>.+)\.staging-(?P<pid>\d+)-[0-9a-f]{8}$")


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def check_output_folder(out: PathLike, option: str = "--out") -> Path:
    """Check that ``out`` can be an output folder (absent, or a writable directory).

    Raises
    ------
    InvalidInputError
        ``out`` is a file, or a folder (or the nearest existing parent) that cannot be written.
    """
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise InvalidInputError(f"`{option}` {p}: exists and is not a folder")
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise InvalidInputError(f"`{option}` {p}: {probe} is not writable")
    return p


def remove_stale_staging(out: PathLike) -> List[Path]:
    """Remove the staging folders beside ``out`` left by runs that no longer exist."""
    p = Path(out).absolute()
    removed: List[Path] = []
    parent = p.parent
    if not parent.is_dir():
        return removed
    for entry in parent.iterdir():
        m = _STAGING.match(entry.name)
        if m and m.group("name") == p.name and entry.is_dir() and not _process_alive(int(m["pid"])):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def listed_files(report: Dict[str, Any]) -> List[str]:
    """The output files a report lists (``files``; older reports: ``results.files``)."""
    files = report.get("files")
    if files is None and isinstance(report.get("results"), dict):
        files = report["results"].get("files")
    if not isinstance(files, list):
        return []
    return [f for f in files if isinstance(f, str)]


def _inside(root: Path, rel: str) -> Optional[Path]:
    """``root / rel`` if it stays inside ``root`` (a report's list is data, not trusted)."""
    target = (root / rel).absolute()
    try:
        target.relative_to(root.absolute())
    except ValueError:
        return None
    if ".." in Path(rel).parts or Path(rel).is_absolute():
        return None
    return target


class OutputFolder:
    """Stage a command's outputs beside ``out``; on success move them in, ``report.json`` last.

    Use as a context manager; write every output under :attr:`stage` (``report.json`` among
    them); leaving the block without an exception commits, an exception (Ctrl-C included)
    removes the staging folder and leaves ``out`` as it was::

        with OutputFolder(args.out) as folder:
            result.write(folder.stage, report=rep)

    Parameters
    ----------
    out : path
        The output folder (created at the commit if absent).
    option : str
        The option that named it, for errors.
    """

    def __init__(self, out: PathLike, option: str = "--out") -> None:
        self.out = check_output_folder(out, option)
        self.option = option
        self.stage: Path = Path()
        self.committed = False

    def __enter__(self) -> "OutputFolder":
        remove_stale_staging(self.out)
        if self.out.is_dir():
            remove_stale_temporaries(self.out)
        parent = self.out.absolute().parent
        parent.mkdir(parents=True, exist_ok=True)
        name = f".{self.out.absolute().name}.staging-{os.getpid()}-{secrets.token_hex(4)}"
        self.stage = parent / name
        self.stage.mkdir()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            if exc_type is None:
                self.commit()
        finally:
            shutil.rmtree(self.stage, ignore_errors=True)

    def final(self, path: PathLike) -> Path:
        """Where a path under :attr:`stage` will be once committed."""
        return self.out / Path(path).relative_to(self.stage)

    def staged_files(self) -> List[str]:
        """The staged files, relative to the stage, sorted (POSIX separators)."""
        return sorted(
            p.relative_to(self.stage).as_posix() for p in self.stage.rglob("*") if p.is_file()
        )

    def commit(self) -> Dict[str, Path]:
        """Move the staged set into ``out`` (see the module docstring); returns name -> path.

        Ctrl-C during the moves is held back until they are done (a few renames).
        """
        with deferred_interrupt():
            return self._commit()

    def _commit(self) -> Dict[str, Path]:
        files = self.staged_files()
        if REPORT not in files:
            raise RangefuseError(f"{self.out}: the outputs have no {REPORT}; nothing written")
        try:
            doc = json.loads((self.stage / REPORT).read_text(encoding="utf-8"))
        except ValueError as exc:
            raise RangefuseError(f"{self.out}: the staged {REPORT} is not JSON ({exc})") from exc
        out = self.out
        out.mkdir(parents=True, exist_ok=True)
        old = out / REPORT
        old_files: List[str] = []
        if old.is_file():
            with contextlib.suppress(OSError, ValueError):
                old_doc = json.loads(old.read_text(encoding="utf-8"))
                if isinstance(old_doc, dict):
                    old_files = listed_files(old_doc)
            old.unlink()
            _fsync_dir(out)
        paths: Dict[str, Path] = {}
        for rel in files:
            if rel == REPORT:
                continue
            dest = out / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.stage / rel, dest)
            paths[rel] = dest
        for rel in set(old_files) - set(files):
            target = _inside(out, rel)
            if target is not None and target.is_file():
                with contextlib.suppress(OSError):
                    target.unlink()
        for d in {(out / rel).parent for rel in files if "/" in rel}:
            _fsync_dir(d)
        _fsync_dir(out)
        doc["files"] = files
        paths[REPORT] = write_text_atomic(old, json.dumps(doc, indent=2, allow_nan=False) + "\n")
        _fsync_dir(out)
        self.committed = True
        return paths


@contextlib.contextmanager
def output_folder(out: PathLike, option: str = "--out") -> Iterator[OutputFolder]:
    """:class:`OutputFolder` as a function (the same context manager)."""
    with OutputFolder(out, option) as folder:
        yield folder


__all__ = ["OutputFolder", "REPORT", "check_output_folder", "listed_files", "output_folder",
           "remove_stale_staging"]  # fmt: skip
