"""What a batch leaves on disk, all of it written by the driver (workers need no shared output folder).

``OUT/results/ID.json``  the fit's :class:`~thinlens.FitResult` as JSON (what ``to_json`` writes), atomic
``OUT/errors/ID.json``   a job that ended without a result: its error and traceback, atomic
``OUT/log.jsonl``        one summary row a line, appended as each job ends (an interrupted batch keeps it)
``OUT/summary.csv``      one row per job in manifest order, written (atomically) when the batch ends
``OUT/summary.jsonl``    the same rows as JSON lines

A result file is written once, by a rename: a job killed mid-write leaves no
partial file, and a rerun skips exactly the jobs whose result file parses.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

#: The fit's own status values (FitResult.status, or derived from ``converged``), plus ours for no result.
STATUSES = ("converged", "undetermined", "failed", "error")


@dataclass(frozen=True)
class Row:
    """One job's summary: the estimate and stderr, status, renders (RE), wall and CPU seconds on the worker, worker, error."""

    id: str
    status: str
    focus_dist: float | None = None
    focus_dist_stderr: float | None = None
    defocus_angle: float | None = None
    defocus_angle_stderr: float | None = None
    renders: int | None = None
    seconds: float | None = None
    cpu_seconds: float | None = None
    worker: str = ""
    error: str = ""
    scene: str = ""
    target: str = ""
    resumed: bool = False

    @property
    def converged(self) -> bool:
        return self.status == "converged"


FIELDS = tuple(f.name for f in dataclasses.fields(Row))


def status_of(result: dict) -> str:
    """The fit's status (``FitResult.status``; ``error`` for a result without one)."""
    s = result.get("status")
    return s if s in STATUSES else "error"


def row_from_result(job, result: dict, *, seconds=None, cpu_seconds=None, worker="", resumed=False) -> Row:
    return Row(id=job.id, status=status_of(result), focus_dist=result["focus_dist"],
               focus_dist_stderr=result.get("focus_dist_stderr"), defocus_angle=result["defocus_angle"],
               defocus_angle_stderr=result.get("defocus_angle_stderr"), renders=result.get("renders"),
               seconds=seconds if seconds is not None else result.get("wall_time_s"), cpu_seconds=cpu_seconds,
               worker=worker,
               scene=job.scene, target=job.target, resumed=resumed)


def write_json_atomic(path: Path, obj) -> Path:
    """JSON to a temporary file beside ``path``, then renamed over it: readers never see half a file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _write_text_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent)
    with os.fdopen(fd, "w", newline="") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


class Store:
    """The output folder of one batch (see the module docstring)."""

    def __init__(self, out_dir):
        self.root = Path(out_dir)
        if self.root.exists() and not self.root.is_dir():
            raise ValueError(f"out_dir {str(self.root)!r}: exists and is not a folder")
        self.results = self.root / "results"
        self.errors = self.root / "errors"
        for d in (self.root, self.results, self.errors):
            d.mkdir(parents=True, exist_ok=True)
        self.log = self.root / "log.jsonl"

    def result_path(self, job_id: str) -> Path:
        return self.results / f"{job_id}.json"

    def load_result(self, job_id: str) -> dict | None:
        """The stored fit of ``job_id`` if its file parses as one (a finite estimate), else None."""
        p = self.result_path(job_id)
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(d, dict) or not all(_finite(d.get(k)) for k in ("focus_dist", "defocus_angle")) \
                or d.get("status") not in STATUSES[:3]:
            return None
        return d

    def logged_rows(self) -> dict[str, dict]:
        """The latest log.jsonl row per id (worker and seconds of jobs done by an earlier run)."""
        out = {}
        try:
            lines = self.log.read_text().splitlines()
        except OSError:
            return out
        for line in lines:
            try:
                d = json.loads(line)
                out[d["id"]] = d
            except (ValueError, KeyError, TypeError):
                continue  # a line cut by a crash mid-append: the result file, not the log, is the record
        return out

    def save_result(self, job, result: dict) -> Path:
        self.errors.joinpath(f"{job.id}.json").unlink(missing_ok=True)
        return write_json_atomic(self.result_path(job.id), result)

    def save_error(self, job, error: str, traceback: str = "") -> Path:
        return write_json_atomic(self.errors / f"{job.id}.json",
                                 {"job": job.to_dict(), "error": error, "traceback": traceback})

    def append(self, row: Row) -> None:
        """One line, written in a single call with O_APPEND: concurrent or interrupted appends stay whole lines."""
        line = json.dumps(dataclasses.asdict(row)) + "\n"
        fd = os.open(self.log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)

    def write_summary(self, rows) -> tuple[Path, Path]:
        csv_path, jsonl_path = self.root / "summary.csv", self.root / "summary.jsonl"
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in dataclasses.asdict(r).items()})
        _write_text_atomic(csv_path, buf.getvalue())
        _write_text_atomic(jsonl_path, "".join(json.dumps(dataclasses.asdict(r)) + "\n" for r in rows))
        return csv_path, jsonl_path
