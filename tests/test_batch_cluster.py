"""fit_many on a two-node Ray cluster on this machine (ray.cluster_utils.Cluster, no mocks), reached by
its address, with the scene, its textures and the targets shipped to the workers as Ray's working_dir."""
import json
import shutil

import pytest
import ray
from ray.cluster_utils import Cluster

from batch_common import DEFINES, FIT, SCENE, render_target
from thinlens.batch import EngineConfig, Job, fit_many

TRUTHS = {"near": (3.3, 2.5), "far": (3.7, 2.0)}


@pytest.mark.slow
def test_two_node_cluster_with_working_dir(tmp_path):
    assert not ray.is_initialized()
    # The working dir holds all a worker reads: the scene, its textures, the targets.
    wd = tmp_path / "shot"
    wd.mkdir()
    shutil.copy(SCENE, wd / "scene.xml")
    shutil.copytree(__import__("pathlib").Path(SCENE).parent / "textures", wd / "textures")
    jobs = [Job(id=k, scene=str(wd / "scene.xml"), target=render_target(wd / f"{k}.exr", *t),
                init=(t[0] * 1.05, t[1] * 0.95), defines=DEFINES) for k, t in TRUTHS.items()]

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    try:
        cluster.wait_for_nodes()
        report = fit_many(jobs, tmp_path / "out", progress=False,
                          engine=EngineConfig(address=cluster.address, working_dir=str(wd)), **FIT)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert [r.status for r in report.rows] == ["converged", "converged"], report.rows
    for r in report.rows:
        t = TRUTHS[r.id]
        assert abs(r.focus_dist / t[0] - 1) < 0.1 and abs(r.defocus_angle / t[1] - 1) < 0.15
        assert json.loads((tmp_path / "out" / "results" / f"{r.id}.json").read_text())["status"] == "converged"
    # one worker per node (1 CPU each, spread): node ids differ
    nodes = {w["worker"].split("@")[0] for w in report.workers}
    assert len(report.workers) == 2 and len(nodes) == 2, report.workers
    assert all(w["threads"] == 1 for w in report.workers)
    # the workers read the files from their copy of the working dir, by relative paths
    assert all(r.scene == str(wd / "scene.xml") for r in report.rows)  # the summary keeps the user's paths
