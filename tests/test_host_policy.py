"""A user's host policy that answers badly or raises stops the run with one line naming it, the scene and
the episode; a run writes nothing, a sweep keeps its finished chunks and resumes."""

import numpy as np
import pytest

from saps_mjx.backends.mujoco_backend import EngineRollout
from saps_mjx.store.chunk_store import CHUNK_SUFFIX, Store
from saps_mjx.cli import main
from saps_mjx.cli.common import callback_error
from saps_mjx.core.faults import EpisodeFault, describe_episodes
from saps_mjx.policies import register_host_policy
from saps_mjx.policies.host import HostInputs, HostPolicyError, checked_chunks, host_policy
from sweep_helpers import tiny_sweep_toml


def test_a_chunk_of_the_wrong_shape_or_with_nan_is_refused_in_one_line():
    good = np.zeros((2, 10, 7))
    assert checked_chunks("mine", good, 2, 10).shape == (2, 10, 7)
    assert checked_chunks("mine", np.zeros((10, 7)), 1, 10).shape == (1, 10, 7)  # one episode, no batch axis
    for answer, says in ((np.zeros((2, 3)), "returned shape (2, 3) for 2 observation(s)"),
                         (np.zeros((3, 10, 7)), "returned shape (3, 10, 7)"),
                         (np.where(np.arange(2)[:, None, None] == 1, np.nan, good), "NaN or infinite actions for 1 of 2")):
        with pytest.raises(HostPolicyError) as caught:
            checked_chunks("mine", answer, 2, 10)
        assert str(caught.value).startswith("policy 'mine': ") and says in str(caught.value)
        assert "\n" not in str(caught.value)


def test_the_message_of_an_error_inside_a_callback_is_found():
    wrapped = RuntimeError("INTERNAL: CpuCallback error calling callback: Traceback (most recent call last):\n"
                           '  File "x.py", line 1, in f\nValueError: policy \'mine\': returned shape (2, 3)\n')
    assert callback_error(wrapped) == "policy 'mine': returned shape (2, 3)"
    assert callback_error(RuntimeError("out of memory")) is None


def test_a_policy_that_returns_nan_stops_the_run_with_one_line(tmp_path, capsys):
    register_host_policy("test-nan-policy", lambda obs: np.full((len(obs["tcp_pos"]), 10, 7), np.nan, np.float32))
    out = tmp_path / "out"
    rc = main(["run", "--policy", "test-nan-policy", "--methods", "policy", "--variants", "nominal",
               "--episodes", "1", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1, err
    # the policy sees only the slots that hold an episode: the one episode of the run
    assert err[-1] == ("saps-mjx: error: policy 'test-nan-policy': returned NaN or infinite actions for 1 of 1 "
                       "observation(s) (scene 'pick', variant 'nominal', method 'policy', episode 0, seed 0)")
    assert "Traceback" not in "\n".join(err) and not out.exists()


def test_a_refused_answer_or_an_exception_names_the_slots_of_its_episodes():
    def nan_for_the_second(observation):
        chunks = np.zeros((len(observation["tcp_pos"]), 10, 7))
        chunks[1:2] = np.nan
        return chunks

    old, observation = np.zeros((4, 10, 7), np.float32), {"tcp_pos": np.zeros((4, 3))}
    for fn, says, slots in ((nan_for_the_second, "returned NaN or infinite actions for 1 of 2", [3]),
                            (lambda o: 1 / 0, "raised ZeroDivisionError: division by zero", [1, 3])):
        policy = host_policy("mine", fn)(None)
        inputs = HostInputs()
        policy.take_host_inputs(inputs)
        with pytest.raises(HostPolicyError) as caught:
            policy.call_replanning(np.array([False, True, False, True]), old, observation)
        assert str(caught.value).startswith("policy 'mine': ") and says in str(caught.value)
        assert inputs.take_fault_slots().tolist() == slots and inputs.take_fault_slots() is None  # told once


class FailingStep:
    """A rollout's step program that fails as jaxlib reports a host callback's error."""

    def __init__(self, inputs, fault_slots):
        self.inputs, self.fault_slots = inputs, fault_slots

    def __call__(self, *args):
        self.inputs.fault_slots = self.fault_slots
        raise RuntimeError("INTERNAL: CpuCallback error calling callback: Traceback (most recent call last):\n"
                           "ValueError: something went wrong\n")


@pytest.mark.parametrize("fault_slots, reason, episodes", [
    (np.array([2]), "something went wrong", [7]),  # our check's refusal: its episode
    # a JAX policy's own callback: every episode in flight
    (None, "policy 'mine': a host callback in its step failed: something went wrong", [5, 7])])
def test_a_failing_callback_stops_the_step_with_the_episodes_it_hit(fault_slots, reason, episodes):
    rollout = EngineRollout.__new__(EngineRollout)  # its step alone: no scene, nothing compiled
    rollout.inputs, rollout.policy_name = HostInputs(), "mine"
    rollout.programs = {"step": FailingStep(rollout.inputs, fault_slots)}
    with pytest.raises(EpisodeFault) as caught:
        rollout.controller_step(None, None, np.zeros((4, 1)), np.array([5, -1, 7, -1]))
    assert caught.value.reason == reason and caught.value.episodes.tolist() == episodes
    assert rollout.inputs.live_slots.tolist() == [True, False, True, False]


def test_where_a_fault_happened_names_the_first_episode_and_counts_the_others():
    first = {"scene": "pick", "variant": "nominal", "method": "cosine", "episode": 3, "seed": 1}
    assert describe_episodes(first, 0) == "scene 'pick', variant 'nominal', method 'cosine', episode 3, seed 1"
    assert describe_episodes(first, 2).endswith("seed 1; and 2 more episode(s)")
    assert str(EpisodeFault("policy 'p': broke", [4], "scene 'pick'")) == "policy 'p': broke (scene 'pick')"


def test_a_sweep_stopped_by_a_raising_policy_keeps_its_chunks_and_resumes(tmp_path, capsys):
    store = tmp_path / "store"
    broken = {"now": True}

    def fails_after_the_first_chunk(observation):  # raises once a chunk is in the store, while told to
        if broken["now"] and any((store / "chunks").glob("chunk_*" + CHUNK_SUFFIX)):
            raise RuntimeError("the model server went away")
        return np.zeros((len(observation["tcp_pos"]), 10, 7))

    register_host_policy("test-flaky-policy", fails_after_the_first_chunk)
    config = tmp_path / "tiny.toml"
    config.write_text('policy = "test-flaky-policy"\n' + tiny_sweep_toml(1))  # 2 chunks of one episode
    argv = ["sweep", str(config), "--out", str(store), "--batch-size", "1", "--quiet"]
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1, err
    assert err[-1] == ("saps-mjx: error: policy 'test-flaky-policy': raised RuntimeError: the model server went "
                       "away (scene 'pick', variant 'nominal', method 'takeover', episode 0, seed 1); the 1 "
                       f"finished chunks are kept in {store}: run the same command again to resume")
    assert Store(store).done_chunks() == {0} and not list((store / "chunks").glob("*.claim"))
    broken["now"] = False
    assert main(argv) == 0
    assert "(1 were there already, 1 run by this worker)" in capsys.readouterr().err
    assert Store(store).done_chunks() == {0, 1} and (store / "manifest.json").is_file()
