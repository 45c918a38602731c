"""thinlens: a differentiable thin-lens camera for Mitsuba 3, and lens recovery from defocus.

Read the data's way through the package in this order:

``backend``   variant choice and the LLVM check
``aperture``  unit-disk sampling (concentric, rejection)
``sensor``    the ``dr_thinlens`` Mitsuba sensor
``mosaic``    many lenses in one launch (a mosaic sensor and its sampler)
``scenes``    bundled examples and their textures
``render``    load_scene, render, render_lenses, jacobian
``imageio``   EXR/PNG I/O with metadata
``bridge``    JAX functions over Dr.Jit renders (imports JAX)
``fitting``   fit(): recovering focus_dist and defocus_angle (imports JAX)
``batch``     fit_many / fit_sequence: many images on Ray (the ``batch`` extra)

``import thinlens`` selects a variant if none is set (CUDA when it works, else
LLVM) and registers ``dr_thinlens``. Forward-only use never imports JAX.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .backend import BackendError, set_variant  # noqa: E402


def _auto_variant():
    import mitsuba as mi
    set_variant(mi.variant()) if mi.variant() else set_variant()


_auto_variant()  # dr_thinlens subclasses the active variant's mi.Sensor

from .imageio import read_image, write_exr  # noqa: E402
from .render import (builtin_thinlens_params, film_size, get_lens, jacobian,  # noqa: E402
                     lens_from_builtin, load_scene, render, render_lenses, render_progressive, sensor_of, set_lens)
from .sensor import defocus_radius  # noqa: E402

_LAZY = {"fit": "fitting", "FitResult": "fitting", "SOLVERS": "fitting", "lens_image": "bridge",
         "fit_many": "batch", "fit_sequence": "batch"}


def __getattr__(name):
    if name == "DrThinLensSensor":  # the class of the active variant
        from . import sensor
        return sensor.DrThinLensSensor
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'thinlens' has no attribute {name!r}")


