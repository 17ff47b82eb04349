"""A user's host policy that answers badly stops the run with one line naming it, and writes nothing."""

import numpy as np
import pytest

from saps_mjx.cli import main
from saps_mjx.cli.common import callback_error
from saps_mjx.policies import register_host_policy
from saps_mjx.policies.host import HostPolicyError, checked_chunks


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
    # the count is of the batch's rows, padding slots included
    assert err[-1].startswith("saps-mjx: error: policy 'test-nan-policy': returned NaN or infinite actions for ")
    assert "Traceback" not in "\n".join(err) and not out.exists()
