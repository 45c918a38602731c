"""Shared fixtures: small scenes (the examples at test size), fixed seeds."""
import os

import numpy as np
import pytest

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")  # scripts/test.sh probed the backend already

import thinlens as tl  # noqa: E402
from thinlens.scenes import example_path  # noqa: E402

W, H = 48, 32  # non-square on purpose


@pytest.fixture(scope="session")
def example():
    """load(name, **overrides) -> a small dr_thinlens scene of a bundled example."""
    def load(name, width=W, height=H, spp=32, **kw):
        return tl.load_scene(example_path(name), width=width, height=height, spp=spp, **kw)
    return load


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))
