from minerail.experiments.parallel import Job, run_jobs


def square(x, progress=None):
    for _ in range(3):
        if progress:
            progress(1)
    return {"x": x, "y": x * x}


def test_local_backend_runs_every_job_with_progress():
    seen = []
    done = []
    res = run_jobs([Job(f"j{i}", square, {"x": i}, 3) for i in range(5)], workers=2,
                   on_progress=seen.append, on_done=lambda k, r: done.append(k))
    assert res == {f"j{i}": {"x": i, "y": i * i} for i in range(5)}
    assert sum(seen) == 15
    assert sorted(done) == sorted(res)


def test_single_worker_is_in_process():
    res = run_jobs([Job("a", square, {"x": 3})], workers=1)
    assert res == {"a": {"x": 3, "y": 9}}


def test_paths_are_made_absolute_before_jobs_leave_for_ray(tmp_path, monkeypatch):
    import os

    from minerail.experiments.parallel import absolute_paths

    monkeypatch.chdir(tmp_path)
    kwargs = {"out_dir": "runs/x", "runs": [{"out_dir": "runs/a", "seed": 1}],
              "config_raw": {"training": {"path": "auto"}, "backend": {"fmu_path": "l.fmu",
                                                                        "kind": "fmu"}},
              "episodes": 3, "schedule": "ieg"}
    out = absolute_paths(kwargs)
    assert out["out_dir"] == os.path.join(str(tmp_path), "runs/x")
    assert out["runs"][0] == {"out_dir": os.path.join(str(tmp_path), "runs/a"), "seed": 1}
    assert out["config_raw"]["backend"]["fmu_path"] == os.path.join(str(tmp_path), "l.fmu")
    assert out["config_raw"]["training"]["path"] == "auto"  # not a file
    assert out["episodes"] == 3 and out["schedule"] == "ieg"
    assert kwargs["out_dir"] == "runs/x"  # the driver's copy is left alone


def test_a_config_travels_to_the_workers_as_it_is(tmp_path, monkeypatch):
    import os
    import pickle

    from minerail.config import load_config, preset_names
    from minerail.experiments.parallel import absolute_paths

    for name in preset_names():  # NaN fields ("derive it") included
        cfg = load_config(name)
        again = pickle.loads(pickle.dumps(cfg))
        assert again == cfg and again.hash() == cfg.hash() and again.raw == cfg.raw
    cfg = load_config("paper")
    assert cfg != cfg.replace(**{"training.seed": 1})
    monkeypatch.chdir(tmp_path)
    assert absolute_paths({"cfg": cfg})["cfg"] is cfg  # nothing relative: the same object
    rel = load_config("paper", ['backend.fmu_path="l.fmu"'])
    out = absolute_paths({"cfg": rel, "episodes": 3})
    assert out["cfg"].backend.fmu_path == os.path.join(str(tmp_path), "l.fmu")
    assert rel.backend.fmu_path == "l.fmu"  # the driver's copy is left alone


class _FakeRay:
    """Stands in for ray.init: records the calls; a bad address fails."""

    def __init__(self):
        self.calls = []

    def is_initialized(self):
        return False

    def init(self, **kwargs):
        self.calls.append(kwargs)
        if "bad" in str(kwargs.get("address")):
            raise ConnectionError("Failed to connect to GCS at bad:1")


def test_ray_connects_to_a_running_cluster_without_an_address(monkeypatch):
    from minerail.experiments import parallel

    monkeypatch.setattr(parallel, "running_cluster", lambda: "127.0.0.1:6379")
    ray = _FakeRay()
    assert parallel.connect_ray(ray, None)
    assert [c.get("address") for c in ray.calls] == ["127.0.0.1:6379"]
    assert "num_cpus" not in ray.calls[0]


def test_ray_starts_a_private_instance_when_no_cluster_runs(monkeypatch):
    from minerail.experiments import parallel

    monkeypatch.setattr(parallel, "running_cluster", lambda: None)
    ray = _FakeRay()
    assert parallel.connect_ray(ray, None)
    assert [c.get("address") for c in ray.calls] == ["local"]
    assert ray.calls[0]["num_cpus"] >= 1


def test_a_stale_cluster_file_is_not_a_running_cluster(tmp_path, monkeypatch):
    import socket

    from minerail.experiments.parallel import running_cluster

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert running_cluster(str(tmp_path)) is None  # no file
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        port = srv.getsockname()[1]
        (tmp_path / "ray_current_cluster").write_text(f"127.0.0.1:{port}\n")
        assert running_cluster(str(tmp_path)) == f"127.0.0.1:{port}"
    # the cluster was killed: its file stays, its port is closed; the probe gives up at once
    # (a bounded connect, never the OS's default minutes: the timeout it passes is checked,
    # not the time it takes, which a loaded machine would stretch)
    seen = []
    real = socket.create_connection

    def probe(address, timeout=None, **kw):
        seen.append(timeout)
        return real(address, timeout=timeout, **kw)

    monkeypatch.setattr(socket, "create_connection", probe)
    assert running_cluster(str(tmp_path)) is None
    assert seen and all(t is not None and 0 < t <= 2.0 for t in seen), seen


def test_ray_bad_address_is_one_clear_error():
    import pytest

    from minerail.errors import ConfigError
    from minerail.experiments.parallel import connect_ray

    with pytest.raises(ConfigError, match="ray start --head"):
        connect_ray(_FakeRay(), "bad:1")
