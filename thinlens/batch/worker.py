"""The work a Ray actor does: load scenes once, fit targets against them, report back.

:class:`FitWorker` is a plain class (``thinlens.batch.engine`` makes it a Ray
actor), so its process holds, across every job it is given:

- the scenes it has loaded, keyed by (path, ``$``-defines, file mtime): a
  scene's XML, meshes and textures are read once per worker;
- Dr.Jit's compiled kernels (in memory, besides its disk cache) and JAX's
  compiled solver steps (``thinlens.fitting`` compiles them once per image
  shape and process): what a fresh ``fit_focus.py`` process pays again
  each time (19.5 s of a 20.6 s first fit of spheres at 48x36 here, 1.1 s
  for each later one).

Exceptions of a job never leave it: they come back as that job's error, so
Ray retries only what a dead process lost (a deterministic error would fail
again anyway).
"""
from __future__ import annotations

import os
import time
import traceback
from pathlib import Path

import numpy as np


def read_mask(path) -> np.ndarray:
    """An (H, W) boolean mask from ``.npy`` or an image: its first channel > 0.5."""
    p = Path(path)
    m = np.load(p) if p.suffix.lower() == ".npy" else _read_image(p)
    m = np.asarray(m)
    if m.ndim == 3:
        m = m[..., 0]
    if m.ndim != 2:
        raise ValueError(f"mask {str(p)!r}: expected an (H, W) array or image, got shape {m.shape}")
    return m > 0.5 if m.dtype != bool else m


def _read_image(p):
    from thinlens.imageio import read_image
    return read_image(p)


def error_text(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0] if lines else ''}".strip()


def fit_status(result) -> str:
    """The fit's status (converged, undetermined, failed)."""
    return result.status


class FitWorker:
    """One worker process: ``threads`` Dr.Jit threads (its CPU share), a scene cache, warm compiled steps."""

    def __init__(self, threads: int = 1):
        import drjit as dr
        # Dr.Jit's pool defaults to every core of the machine: N workers on N cores would run
        # N x N threads. The calling thread counts as one (set_thread_count(1): no extra threads).
        dr.set_thread_count(int(threads))
        import thinlens  # selects the variant and registers dr_thinlens in this process
        self._tl = thinlens
        self._scenes = {}
        self.jobs_done = 0
        try:
            import ray
            node = ray.get_runtime_context().get_node_id()[:8]
            ip = ray.util.get_node_ip_address()
        except Exception:  # used outside Ray (in-process runs)
            node, ip = "local", "127.0.0.1"
        self.name = f"{node}@{ip}:{os.getpid()}"

    def info(self) -> dict:
        import drjit as dr
        return {"worker": self.name, "pid": os.getpid(), "threads": dr.thread_count(),
                "thinlens": self._tl.__file__, "scenes": len(self._scenes), "jobs_done": self.jobs_done}

    def scene(self, path: str, defines=()):
        """The scene at ``path`` with ``defines`` (pairs), loaded on first use and kept."""
        p = Path(path)
        key = (str(p.resolve()), tuple(defines), p.stat().st_mtime_ns if p.exists() else None)
        if key not in self._scenes:
            self._scenes[key] = self._tl.load_scene(str(p), **dict(defines))
        return self._scenes[key]

    def fit(self, scene, target, **kw):
        """``thinlens.fit`` with no progress bar (workers' output is not a terminal)."""
        return self._tl.fit(scene, target, progress=False, **kw)

    def run(self, job, fit_kwargs: dict) -> dict:
        """Fit one :class:`~thinlens.batch.jobs.Job`: ``{"result", "status"}`` or ``{"error", "traceback"}``."""
        t0, c0 = time.perf_counter(), time.process_time()
        out = {"id": job.id, "worker": self.name}
        try:
            scene = self.scene(job.scene, job.defines)
            target = self._tl.read_image(job.target)
            kw = dict(fit_kwargs)
            if job.init is not None:
                kw["init"] = job.init
            if job.precision is not None:  # only where given: otherwise fit()'s default
                kw["precision"] = job.precision
            if job.mask:
                kw["mask"] = read_mask(job.mask)
            result = self.fit(scene, target, **kw)
            out.update(result=result.to_dict(), status=fit_status(result))
        except Exception as e:
            out.update(error=error_text(e), traceback=traceback.format_exc())
        self.jobs_done += 1
        # CPU seconds (all of this process's threads): the cost of the job on cores of its own,
        # whatever else the machine runs (wall seconds include waiting for a shared core).
        out.update(seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)
        return out

    def run_chunk(self, scene_path: str, defines, frames, init, policy, fit_kwargs: dict) -> list[dict]:
        """A contiguous piece of a shot, frame after frame (:func:`thinlens.batch.sequence.fit_chunk`)."""
        from .sequence import fit_chunk
        scene = self.scene(scene_path, defines)
        out = fit_chunk(lambda target, **kw: self.fit(scene, target, **kw), frames, init, policy, fit_kwargs)
        for r in out:
            r["worker"] = self.name
        self.jobs_done += len(out)
        return out
