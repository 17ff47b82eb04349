"""What backends declare (Capabilities), read instead of probed; one BackendChoice resolved once; one
slot loop for the backends that step physics between controller calls."""

import pathlib
import re

import pytest

from saps_mjx.backends.base import (BACKENDS, CPU_THREADS, Capabilities, capabilities_of, physics_backends,
                                    resolve_backend_name, resolve_choice, steps_host_environments)
from saps_mjx.core.run_settings import BackendChoice, RunSettings
from saps_mjx.scenes import get_scene, register_scene
from saps_mjx.scenes.pick_place import PickPlaceScene

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "saps_mjx"


def test_every_registered_backend_declares_its_capabilities():
    for name, entry in BACKENDS.items():
        assert isinstance(entry.capabilities, Capabilities), name
    assert [n for n in BACKENDS if capabilities_of(n).host_environments] == ["host", "libero"]
    assert physics_backends() == ("mujoco", "mjx", "warp", "mjx-warp")
    assert [n for n in BACKENDS if capabilities_of(n).records_traces] == ["mujoco", "warp"]
    assert [n for n in BACKENDS if capabilities_of(n).all_local_devices] == ["mjx"]
    assert [n for n in BACKENDS if capabilities_of(n).rows_depend_on_batch] == ["mjx"]  # never resized in a combination
    assert [n for n in BACKENDS if capabilities_of(n).extra == "warp"] == ["warp", "mjx-warp"]
    with pytest.raises(ValueError, match="unknown backend 'nope'"):
        capabilities_of("nope")


def test_a_made_backend_answers_for_itself():
    from saps_mjx.backends.mujoco_backend import MuJoCoBackend

    shared, apart = (MuJoCoBackend(get_scene("pick"), nthread=1, share_physics=s) for s in (True, False))
    try:
        assert shared.capabilities == capabilities_of("mujoco") and shared.capabilities.physics_on == CPU_THREADS
        assert not apart.capabilities.shares_physics and apart.capabilities.records_traces
        assert capabilities_of(apart) is not None and not steps_host_environments(apart)
        assert shared.physics_stats() == {"mujoco_warnings": {}}
    finally:
        shared.close()
        apart.close()


@pytest.mark.parametrize("value, parts, combination", [
    ("auto", ("auto",), False), ("mujoco", ("mujoco",), False), ("warp+mujoco", ("warp", "mujoco"), True),
    (("mjx", "mujoco"), ("mjx", "mujoco"), True), (["mujoco"], ("mujoco",), False)])
def test_a_backend_choice_is_made_from_what_a_run_is_given(value, parts, combination):
    choice = BackendChoice.of(value)
    assert choice.parts == parts and choice.is_combination == combination and choice.is_auto == (value == "auto")
    assert RunSettings(backend=value).backend == choice and BackendChoice.of(choice) is choice
    assert choice.label == "+".join(parts)


@pytest.mark.parametrize("bad", [(), 3, ("mujoco", 3), ""])
def test_a_bad_backend_is_refused_in_one_line(bad):
    with pytest.raises(ValueError, match=r"^backend: must be a backend name, a backend or a tuple of them, got "):
        RunSettings(backend=bad)


def test_auto_is_resolved_once_with_its_reason_and_a_resolved_choice_stays_as_it_is(monkeypatch, tmp_path):
    monkeypatch.setenv("SAPS_MJX_CACHE_DIR", str(tmp_path))  # nothing measured here: the kind of machine decides
    resolved = resolve_choice("auto")
    assert resolved.parts == ("mujoco",) and "CPU" in resolved.why and not resolved.is_auto
    assert resolve_choice(resolved) is resolved
    assert resolve_choice("warp+mujoco").why is None and resolve_backend_name(resolved) == "mujoco"
    with pytest.raises(ValueError, match="^backend: unknown backend 'nope'; choose one of mujoco, "):
        resolve_choice("mujoco+nope")
    with pytest.raises(ValueError, match="is a combination; one backend is needed here"):
        resolve_backend_name("warp+mujoco")


def test_only_host_backends_step_environments_in_python():
    assert steps_host_environments("libero") and steps_host_environments("host")
    assert not any(steps_host_environments(c) for c in ("auto", "mujoco", "warp+mujoco", BackendChoice()))


def test_one_slot_loop_serves_the_c_engine_warp_and_the_host_backend():
    from saps_mjx.backends.host_backend import HostRollout
    from saps_mjx.backends.mujoco_backend import EngineRollout
    from saps_mjx.backends.slots import SlotRollout

    for rollout in (EngineRollout, HostRollout):
        assert issubclass(rollout, SlotRollout)
        assert rollout.stream is SlotRollout.stream and rollout.controller_step is SlotRollout.controller_step


# What probing a backend, a rollout or a policy looks like; each is a declaration now.
PROBES = re.compile(r"""(getattr|hasattr)\(\s*[\w.]*(backend|rollout|policy|roller)\b\s*,|HOST_BACKENDS"""
                    r"""|name [!=]= "(mujoco|mjx|warp|mjx-warp|host|libero)"|"share_physics\"""")


def test_nothing_in_the_package_probes_a_backend_a_rollout_or_a_policy():
    found = [f"{path.relative_to(PACKAGE)}:{i}: {line.strip()}" for path in sorted(PACKAGE.rglob("*.py"))
             for i, line in enumerate(path.read_text().splitlines(), 1) if PROBES.search(line)]
    assert found == []


@register_scene("test-capabilities-host-pick")
class NoEnvironments(PickPlaceScene):
    """The host backend's scene contract, without environments to step (the test steps none)."""

    name = "test-capabilities-host-pick"
    n_sensordata = property(lambda self: self.model.nsensordata)

    def host_adapter(self):
        return None


def test_a_backend_that_records_no_traces_refuses_one_before_any_step():
    from saps_mjx.backends.host_backend import HostBackend
    from saps_mjx.rollout.setup import set_up

    backend = HostBackend(get_scene("test-capabilities-host-pick"), n_workers=0)
    assert not backend.capabilities.records_traces and backend.capabilities.host_environments
    with set_up("test-capabilities-host-pick", backend=backend) as setup:
        with pytest.raises(ValueError, match=r"^trace: the host backend does not record traces \(render and "):
            next(setup.rollout().stream([(None, None)], trace=[]))
