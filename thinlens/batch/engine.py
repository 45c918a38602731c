"""Ray underneath: a local instance by default, a cluster by address; a pool of warm worker actors.

- No ``address`` (and no ``RAY_ADDRESS``): ``ray.init()`` starts a local Ray on
  this machine's cores, without the dashboard; it is shut down when the call
  that started it ends.
- ``address="auto"``, ``"HOST:6379"`` or ``RAY_ADDRESS``: the same code runs on
  that cluster (``ray start --head`` on one node, ``ray start
  --address=HOST:6379`` on the others). Scenes, textures and targets must be
  readable by the workers at the paths the jobs name: a shared file system
  mounted at the same path everywhere, or ``working_dir`` (Ray uploads that
  folder to every worker and runs it there; the jobs' paths are then made
  relative to it). Results come back to the driver, which writes them: the
  output folder need not be shared.
- Ray already initialised by the caller: used as it is, and the workers stay
  alive after the call, warm, for the next call with the same worker
  settings (:func:`shutdown_workers` frees them).

Each worker is an actor reserving ``cpus_per_worker`` CPUs, with Dr.Jit's
thread pool set to that many threads. Faults: an actor whose process dies is
restarted by Ray (``max_restarts=-1``) and the task it was running is
retried on it up to ``max_retries`` times (``max_task_retries``); a job that
still has no answer is recorded as failed, and its actor is replaced.
"""
from __future__ import annotations

import contextlib
import math
import os
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class EngineConfig:
    """Where and how the work runs.

    ``address``: a Ray cluster (None: ``RAY_ADDRESS`` if set, else a local
    instance); ``workers``: actors to start (None: the cluster's CPUs //
    ``cpus_per_worker``, at most one per task); ``cpus_per_worker``: the CPUs
    each actor reserves; ``threads_per_worker``: Dr.Jit threads per actor
    (None: its CPU share, rounded up); ``max_retries``: retries of a task
    whose worker died; ``log_to_driver``: show workers' stdout/stderr here
    (off: the progress bar stays readable; the logs stay in
    /tmp/ray/session_latest/logs); ``working_dir``: uploaded to every worker
    (see the module docstring); ``num_cpus``: CPUs of a local instance
    (None: all of this machine's).
    """

    address: str | None = None
    workers: int | None = None
    cpus_per_worker: float = 1.0
    threads_per_worker: int | None = None
    max_retries: int = 2
    log_to_driver: bool = False
    working_dir: str | None = None
    num_cpus: int | None = None

    def __post_init__(self):
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ValueError(f"workers must be a positive integer, got {self.workers!r}")
        if not (isinstance(self.cpus_per_worker, (int, float)) and self.cpus_per_worker > 0):
            raise ValueError(f"cpus_per_worker must be > 0, got {self.cpus_per_worker!r}")
        if self.threads_per_worker is not None and (not isinstance(self.threads_per_worker, int)
                                                    or self.threads_per_worker < 1):
            raise ValueError(f"threads_per_worker must be a positive integer, got {self.threads_per_worker!r}")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.working_dir is not None and not os.path.isdir(self.working_dir):
            raise ValueError(f"working_dir {self.working_dir!r}: no such folder")

    @property
    def threads(self) -> int:
        return self.threads_per_worker or max(1, math.ceil(self.cpus_per_worker))


@contextlib.contextmanager
def session(config: EngineConfig):
    """Ray for the duration of a call: started (or connected) here unless the caller has it running."""
    import ray
    if ray.is_initialized():
        # The caller's Ray, as it is: what would have been set at ray.init cannot be set now.
        for name in ("address", "working_dir", "num_cpus"):
            if getattr(config, name) is not None:
                raise ValueError(f"{name}={getattr(config, name)!r}: Ray is already initialised in this process; "
                                 f"give it to ray.init (working_dir as runtime_env) or call ray.shutdown() first")
        yield False
        return
    kw = dict(include_dashboard=False, log_to_driver=config.log_to_driver)
    if config.working_dir:
        kw["runtime_env"] = {"working_dir": config.working_dir}
    address = config.address or os.environ.get("RAY_ADDRESS") or None
    if address:
        ray.init(address=address, **kw)
    else:  # an instance of its own, even where another local Ray is running
        ray.init(address="local", num_cpus=config.num_cpus, **kw)
    try:
        yield True
    finally:
        _POOL.clear()
        ray.shutdown()


class WorkerPool:
    """``n`` :class:`~thinlens.batch.worker.FitWorker` actors, each fed one task at a time."""

    def __init__(self, config: EngineConfig, n: int):
        import ray
        from .worker import FitWorker
        self.config, self.n = config, n
        self._cls = ray.remote(FitWorker).options(
            num_cpus=config.cpus_per_worker, max_restarts=-1, max_task_retries=config.max_retries,
            # Over the cluster's nodes rather than packed on the first: a fit is CPU-bound.
            scheduling_strategy="SPREAD")
        self.actors = [self._new() for _ in range(n)]

    def _new(self):
        return self._cls.remote(self.config.threads)

    def info(self) -> list[dict]:
        import ray
        return ray.get([a.info.remote() for a in self.actors])

    def kill(self):
        import ray
        for a in self.actors:
            ray.kill(a)
        self.actors = []

    def grow(self, n: int) -> None:
        self.actors += [self._new() for _ in range(n - len(self.actors))]
        self.n = max(self.n, n)

    def map_unordered(self, method: str, items, args, width: int | None = None):
        """Yield ``(item, value)`` as tasks end; ``value`` is a ``ray.exceptions.RayError`` for a lost task.

        ``args(item)`` gives the method's arguments; ``width``: use the first
        that many actors (default all). Each actor has one task at a time:
        Ray places the actors and retries the tasks; this only hands the next
        item to whichever actor is free.
        """
        import ray
        from ray.exceptions import RayActorError, RayError
        pending, idle, inflight = deque(items), deque(self.actors[:width]), {}
        while pending or inflight:
            while idle and pending:
                actor, item = idle.popleft(), pending.popleft()
                inflight[getattr(actor, method).remote(*args(item))] = (actor, item)
            (ref,), _ = ray.wait(list(inflight), num_returns=1)
            actor, item = inflight.pop(ref)
            try:
                value = ray.get(ref)
            except RayActorError as e:  # retries spent: a fresh actor takes its place
                value = e
                actor = self._replace(actor)
            except RayError as e:
                value = e
            idle.append(actor)
            yield item, value

    def _replace(self, actor):
        import ray
        with contextlib.suppress(Exception):
            ray.kill(actor)
        new = self._new()
        self.actors[self.actors.index(actor)] = new
        return new


_POOL: dict = {}  # the one pool kept warm between calls in a caller's Ray session


def cluster_cpus() -> float:
    import ray
    return float(ray.cluster_resources().get("CPU", 1.0))


def pool(config: EngineConfig, tasks: int) -> tuple[WorkerPool, int]:
    """The worker pool for ``tasks`` tasks and how many of its actors to use.

    At most one actor per task (each costs a cold start). The kept pool is
    reused where its settings match (grown if it is smaller), else replaced.
    """
    n = config.workers or max(1, int(cluster_cpus() // config.cpus_per_worker))
    n = max(1, min(n, tasks))
    key = (config.cpus_per_worker, config.threads, config.max_retries)
    kept = _POOL.get("pool")
    if kept is not None and _POOL.get("key") == key:
        kept.grow(n)
        return kept, n
    if kept is not None:  # its actors hold CPUs the new ones need
        kept.kill()
    p = WorkerPool(config, n)
    _POOL.update(pool=p, key=key)
    return p, n


def kept_workers() -> list[dict]:
    """Info (worker, pid, threads, scenes, jobs_done) of the workers kept warm in this Ray session."""
    kept = _POOL.get("pool")
    return kept.info() if kept is not None else []


def shutdown_workers() -> None:
    """Kill the workers kept warm between calls (Ray itself keeps running)."""
    kept = _POOL.pop("pool", None)
    _POOL.clear()
    if kept is not None:
        kept.kill()
