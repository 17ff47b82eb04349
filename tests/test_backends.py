"""The MJX and MuJoCo C-engine backends step the same physics from the same state."""

import os

import jax
import jax.numpy as jnp
import numpy as np

import pytest

from saps_mjx.backends.mjx_backend import MJXBackend
from saps_mjx.backends.mujoco_backend import MuJoCoBackend
from saps_mjx.scenes import get_scene

STEPS = 12


def _commands(scene):
    """Move the tcp down and sideways at 0.1 m/s, closing the gripper half way through."""
    tcp, quat = scene.start_target()
    out = []
    for t in range(STEPS):
        tcp = tcp + jnp.array([0.0, -0.1, -0.1]) * scene.ctrl_dt
        out.append(scene.command(tcp, quat, jnp.float32(1.0 if t >= STEPS // 2 else 0.0)))
    return out


@pytest.mark.slow
def test_backends_agree_over_a_short_horizon():
    scene = get_scene("pick")
    variant = jax.tree.map(lambda x: x[0], scene.variant_params())
    init = scene.reset(jax.random.PRNGKey(0), variant)
    cmds = _commands(scene)

    cpu = MuJoCoBackend(scene, nthread=1)
    np_init = jax.device_get(init)
    states, sensors = cpu.initial_states(*(np.asarray(x)[None] for x in
                                           (np_init.qpos, np_init.qvel, np_init.mocap_pos, np_init.mocap_quat,
                                            np_init.ctrl)))
    buffers = cpu._buffers(1)
    c_traj = []
    for cmd in cmds:
        controls = np.concatenate([np.asarray(cmd.ctrl), np.asarray(cmd.mocap_pos).ravel(),
                                   np.asarray(cmd.mocap_quat).ravel()])[None].astype(np.float64)
        states, sensors = cpu.physics_step(states, controls, *buffers)
        states, sensors = states.copy(), sensors.copy()
        c_traj.append(sensors[0])
    cpu.close()

    # MJX as a study runs it (a batch, here of one: blank data, the forward pass, batched control
    # steps), in one program so that the test pays one MJX compile.
    mjx_be = MJXBackend(scene)
    batched_cmds = jax.tree.map(lambda *x: jnp.stack(x)[:, None], *cmds)  # (step, episode, ...)

    def rollout(init, cmds):
        d = mjx_be.forward_batch(jax.tree.map(lambda x: x[None], mjx_be.blank_data(init)))
        return jax.lax.scan(lambda d, cmd: (lambda d: (d, d.sensordata[0]))(mjx_be.physics_steps(d, cmd)), d, cmds)[1]
    m_traj = list(np.asarray(jax.jit(rollout)(init, batched_cmds)))

    c_obs = [scene.observe(jnp.asarray(s)) for s in c_traj]
    m_obs = [scene.observe(jnp.asarray(s)) for s in m_traj]
    tcp_err = max(float(jnp.linalg.norm(a.tcp_pos - b.tcp_pos)) for a, b in zip(c_obs, m_obs))
    obj_err = max(float(jnp.linalg.norm(a.objects - b.objects)) for a, b in zip(c_obs, m_obs))
    finger_err = max(float(jnp.max(jnp.abs(a.fingers - b.fingers))) for a, b in zip(c_obs, m_obs))
    # Stated tolerance: 2 mm for the tcp and the box, 1 mm for the fingers over 0.6 s.
    assert tcp_err < 2e-3 and obj_err < 2e-3 and finger_err < 1e-3, (tcp_err, obj_err, finger_err)
    # and the motion was real (the test would pass trivially if nothing moved)
    assert float(jnp.linalg.norm(c_obs[-1].tcp_pos - c_obs[0].tcp_pos)) > 0.05


# ---- the C engine's scheduler (continuous batching) -------------------------------------------
def _grid_blocks(study, scene, slots):
    """The study's grid as blocks of ``slots`` specs with their flat ids (the last block padded)."""
    from saps_mjx.rollout.grid import build_cells, chunk_specs

    cells, meta = build_cells(study, scene)
    total = len(meta) * study.episodes
    return [(chunk_specs(cells, study.seed, study.episodes, s, slots, total), np.arange(s, min(s + slots, total)))
            for s in range(0, total, slots)], total


def _greedy_makespan(durations, slots: int) -> int:
    """Control-step calls a scheduler needs that starts each episode, in order, in the first free slot."""
    free_at = [0] * slots
    for d in durations:
        free_at[free_at.index(min(free_at))] += d
    return max(free_at)


# The scheduler's tests run the pick scene's default controller at one slot count, so that its programs
# (compiled for a batch: about 10 CPU s each new size) are compiled once for both.
SLOTS = 6


@pytest.mark.slow
def test_scheduler_steps_only_live_episodes_and_refills_slots_at_once():
    """Physics is stepped exactly for the control steps each episode was live; a finished episode's
    slot takes the next episode at the next control step (as many step calls as a greedy schedule)."""
    from saps_mjx.rollout.setup import set_up_study
    from tests.helpers import small_study

    study = small_study(methods=("policy", "cosine"), variants=("nominal", "d0.29_dx-0.08_dy-0.28"), episodes=3)
    with set_up_study(study, "mujoco") as setup:
        setup.backend.share_physics = False  # every live step stepped, in grid order (sharing: the next test)
        run = setup.rollout()
        stepped, calls = [], [0]
        physics_step, step = setup.backend.physics_step, run.programs["step"]
        setup.backend.physics_step = lambda states, *a: stepped.append(len(states)) or physics_step(states, *a)
        run.programs["step"] = lambda *a: calls.__setitem__(0, calls[0] + 1) or step(*a)
        blocks, total = _grid_blocks(study, setup.scene, SLOTS)
        results = {}
        for ids, out in run.stream(blocks):
            results.update({int(i): int(s) for i, s in zip(ids, out["steps"])})
    assert sorted(results) == list(range(total)) and total > SLOTS  # more episodes than slots: refills
    steps = [results[i] for i in range(total)]
    assert sum(stepped) == sum(steps)  # no physics for finished episodes
    # an episode occupies its slot for its live steps and the step that found it done
    assert calls[0] == _greedy_makespan([min(s + 1, setup.horizon) for s in steps], SLOTS)


def test_shared_physics_gives_the_same_numbers_for_less_physics():
    """The methods of one (variant, episode) start from one state and agree while the operator is idle:
    stepping bit-identical slots once gives every episode the same numbers as stepping each, with
    fewer physics rows; every live step is either stepped or a copy; groups of equal keys take slots
    together, also on refills (more episodes than slots)."""
    from saps_mjx.rollout.setup import set_up_study
    from tests.helpers import small_study

    study = small_study(methods=("policy", "cosine", "takeover"), variants=("nominal", "d0.29_dx-0.08_dy-0.28"),
                        episodes=3)
    results, counts = {}, {}
    for share in (False, True):
        with set_up_study(study, "mujoco") as setup:
            setup.backend.share_physics = share
            run = setup.rollout()
            blocks, total = _grid_blocks(study, setup.scene, SLOTS)
            out = {int(i): {f: np.asarray(v)[j] for f, v in o.items()}
                   for ids, o in run.stream(blocks) for j, i in enumerate(ids)}
            results[share], counts[share] = out, (run.rows_stepped, run.rows_shared)
    assert sorted(results[True]) == list(range(total))
    for i in range(total):
        for field, value in results[False][i].items():
            assert np.array_equal(value, results[True][i][field]), (i, field)
    live_steps = sum(int(r["steps"]) for r in results[True].values())
    assert counts[False] == (live_steps, 0)
    stepped, shared = counts[True]
    assert stepped + shared == live_steps and shared > 0.1 * live_steps, counts  # 0.18 when written


def test_slots_round_up_to_a_few_program_shapes():
    """Every batch keeps its never-used tail; small batches share a few power-of-two slot counts, and a
    big one never has a quantum of spare slots or more."""
    from saps_mjx.backends.slots import SLOT_QUANTUM, TAIL_SLOTS, slot_count

    sizes = range(1, 2000)
    assert all(slot_count(u) >= u + TAIL_SLOTS for u in sizes)
    assert all(slot_count(u) - u - TAIL_SLOTS < SLOT_QUANTUM for u in sizes)
    assert sorted({slot_count(u) for u in range(1, 481)}) == [64, 128, 256, 384, 512]
    assert slot_count(500) == 640  # the C engine's default batch: 108 spare slots


def test_set_ups_of_one_structure_share_their_controller_and_its_programs():
    """Set-ups of the same scene, policy, operator and step limit roll out with one controller, and its
    rollouts with one set of jitted programs (each its own dict of them); another step limit, a
    changed registry or a learned policy (its weights are read from a file) gets a new controller."""
    from saps_mjx.core.registry import Registry
    from saps_mjx.rollout.setup import set_up

    with set_up("pick", backend="mujoco") as a, set_up("pick", backend="mujoco") as b:
        assert a.controller is b.controller
        run_a, run_b = a.rollout(), b.rollout()
        assert run_a.programs is not run_b.programs and run_a.programs["step"] is run_b.programs["step"]
    with set_up("pick", backend="mujoco", time_limit_scale=0.5) as other:
        assert other.controller is not a.controller
    Registry("test-only").register("changed", object())  # any registry changing: nothing kept holds
    with set_up("pick", backend="mujoco") as after:
        assert after.controller is not a.controller
        assert after.rollout().programs["step"] is not run_a.programs["step"]
    with set_up("pick", policy="learned", backend="mujoco") as c:
        with set_up("pick", policy="learned", backend="mujoco") as d:
            assert c.controller is not d.controller


def test_identical_rows_and_take_order():
    from saps_mjx.backends.mujoco_backend import identical_rows, take_order

    a = np.array([[1.0, 2.0], [0.5, 0.0], [1.0, 2.0], [1.0, -0.0]])
    first, inverse = identical_rows(a, np.array([[7], [7], [7], [7]]))
    assert sorted(first.tolist()) == [0, 1, 3]  # -0.0 differs from 0.0 bit for bit: not shared
    assert (a[first][inverse] == a).all() and inverse[0] == inverse[2]
    _, split = identical_rows(a, np.array([[7], [7], [8], [7]]))  # other command, other row
    assert split[0] != split[2]
    keys = np.array([[0, 1], [0, 2], [0, 1], [9, 9], [0, 2], [0, 1]], np.uint32)
    waiting = np.array([True, True, True, True, True, False])
    order, group = take_order(keys, waiting)
    assert order.tolist() == [0, 2, 1, 4, 3] and group.tolist() == [0, 0, 1, 1, 2]


@pytest.mark.slow
def test_every_slot_computes_the_same_numbers():
    """One episode in every slot of a batch, and alone: the same numbers, bit for bit, on programs of
    different slot counts (XLA computes a batch's last elements on another code path; this episode's
    path length differs there in the last bit unless the batch ends in unused slots)."""
    from saps_mjx.rollout.grid import build_cells, chunk_specs
    from saps_mjx.rollout.setup import set_up_study
    from tests.helpers import small_study

    study = small_study(methods=("cosine",), variants=("d0.26_dx+0.20_dy-0.16",), episodes=3)
    with set_up_study(study, "mujoco") as setup:
        cells, _ = build_cells(study, setup.scene)
        one = chunk_specs(cells, study.seed, 3, 2, 1, 3)
        run = setup.rollout()
        alone = run(one)
        many = run(jax.tree.map(lambda x: np.repeat(np.asarray(x), 100, axis=0), one))  # 4x the slots of one
    for field, values in many.items():
        assert (values == alone[field][0]).all(), field


# ---- the persistent compilation cache -------------------------------------------------------
@pytest.fixture
def restore_cache():
    from saps_mjx.backends import xla_cache

    yield xla_cache
    xla_cache.enable(os.environ[xla_cache.CACHE_DIR_ENV])  # back to the session's (conftest)


def test_cache_folder_from_the_environment(monkeypatch, tmp_path):
    from saps_mjx.backends import xla_cache

    monkeypatch.delenv(xla_cache.CACHE_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert xla_cache.default_dir() == tmp_path / "xdg" / "saps-mjx" / "jax"
    monkeypatch.setenv(xla_cache.CACHE_DIR_ENV, str(tmp_path / "mine"))
    assert xla_cache.default_dir() == tmp_path / "mine"
    for value, off in (("1", True), ("yes", True), ("0", False), ("", False)):
        monkeypatch.setenv(xla_cache.NO_CACHE_ENV, value)
        assert xla_cache.off_by_environment() is off
    monkeypatch.setenv(xla_cache.NO_CACHE_ENV, "1")
    assert xla_cache.enable(tmp_path / "unused") is None and not (tmp_path / "unused").exists()


def test_a_second_compile_comes_from_the_cache(restore_cache, monkeypatch, tmp_path):
    cache = restore_cache
    monkeypatch.delenv(cache.NO_CACHE_ENV, raising=False)
    assert cache.enable(tmp_path / "jax") == tmp_path / "jax"
    assert cache.active_dir() == str(tmp_path / "jax")

    x = np.ones(7, np.float32)

    def compile_once():  # a fresh function each time: nothing is reused in memory
        return jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0).lower(x).compile()

    before = cache.counts()
    compile_once()
    written = cache.counts()
    compile_once()
    after = cache.counts()
    assert written["misses"] == before["misses"] + 1 and any((tmp_path / "jax").iterdir())
    assert after["hits"] == written["hits"] + 1 and after["misses"] == written["misses"]


def test_an_unusable_cache_folder_is_one_line(restore_cache, monkeypatch, tmp_path):
    cache = restore_cache
    monkeypatch.delenv(cache.NO_CACHE_ENV, raising=False)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match=cache.CACHE_DIR_ENV):
        cache.enable(tmp_path / "file" / "jax")


def test_gpu_kernels_are_asked_to_be_deterministic():
    import saps_mjx

    flag = saps_mjx.DETERMINISTIC_FLAG
    assert saps_mjx.deterministic_xla_flags("") == flag
    assert saps_mjx.deterministic_xla_flags("--xla_force_host_platform_device_count=4").split() == \
        ["--xla_force_host_platform_device_count=4", flag]
    # The user's own choice and the opt-out are left alone.
    assert saps_mjx.deterministic_xla_flags("--xla_gpu_deterministic_ops=false") == "--xla_gpu_deterministic_ops=false"
    assert saps_mjx.deterministic_xla_flags("", opt_out="1") == ""
    assert saps_mjx.deterministic_xla_flags("", opt_out="0") == flag
    assert saps_mjx.gpu_deterministic(flag) and not saps_mjx.gpu_deterministic("--xla_gpu_deterministic_ops=false")
    assert saps_mjx.gpu_deterministic()  # this process: imported before JAX started (conftest imports nothing first)


@pytest.mark.parametrize("opt_out", ["", "1"])
def test_the_flag_is_set_before_the_first_scene_starts_jax(opt_out):
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["SAPS_MJX_GPU_NONDETERMINISTIC"] = opt_out
    # Importing sets nothing; setting a scene up (what a study's lookup and every set-up do first) is
    # the first JAX work, and the flag comes before it.
    code = ("import os, saps_mjx, saps_mjx.scenes as s; print('XLA_FLAGS' in os.environ); "
            "s.get_scene('pick'); from jax._src import xla_bridge; "
            "print(xla_bridge.backends_are_initialized(), repr(os.environ['XLA_FLAGS']), "
            "saps_mjx.use_deterministic_gpu_kernels())")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == (["False", "True", "''", "False"] if opt_out else
                           ["False", "True", "'--xla_gpu_deterministic_ops=true'", "True"])
    # Asked after JAX started its backends, the flag cannot reach them: said, not assumed.
    late = "import jax; jax.devices(); import saps_mjx; print(saps_mjx.use_deterministic_gpu_kernels())"
    env["SAPS_MJX_GPU_NONDETERMINISTIC"] = ""
    assert subprocess.run([sys.executable, "-c", late], env=env, capture_output=True, text=True,
                          check=True).stdout.split()[-1] == "False"


def test_the_command_line_sets_the_flag_before_a_command_runs():
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "SAPS_MJX_GPU_NONDETERMINISTIC")}
    # --help ends the command (SystemExit) right after the flag is set, before any command's work.
    code = ("import contextlib, io, os, saps_mjx.cli; print('XLA_FLAGS' in os.environ)\n"
            "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
            "    saps_mjx.cli.main(['--help'])\n"
            "print(os.environ['XLA_FLAGS'], saps_mjx.use_deterministic_gpu_kernels())")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "--xla_gpu_deterministic_ops=true", "True"]


def test_an_episode_whose_physics_goes_nan_ends_as_diverged_at_that_step():
    """Non-finite physics (what a blown-up MJX or Warp slot gives) ends its episode as diverged at the
    step that sees it; the episode beside it is untouched. The controller's check is the same code
    on every backend, and every backend latches an episode's results at the step that finds it done."""
    from saps_mjx.rollout.setup import set_up_study
    from tests.helpers import small_study

    study = small_study(methods=("policy",), variants=("nominal",), episodes=2)
    runs = {}
    for poison in (False, True):
        with set_up_study(study, "mujoco") as setup:
            setup.backend.share_physics = False  # slot 0 holds episode 0 at every step
            physics_step, calls = setup.backend.physics_step, [0]

            def poisoned(states, controls, out_state, out_sensor, physics_step=physics_step, calls=calls):
                state, sensors = physics_step(states, controls, out_state, out_sensor)
                calls[0] += 1
                if poison and calls[0] == 5:
                    sensors[0] = np.nan  # episode 0's observation after its 5th control step
                return state, sensors
            setup.backend.physics_step = poisoned
            blocks, _ = _grid_blocks(study, setup.scene, 2)
            runs[poison] = {int(i): {f: np.asarray(v)[j] for f, v in o.items()}
                            for ids, o in setup.rollout().stream(blocks) for j, i in enumerate(ids)}
    clean, poisoned_run = runs[False], runs[True]
    assert clean[0]["success"] and not clean[0]["diverged"] and clean[0]["steps"] > 6
    assert poisoned_run[0]["diverged"] and not poisoned_run[0]["success"]
    assert poisoned_run[0]["steps"] == 5  # its five steps count; the next observed the NaN and ended it
    assert {f: v.tolist() for f, v in poisoned_run[1].items()} == {f: v.tolist() for f, v in clean[1].items()}
