"""fit_many: one fit per job, on Ray's workers, each result kept as a file the moment it arrives."""
from __future__ import annotations

import dataclasses
import inspect
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .engine import EngineConfig, pool, session
from .jobs import Job, check_unique, job_from_row, read_manifest
from .store import Row, Store, row_from_result, status_of

#: Set per job (or by the worker), never for the whole batch.
_PER_JOB = ("init", "mask", "progress")


@dataclass(frozen=True)
class BatchReport:
    """What a batch did: ``rows`` (one :class:`~thinlens.batch.store.Row` per job, in order) and where it wrote."""

    rows: tuple
    out_dir: Path
    summary_csv: Path
    summary_jsonl: Path
    computed: int  # jobs run by this call (the others were resumed from their result files)
    wall_s: float
    workers: tuple = ()  # the workers' info (pid, threads, ...) where any ran

    @property
    def failed(self) -> list:
        return [r for r in self.rows if not r.converged]

    @property
    def images_per_minute(self) -> float:
        return 60.0 * self.computed / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def exit_code(self) -> int:
        """0: every job converged; 1: some did not (failed, undetermined or an error)."""
        return 0 if not self.failed else 1


def as_jobs(jobs) -> list[Job]:
    """A manifest path, or a list of :class:`Job` / manifest-row dicts, as a checked list of jobs."""
    if isinstance(jobs, (str, os.PathLike)):
        return read_manifest(jobs)
    out = [j if isinstance(j, Job) else job_from_row(dict(j), None, f"jobs[{i}]") for i, j in enumerate(jobs)]
    if not out:
        raise ValueError("jobs: empty")
    check_unique(out)
    return out


def check_fit_kwargs(fit_kwargs: dict, jobs) -> dict:
    """Refuse, before any work, an option ``thinlens.fit`` does not take (naming it)."""
    from ..fitting import fit
    params = inspect.signature(fit).parameters
    for k in fit_kwargs:
        if k in _PER_JOB:
            raise ValueError(f"{k!r} is set per job (a manifest column), not for the whole batch")
        if k not in params or k in ("scene", "target"):
            raise ValueError(f"fit option {k!r}: thinlens.fit takes none such "
                             f"(it takes {', '.join(p for p in params if p not in ('scene', 'target'))})")
    return dict(fit_kwargs)


def relative_to_working_dir(jobs, working_dir) -> list[Job]:
    """Paths as the workers see them: relative to the uploaded ``working_dir`` (their current folder)."""
    root = Path(working_dir).resolve()

    def rel(p, job, name):
        if p is None:
            return None
        q = Path(p).resolve()
        try:
            return str(q.relative_to(root))
        except ValueError:
            raise ValueError(f"job {job.id!r}: {name} {p!r} is outside working_dir {str(root)!r}, "
                             f"which is all the workers receive") from None

    return [dataclasses.replace(j, scene=rel(j.scene, j, "scene"), target=rel(j.target, j, "target"),
                                mask=rel(j.mask, j, "mask")) for j in jobs]


def fit_many(jobs, out_dir, *, address=None, workers=None, max_retries=None, progress=True,
             engine: EngineConfig | None = None, **fit_kwargs) -> BatchReport:
    """Fit every job's target against its scene on Ray workers; write one result file per job.

    ``jobs``: a manifest path (CSV/JSONL, see :mod:`thinlens.batch.jobs`) or
    a list of :class:`~thinlens.batch.jobs.Job` or row dicts; ``out_dir``:
    where results, errors, the log and the summary go
    (:mod:`thinlens.batch.store`); ``address``, ``workers``, ``max_retries``:
    override those of ``engine`` (:class:`EngineConfig`: local Ray on all
    cores, one CPU and one Dr.Jit thread per worker, 2 retries by default);
    ``progress``: a progress bar (done, failed, images/minute, ETA);
    ``fit_kwargs``: passed to every :func:`thinlens.fit` (spp, solver,
    seed, exposure, precision, ...; a job's own precision wins).

    Jobs whose result file exists and parses are not run again (resume).
    A job that raises (unreadable target, bad scene, a failed fit) or whose
    worker died past its retries is recorded with status ``error`` and its
    message; the rest go on. Raises ValueError on bad input before any work.
    """
    from tqdm import tqdm
    t0 = time.perf_counter()
    engine = engine or EngineConfig()
    over = {k: v for k, v in dict(address=address, workers=workers, max_retries=max_retries).items() if v is not None}
    engine = dataclasses.replace(engine, **over)
    jobs = as_jobs(jobs)
    fit_kwargs = check_fit_kwargs(fit_kwargs, jobs)
    store = Store(out_dir)

    rows: dict[str, Row] = {}
    logged = store.logged_rows()
    for j in jobs:
        d = store.load_result(j.id)
        if d is not None:
            prev = logged.get(j.id, {})
            rows[j.id] = dataclasses.replace(
                row_from_result(j, d, seconds=prev.get("seconds"), cpu_seconds=prev.get("cpu_seconds"),
                                worker=prev.get("worker", ""), resumed=True),
                status=prev.get("status") if prev.get("status") in ("converged", "undetermined", "failed")
                else status_of(d))
    todo = [j for j in jobs if j.id not in rows]
    sent = relative_to_working_dir(todo, engine.working_dir) if engine.working_dir else todo
    original = {s.id: j for s, j in zip(sent, todo)}

    info = ()
    bar = tqdm(total=len(jobs), initial=len(rows), unit="img", desc="fit_many", disable=not progress,
               dynamic_ncols=True)
    failed = sum(not r.converged for r in rows.values())
    try:
        if todo:
            with session(engine):
                workers_pool, width = pool(engine, len(todo))
                t_run, done = time.perf_counter(), 0
                for job, value in workers_pool.map_unordered("run", sent, lambda j: (j, fit_kwargs), width):
                    row = _record(store, original[job.id], value)
                    rows[job.id] = row
                    store.append(row)
                    done += 1
                    failed += not row.converged
                    rate = 60.0 * done / max(time.perf_counter() - t_run, 1e-9)
                    bar.set_postfix_str(f"done={done} failed={failed} {rate:.1f} img/min")
                    bar.update(1)
                info = tuple(workers_pool.info()[:width])
    finally:
        bar.close()
        ordered = tuple(rows[j.id] for j in jobs if j.id in rows)
        csv_path, jsonl_path = store.write_summary(ordered)
    return BatchReport(rows=ordered, out_dir=store.root, summary_csv=csv_path, summary_jsonl=jsonl_path,
                       computed=len(todo), wall_s=time.perf_counter() - t0, workers=info)


def _record(store: Store, job: Job, value) -> Row:
    """Write what came back for ``job`` (a result, its error, or Ray's error) and return its summary row."""
    if isinstance(value, dict) and "result" in value:
        store.save_result(job, value["result"])
        return dataclasses.replace(row_from_result(job, value["result"], seconds=value["seconds"],
                                                   cpu_seconds=value.get("cpu_seconds"), worker=value["worker"]),
                                   status=value["status"])
    if isinstance(value, dict):
        err, tb, worker, seconds = value["error"], value.get("traceback", ""), value["worker"], value["seconds"]
    else:  # the worker died more often than max_retries allows, or Ray lost the task
        from .worker import error_text
        err, tb, worker, seconds = f"worker lost: {error_text(value)}", str(value), "", None
    store.save_error(job, err, tb)
    return Row(id=job.id, status="error", error=err, worker=worker, seconds=seconds, scene=job.scene,
               target=job.target)
