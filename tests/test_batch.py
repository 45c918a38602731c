"""thinlens.batch on a real local Ray (no mocks): manifests, a batch with a bad job, resume, a killed
worker, the CLI and a sequence. One Ray instance and one warm worker serve the module, as they would a
notebook session; tests/test_batch_cluster.py runs a two-node cluster."""
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import ray

from batch_common import DEFINES, FIT, SCENE, SIZE, job, render_target
from thinlens.batch import EngineConfig, Job, fit_many, read_manifest, shutdown_workers
from thinlens.batch.engine import kept_workers

TRUTHS = {"near": (3.3, 2.5), "far": (3.7, 2.0)}


@pytest.fixture(scope="module")
def targets(tmp_path_factory):
    d = tmp_path_factory.mktemp("targets")
    out = {k: render_target(d / f"{k}.exr", *v) for k, v in TRUTHS.items()}
    (d / "broken.exr").write_bytes(b"not an EXR file")  # exists, cannot be read
    out["broken"] = str(d / "broken.exr")
    return out


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # its own, never another's
    yield
    shutdown_workers()
    ray.shutdown()


def three_jobs(targets):
    return [job("near", targets["near"], TRUTHS["near"]), job("far", targets["far"], TRUTHS["far"]),
            Job(id="bad", scene=SCENE, target=targets["broken"], init=(3.5, 2.0), defines=DEFINES)]


def log_ids(out):
    return [json.loads(line)["id"] for line in (Path(out) / "log.jsonl").read_text().splitlines()]


# -- manifests (no Ray) ----------------------------------------------------------------------------

def test_manifest_csv_and_jsonl_give_the_same_jobs(tmp_path):
    (tmp_path / "m.csv").write_text('id,scene,target,init,defines,precision\n'
                                    'a,s.xml,img/a.exr,"3.5,2",width=48 spp=16,0.01\n'
                                    ',s.xml,img/b.png,,,\n')
    (tmp_path / "m.jsonl").write_text('{"id": "a", "scene": "s.xml", "target": "img/a.exr", "init": [3.5, 2],'
                                      ' "defines": {"width": 48, "spp": 16}, "precision": 0.01}\n\n'
                                      '{"scene": "s.xml", "target": "img/b.png"}\n')
    a, b = read_manifest(tmp_path / "m.csv"), read_manifest(tmp_path / "m.jsonl")
    assert a == b
    assert a[0].init == (3.5, 2.0) and dict(a[0].defines) == {"width": "48", "spp": "16"} and a[0].precision == 0.01
    assert a[0].scene == str(tmp_path / "s.xml")  # relative to the manifest's folder
    assert a[1].id == "b" and a[1].init is None and a[1].precision is None


@pytest.mark.parametrize("text, message", [
    ('scene,target,init\ns.xml,a.exr,"3,x"\n', r"m.csv:2: init"),
    ('scene,target\ns.xml,a.exr\ns.xml,other/a.exr\n', "job id 'a' appears twice"),
    ('scene,target,colour\ns.xml,a.exr,red\n', "unknown column"),
    ('scene\ns.xml\n', "missing 'target'"),
    ('id,scene,target\n../x,s.xml,a.exr\n', "job id '../x'"),
    ('scene,target,init\ns.xml,a.exr,3,2\n', "more cells than header"),
])
def test_manifest_errors_name_the_line(tmp_path, text, message):
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(ValueError, match=message):
        read_manifest(tmp_path / "m.csv")


def test_bad_engine_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        EngineConfig(workers=0)
    with pytest.raises(ValueError, match="working_dir '/nonexistent'"):
        EngineConfig(working_dir="/nonexistent")
    with pytest.raises(ValueError, match="max_retries"):
        EngineConfig(max_retries=-1)


def test_bad_target_filter_is_refused_before_ray_starts(tmp_path, targets, capsys):
    from thinlens.batch.cli import main
    m = tmp_path / "m.jsonl"
    m.write_text("".join(json.dumps(j.to_dict()) + "\n" for j in three_jobs(targets)))
    assert main([str(m), "--out", str(tmp_path / "out"), "--target-filter", "sinc", "--quiet"]) == 2
    assert "unknown filter 'sinc'" in capsys.readouterr().err
    assert not ray.is_initialized()


def test_bad_fit_option_is_refused_before_ray_starts(tmp_path, targets):
    with pytest.raises(ValueError, match="fit option 'spps'"):
        fit_many(three_jobs(targets), tmp_path, spps=16, progress=False)
    with pytest.raises(ValueError, match="set per job"):
        fit_many(three_jobs(targets), tmp_path, init=(3, 2), progress=False)
    assert not ray.is_initialized()


# -- local Ray -------------------------------------------------------------------------------------

def test_three_jobs_one_bad(local_ray, targets, tmp_path):
    report = fit_many(three_jobs(targets), tmp_path, workers=1, progress=False, **FIT)
    rows = {r.id: r for r in report.rows}
    assert [r.id for r in report.rows] == ["near", "far", "bad"]
    for k in ("near", "far"):
        r = rows[k]
        assert r.status == "converged", r
        assert abs(r.focus_dist / TRUTHS[k][0] - 1) < 0.1 and abs(r.defocus_angle / TRUTHS[k][1] - 1) < 0.15
        assert 0 < r.focus_dist_stderr < 1 and r.renders > 0 and r.seconds > 0 and r.cpu_seconds > 0 and r.worker
        saved = json.loads((tmp_path / "results" / f"{k}.json").read_text())
        assert saved["focus_dist"] == r.focus_dist and saved["history"]  # the full FitResult, history kept
    bad = rows["bad"]
    assert bad.status == "error" and "broken.exr" in bad.error and bad.focus_dist is None
    assert "broken.exr" in json.loads((tmp_path / "errors" / "bad.json").read_text())["error"]
    assert not (tmp_path / "results" / "bad.json").exists()
    assert report.exit_code == 1 and report.computed == 3
    # the summary: every row, the history left out; the log: one line per job that ran
    lines = (tmp_path / "summary.csv").read_text().splitlines()
    assert lines[0].startswith("id,status,focus_dist,focus_dist_stderr,defocus_angle,defocus_angle_stderr,renders,"
                               "seconds,cpu_seconds,worker,error") and len(lines) == 4
    assert [json.loads(x)["id"] for x in (tmp_path / "summary.jsonl").read_text().splitlines()] == \
        ["near", "far", "bad"]
    assert sorted(log_ids(tmp_path)) == ["bad", "far", "near"]
    # the worker: one CPU, one Dr.Jit thread, this worktree's thinlens, the scene loaded once
    (w,) = report.workers
    assert w["threads"] == 1 and w["scenes"] == 1
    assert Path(w["thinlens"]).resolve().parent == Path(__import__("thinlens").__file__).resolve().parent


def test_resume_after_an_interrupted_batch(local_ray, targets, tmp_path):
    jobs = three_jobs(targets)
    # What an interrupted batch leaves: the first job's result, a temporary file of a write cut
    # short (never renamed into place), and a result file damaged by something else.
    first = fit_many(jobs[:1], tmp_path, workers=1, progress=False, **FIT)
    assert first.rows[0].status == "converged"
    near = tmp_path / "results" / "near.json"
    stamp = near.stat().st_mtime_ns
    (tmp_path / "results" / "far.json.x1.part").write_text('{"focus_dist": 3')
    (tmp_path / "results" / "far.json").write_text('{"focus_dist": 3.7, "defoc')
    time.sleep(0.05)

    report = fit_many(jobs, tmp_path, workers=1, progress=False, **FIT)
    rows = {r.id: r for r in report.rows}
    assert near.stat().st_mtime_ns == stamp  # not recomputed, not rewritten
    assert rows["near"].resumed and rows["near"].worker == first.rows[0].worker
    assert rows["near"].focus_dist == first.rows[0].focus_dist
    assert not rows["far"].resumed and rows["far"].status == "converged"  # the damaged file was redone
    assert json.loads((tmp_path / "results" / "far.json").read_text())["status"] == "converged"
    assert report.computed == 2
    assert log_ids(tmp_path)[0] == "near" and sorted(log_ids(tmp_path)[1:]) == ["bad", "far"]

    again = fit_many(jobs, tmp_path, workers=1, progress=False, **FIT)  # only the bad job runs again
    assert again.computed == 1 and [r.resumed for r in again.rows] == [True, True, False]
    assert near.stat().st_mtime_ns == stamp


def test_cli_exit_codes(local_ray, targets, tmp_path, capsys):
    from thinlens.batch.cli import main
    m = tmp_path / "m.jsonl"
    rows = [j.to_dict() for j in three_jobs(targets)]
    m.write_text("".join(json.dumps(r) + "\n" for r in rows[:2]))
    assert main([str(m), "--out", str(tmp_path / "out"), "--workers", "1", "--spp", "16", "--quiet"]) == 0
    assert "2/2 converged (2 run, 0 resumed)" in capsys.readouterr().out
    m.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main([str(m), "--out", str(tmp_path / "out"), "--workers", "1", "--spp", "16", "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "2/3 converged (1 run, 2 resumed)" in out and "bad: error" in out
    (tmp_path / "m.csv").write_text("scene,target,init\nx.xml,a.exr,nonsense\n")
    assert main([str(tmp_path / "m.csv"), "--out", str(tmp_path / "o2"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "init" in err and len(err.strip().splitlines()) == 1


def _running_pid(pids, deadline):
    """The pid among ``pids`` whose process title says it is inside FitWorker.run (Ray sets it)."""
    while time.monotonic() < deadline:
        for pid in pids:
            try:
                title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
            except OSError:
                continue
            if title.startswith(b"ray::FitWorker.run"):
                return pid
        time.sleep(0.01)
    return None


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="reads process titles from /proc")
def test_killed_worker_is_retried(local_ray, targets, tmp_path):
    jobs = three_jobs(targets)[:2]
    fit_many(jobs[:1], tmp_path / "warm", workers=1, progress=False, **FIT)  # the kept worker, warm
    pids = [w["pid"] for w in kept_workers()]
    box = {}
    t = threading.Thread(target=lambda: box.update(report=fit_many(jobs, tmp_path / "out", workers=1,
                                                                   progress=False, **FIT)))
    t.start()
    pid = _running_pid(pids, time.monotonic() + 60)
    assert pid is not None, "no worker was seen running a job"
    os.kill(pid, signal.SIGKILL)  # our own actor's process, mid-job
    t.join(timeout=300)
    assert not t.is_alive()
    report = box["report"]
    assert [r.status for r in report.rows] == ["converged", "converged"]
    assert all(r.worker and not r.worker.endswith(f":{pid}") for r in report.rows)  # done by the restarted actor
    assert sorted(log_ids(tmp_path / "out")) == ["far", "near"]  # each written once
    assert sorted(p.name for p in (tmp_path / "out" / "results").iterdir()) == ["far.json", "near.json"]


def _result(converged, loss, f=3.5):
    from thinlens.fitting import FitResult
    return FitResult(focus_dist=f, defocus_angle=2.0, focus_dist_stderr=0.1, defocus_angle_stderr=0.1,
                     status="converged" if converged else "failed", message="", loss=loss)


def test_sequence_fallback_rule():
    from thinlens.batch.sequence import SequencePolicy, choose, warm_ok
    p = SequencePolicy(loss_ratio=1.5)
    assert warm_ok(_result(True, 1.4), 1.0, p) and warm_ok(_result(True, 9.0), None, p)
    assert not warm_ok(_result(True, 1.6), 1.0, p)  # ended worse than its neighbour
    assert not warm_ok(_result(False, 0.5), 1.0, p)  # not converged
    w, b = _result(True, 1.6, f=3.5), _result(True, 1.2, f=2.8)
    assert choose(w, b) == (b, "blind") and choose(b, w) == (b, "warm")  # the final loss decides
    w, b = _result(True, 2.0), _result(False, 1.0)
    assert choose(w, b) == (w, "warm")  # converged first
    with pytest.raises(ValueError, match="loss_ratio"):
        SequencePolicy(loss_ratio=0.9)


def test_fit_sequence_warm_starts_and_plot(local_ray, tmp_path):
    from thinlens.batch import fit_sequence
    truths = [3.3, 3.4, 3.5, 3.6]
    frames = [render_target(tmp_path / f"f{i}.exr", f, 2.5, seed=10 + i) for i, f in enumerate(truths)]
    seq = fit_sequence(SCENE, frames, tmp_path / "shot", chunks=2, workers=1, defines=SIZE, progress=False, **FIT)
    assert [f.index for f in seq.frames] == [0, 1, 2, 3]
    assert [f.start for f in seq.frames][0::2] == ["blind", "blind"]  # each chunk starts blind
    assert all(f.start.startswith("warm") for f in seq.frames[1::2])
    for f, truth in zip(seq.frames, truths):
        assert f.status == "converged", f
        assert abs(f.focus_dist / truth - 1) < 0.1 and abs(f.defocus_angle / 2.5 - 1) < 0.15, f
    warm = [f for f in seq.frames if f.start == "warm"]
    assert warm and all(w.renders < min(b.renders for b in seq.frames if b.start == "blind") for w in warm)
    assert seq.plot == tmp_path / "shot" / "sequence.png" and seq.plot.stat().st_size > 10_000
    assert sorted(p.name for p in (tmp_path / "shot" / "frames").iterdir()) == [f"{i:04d}.json" for i in range(4)]
    assert len((tmp_path / "shot" / "sequence.csv").read_text().splitlines()) == 5


def test_ray_settings_given_after_ray_init_are_refused(local_ray, targets, tmp_path):
    with pytest.raises(ValueError, match="working_dir=.*already initialised"):
        fit_many(three_jobs(targets)[:1], tmp_path / "o", progress=False,
                 engine=EngineConfig(working_dir="/"), **FIT)  # refused before anything is uploaded
    assert not (tmp_path / "o" / "results" / "near.json").exists()
