"""Workers launched on the engines users have: a SLURM job array's script, and worker tasks on a Ray
cluster (started here on this machine: a head and two worker nodes) with one worker killed mid-chunk."""

import os
import shlex
import subprocess
import sys
import textwrap

import pytest

from saps_mjx.store import chunk_store
from saps_mjx.cli import main
from sweep_helpers import tiny_sweep_toml

HOOKS = os.path.join(os.path.dirname(__file__), "fault_hooks")
WORKER = ["--backend", "mujoco", "--batch-size", "1"]  # chunks of one episode: 6 chunks


def _config(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(textwrap.dedent(tiny_sweep_toml(3)))
    return path


def test_slurm_writes_a_job_array_of_workers_and_prints_the_sbatch_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "store"
    _config(tmp_path)
    assert main(["sweep", "tiny.toml", "--out", "store", *WORKER, "--workers", "4",
                 "--slurm"]) == 0
    script = out / "slurm" / "sweep.sbatch"
    assert capsys.readouterr().out.strip() == f"sbatch {script}"
    text = script.read_text()
    assert "#SBATCH --array=0-3" in text and f"#SBATCH --output={out}/slurm/worker_%A_%a.log" in text
    assert f"cd {tmp_path}" in text and os.access(script, os.X_OK)
    exec_line = next(line for line in text.splitlines() if line.startswith("exec "))
    assert shlex.split(exec_line)[1:] == [sys.executable, "-m", "saps_mjx.cli", "sweep", "tiny.toml", "--out",
                                          "store", *WORKER, "--quiet", "--wait"]
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
    assert not (out / "sweep.json").exists() and not list((out / "chunks").glob("*"))  # nothing run


def test_slurm_refuses_a_bad_config_before_writing_a_script(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(tiny_sweep_toml(3).replace("episodes = 3", "episodes = 0"))
    assert main(["sweep", str(bad), "--out", str(tmp_path / "store"), "--slurm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episodes" in err[0] and not (tmp_path / "store" / "slurm").exists()


def test_slurm_and_ray_are_one_or_the_other(tmp_path, capsys):
    assert main(["sweep", str(_config(tmp_path)), "--slurm", "--ray", "auto"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


def _ray():
    """Ray, or a skip with the reason -- a failure where SAPS_MJX_REQUIRE_RAY=1 says it must be there."""
    try:
        import ray
        from ray.cluster_utils import Cluster
    except ImportError as exc:
        if os.environ.get("SAPS_MJX_REQUIRE_RAY") == "1":
            pytest.fail(f"SAPS_MJX_REQUIRE_RAY=1 but Ray does not import ({exc}); pip install 'saps-mjx[ray]'")
        pytest.skip("Ray is not installed (pip install 'saps-mjx[ray]'; SAPS_MJX_REQUIRE_RAY=1 makes this fail)")
    return ray, Cluster


def test_ray_refuses_an_unreachable_cluster_in_one_line(tmp_path, capsys):
    _ray()
    assert main(["sweep", str(_config(tmp_path)), "--out", str(tmp_path / "store"), *WORKER, "--workers", "2",
                 "--ray", "127.0.0.1:1"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and "--ray: cannot join the Ray cluster at '127.0.0.1:1'" in err[0]
    assert not (tmp_path / "store" / "sweep.json").exists()


@pytest.mark.slow  # a Ray cluster of three nodes and three worker processes: about a minute on two cores
def test_a_sweep_on_a_ray_cluster_with_a_worker_killed_writes_the_same_episodes_as_one(tmp_path, monkeypatch):
    _, Cluster = _ray()
    cfg = _config(tmp_path)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "one"), *WORKER, "--quiet"]) == 0
    marker = tmp_path / "killed"
    # the nodes' processes (and so the Ray workers) start with the fault hook and the marker
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [HOOKS, os.environ.get("PYTHONPATH")])))
    monkeypatch.setenv("SAPS_MJX_TEST_KILL_MARKER", str(marker))
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})  # tasks run on the worker nodes
    try:
        for _ in range(2):
            cluster.add_node(num_cpus=1)
        out = tmp_path / "ray"
        assert main(["sweep", str(cfg), "--out", str(out), *WORKER, "--workers", "2", "--ray",
                     cluster.address]) == 0
    finally:
        cluster.shutdown()
    pid, chunk = map(int, marker.read_text().split())  # one Ray worker died, in chunk ``chunk``
    one, ray_store = chunk_store.Store(tmp_path / "one"), chunk_store.Store(out)
    assert (out / "episodes.csv").read_bytes() == (one.root / "episodes.csv").read_bytes()
    assert ray_store.check(ray_store.header()).valid == set(range(6))
    for index in range(6):
        assert ray_store.chunk_path(index).read_bytes() == one.chunk_path(index).read_bytes()
    assert (ray_store.chunk_dir / f".chunk_{chunk:06d}.parquet.killed.tmp").exists()
    assert not list(ray_store.chunk_dir.glob("*.claim"))
