"""Choosing and checking the Dr.Jit/Mitsuba variant.

Dr.Jit's LLVM backend JIT-compiles kernels with the system's libLLVM. With
Debian 12's LLVM 15 or 16 some Mitsuba kernels make LLVM abort the whole
process ("LLVM ERROR: Cannot select ... fminimum"); LLVM 19 works. A bad
LLVM cannot be caught in-process, so the backend is probed once in a child
process that renders a tiny scene; on failure :class:`BackendError` says what
to install. Set ``THINLENS_SKIP_PROBE=1`` to skip the probe (the set-up
scripts do, after probing themselves).
"""
from __future__ import annotations

import glob
import os
import subprocess
import sys

VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")

_PROBE = r"""
import mitsuba as mi, drjit as dr
mi.set_variant('llvm_ad_rgb')
if not dr.has_backend(dr.JitBackend.LLVM):
    print('NOLLVM'); raise SystemExit(3)
s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'direct'},
    'sensor': {'type': 'thinlens', 'aperture_radius': 0.1, 'focus_distance': 3.0,
               'film': {'type': 'hdrfilm', 'width': 8, 'height': 8}},
    'emitter': {'type': 'constant'}, 'shape': {'type': 'sphere', 'center': [0, 0, 3]}})
img = mi.render(s, spp=2)
dr.eval(img)
libs = sorted({l.split()[-1] for l in open('/proc/self/maps') if 'LLVM' in l})
print('OK', libs[0] if libs else '?')
"""

_INSTALL_HINT = ("Dr.Jit's LLVM backend needs LLVM 17 or newer (LLVM 15/16 abort on Mitsuba's kernels). "
                 "On Debian/Ubuntu: `sudo apt-get install -y libllvm19`, then, if Dr.Jit still picks an older one, "
                 "`export DRJIT_LIBLLVM_PATH={path}`.")

_probed: dict[str, str] = {}


class BackendError(RuntimeError):
    """The requested Dr.Jit backend is missing or unusable."""


def _llvm19_path() -> str:
    found = sorted(glob.glob("/usr/lib/*/libLLVM.so.19*") + glob.glob("/usr/lib/*/libLLVM-19.so*")
                   + glob.glob("/usr/lib/llvm-19/lib/libLLVM*.so*"))
    return found[0] if found else "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"


def probe_llvm(timeout: float = 300.0) -> str:
    """Check in a child process that ``llvm_ad_rgb`` renders; return the libLLVM used.

    Raises :class:`BackendError` with the fix when it does not.
    """
    key = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    if key in _probed:
        return _probed[key]
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise BackendError(f"the LLVM backend probe did not finish in {timeout:.0f} s") from e
    out = r.stdout.strip().splitlines()
    if r.returncode == 0 and out and out[-1].startswith("OK"):
        _probed[key] = out[-1].split(" ", 1)[1]
        return _probed[key]
    hint = _INSTALL_HINT.format(path=_llvm19_path())
    if out and out[-1] == "NOLLVM":
        raise BackendError("Dr.Jit found no usable libLLVM. " + hint)
    err = (r.stderr.strip().splitlines() or ["(no message)"])
    first = next((l for l in err if "LLVM ERROR" in l), err[-1])
    raise BackendError(f"Dr.Jit's LLVM backend failed (exit code {r.returncode}: {first[:200]}). " + hint)


def cuda_available() -> bool:
    import mitsuba as mi
    import drjit as dr
    if "cuda_ad_rgb" not in mi.variants():
        return False
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


def set_variant(name: str | None = None) -> str:
    """Select a Mitsuba variant and register ``dr_thinlens`` for it.

    ``None`` picks ``cuda_ad_rgb`` when a CUDA device works, else ``llvm_ad_rgb``
    (probed first, see the module docstring). ``scalar_rgb`` is forward-only.
    Returns the variant's name.
    """
    import mitsuba as mi
    if name is None:
        name = "cuda_ad_rgb" if cuda_available() else "llvm_ad_rgb"
    if name not in VARIANTS:
        raise ValueError(f"variant: unknown value {name!r}; expected one of {', '.join(VARIANTS)}")
    if name not in mi.variants():
        raise BackendError(f"variant {name!r} is not compiled into this Mitsuba build "
                           f"(available: {', '.join(mi.variants())})")
    if name.startswith("llvm") and os.environ.get("THINLENS_SKIP_PROBE") != "1":
        probe_llvm()
    if mi.variant() != name:
        mi.set_variant(name)
    import importlib
    import sys as _sys
    for module in (".sensor", ".mosaic"):  # in this order: the mosaic's sensor subclasses dr_thinlens
        mod = _sys.modules.get(__package__ + module)
        if mod is None:
            mod = importlib.import_module(module, __package__)
        elif mod.VARIANT != name:  # the classes subclass one variant's mi.Sensor / mi.Sampler
            mod = importlib.reload(mod)
        mod.register()
    return name


def is_ad_variant() -> bool:
    import mitsuba as mi
    return "_ad_" in (mi.variant() or "")


def new_scope() -> None:
    """Separate Dr.Jit's basic blocks at a hand-over between threads.

    JAX runs host callbacks (the bridge's renders) on its own threads; Dr.Jit
    requires a new scope before one thread uses arrays another created.
    """
    import drjit as dr
    import mitsuba as mi
    if mi.variant() is None or mi.variant().startswith("scalar"):
        return
    dr.detail.new_scope(dr.JitBackend.CUDA if mi.variant().startswith("cuda") else dr.JitBackend.LLVM)


def main(argv=None) -> int:
    """``python -m thinlens.backend``: probe the LLVM backend, print the library, exit 0 or 2."""
    try:
        print(f"llvm_ad_rgb works with {probe_llvm()}")
        return 0
    except BackendError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
