"""MJX's traced program kept between runs (saps_mjx/backends/traced_program_cache.py): its key says what the
program was traced from, a kept program runs in a new process as exported, and a bad file is a miss.
(The real study program kept and run again, rows identical, is checked in test_mjx_devices.py.)"""

import ast
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.backends import xla_cache, traced_program_cache
from saps_mjx.backends.mjx_backend import StreamedRollout
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.rollout.setup import set_up_study
from saps_mjx.sim.study import MethodSpec
from tests.helpers import small_study

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def own_cache(tmp_path):
    """A persistent cache of the test's own, the session's restored after it (conftest)."""
    xla_cache.enable(tmp_path / "jax")
    yield tmp_path / "jax"
    xla_cache.enable(os.environ[xla_cache.CACHE_DIR_ENV])


def test_a_digest_changes_with_every_part_and_its_boundaries():
    base = traced_program_cache.digest(["ab", b"c", np.arange(3, dtype=np.int32)])
    assert base == traced_program_cache.digest(["ab", b"c", np.arange(3, dtype=np.int32)])
    others = [["ab", b"d", np.arange(3, dtype=np.int32)], ["a", b"bc", np.arange(3, dtype=np.int32)],
              ["ab", b"c", np.arange(3, dtype=np.int64)], ["ab", b"c", np.arange(3, dtype=np.int32).reshape(3, 1)]]
    assert len({base, *(traced_program_cache.digest(p) for p in others)}) == 5


KEEP = """
import sys
import jax, jax.numpy as jnp
from saps_mjx.backends import xla_cache, traced_program_cache
xla_cache.enable(sys.argv[1])
x = jnp.array([[4.0, 2.0], [2.0, 3.0]])
f = lambda a: jax.scipy.linalg.solve_triangular(jnp.linalg.cholesky(a), jnp.ones(2), lower=True)
if sys.argv[2] == "store":
    traced_program_cache.store("k", traced_program_cache.export(jax.jit(f), [x]))
    print(list(map(float, f(x))))
else:
    exported = traced_program_cache.load("k")
    traced_program_cache.prepare_kernels(jax.devices()[0])
    print(list(map(float, jax.jit(exported.call)(x))))
"""


def test_a_kept_program_runs_in_a_new_process_as_it_was_exported(tmp_path):
    """The loading process never lowers a Cholesky factor or a triangular solve itself (a kept program
    skips its trace): without prepare_kernels, jaxlib 0.6's LAPACK kernels segfault there."""
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    run = lambda mode: subprocess.run([sys.executable, "-c", KEEP, str(tmp_path), mode], env=env, cwd=ROOT,
                                      capture_output=True, text=True, timeout=300)
    stored = run("store")
    assert stored.returncode == 0, stored.stderr[-2000:]
    assert list((tmp_path / traced_program_cache.FOLDER).iterdir()) == [tmp_path / traced_program_cache.FOLDER / "k.exported"]
    loaded = run("load")
    assert loaded.returncode == 0, loaded.stderr[-2000:]
    assert loaded.stdout == stored.stdout and len(ast.literal_eval(loaded.stdout)) == 2


def test_a_damaged_or_missing_program_is_a_miss_and_nothing_is_kept_with_the_cache_off(own_cache):
    assert traced_program_cache.folder() == own_cache / traced_program_cache.FOLDER
    assert traced_program_cache.load("absent") is None
    exported = traced_program_cache.export(jax.jit(lambda a: a * 2), [jnp.ones(3)])
    assert traced_program_cache.store("good", exported)
    assert traced_program_cache.load("good").in_avals == exported.in_avals
    (own_cache / traced_program_cache.FOLDER / "bad.exported").write_bytes(b"\x00 not a program")
    assert traced_program_cache.load("bad") is None
    xla_cache.disable()
    assert traced_program_cache.folder() is None and traced_program_cache.load("good") is None
    assert not traced_program_cache.store("other", exported)
    assert not (own_cache / traced_program_cache.FOLDER / "other.exported").exists()


def key_of(study, slots=4, model_change=None):
    """The key StreamedRollout gives ``study``'s program for ``slots`` slots (nothing is compiled)."""
    setup = set_up_study(study, "mjx")
    if model_change:
        setup.backend.mx = setup.backend.mx.replace(opt=setup.backend.mx.opt.replace(**model_change))
    cells, meta = build_cells(study, setup.scene)
    spec = jax.tree.map(lambda x: x[0], chunk_specs(cells, study.seed, study.episodes, 0, 1, len(meta) * study.episodes))
    return StreamedRollout(setup.backend, setup.controller, setup.horizon, keep_program=True).program_key(slots, spec)


KEY = """
from saps_mjx.backends import xla_cache
xla_cache.enable()  # the session's cache: a key is given only with a persistent cache on
from tests.helpers import small_study
from tests.test_traced_program_cache import key_of
print(key_of(small_study(methods=("policy", "cosine"), episodes=2)))
"""


def test_the_key_repeats_across_processes_and_changes_with_what_the_program_is_traced_from():
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    other_process = subprocess.Popen([sys.executable, "-c", KEY], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
    study = small_study(methods=("policy", "cosine"), episodes=2)
    key = key_of(study)
    # The methods and their parameters are the episodes' arguments: one program serves a sweep of them.
    assert key_of(study.replace(methods=(study.methods[0], MethodSpec("cosine", k=3.0)))) == key
    assert key_of(small_study(methods=("policy", "cosine", "takeover"), episodes=2)) == key
    changed = {  # what the program is traced from: the policy (its weights), the horizon, the slots
        "learned policy": key_of(study.replace(policy="learned")),
        "longer horizon": key_of(study.replace(time_limit_scale=2.0)),
        "slots": key_of(study, slots=5),
    }
    assert len({key, *changed.values()}) == 4, changed
    assert key is not None and key_of(study, model_change={"iterations": 2}) is None  # a replaced model: not kept
    out, err = other_process.communicate(timeout=300)
    assert other_process.returncode == 0, err[-2000:]
    assert out.strip() == key
