"""thinlens: a differentiable thin-lens camera for Mitsuba 3, and lens recovery from defocus.

Read the data's way through the package in this order:

``backend``   variant choice and the LLVM check
``aperture``  unit-disk sampling (concentric, rejection)
``sensor``    the ``dr_thinlens`` Mitsuba sensor
``mosaic``    many lenses in one launch (a mosaic sensor and its sampler)
``camera``    a scene's dr_thinlens: lookup, lens get/set, swapping sensors, Mitsuba's twin
``filters``   pixel filters, importance-sampled
``scenes``    bundled examples and their textures
``render``    load_scene, render, render_lenses, render_windows, jacobian
``imageio``   EXR/PNG I/O with metadata
``flow``      the lens Jacobian as a flow of the sensor's sample space (the default)
``ad``        the AD lens Jacobian (``method="ad"``): forward tangents through the integrator
``edges``     the occlusion-edge term of the AD lens Jacobian
``validation``  finite differences of Mitsuba's thinlens, for checking Jacobians
``bridge``    JAX functions over Dr.Jit renders (imports JAX)
``fitting``   fit(): recovering focus_dist and defocus_angle, a package of small modules (imports JAX)
``lensterms`` the lens in Mitsuba, Blender, pbrt and physical-camera terms
``suite``     scenes unlike the examples, for the fit suite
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
from .camera import builtin_twin, film_size, get_lens, sensor_of, set_lens  # noqa: E402
from .render import (RenderError, builtin_thinlens_params, jacobian, lens_from_builtin, load_scene,  # noqa: E402
                     render, render_lenses, render_progressive, render_windows)
from .sensor import defocus_radius  # noqa: E402
from . import filters, lensterms  # noqa: E402,F401

_LAZY = {"fit": "fitting", "FitResult": "fitting", "FitConfig": "fitting", "SOLVERS": "fitting", "STATUSES": "fitting",
         "SearchConfig": "fitting", "lens_image": "bridge", "fit_many": "batch", "fit_sequence": "batch"}


def __getattr__(name):
    if name == "DrThinLensSensor":  # the class of the active variant
        from . import sensor
        return sensor.DrThinLensSensor
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'thinlens' has no attribute {name!r}")


