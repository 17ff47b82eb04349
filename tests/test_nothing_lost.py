"""Nobody in, nothing lost: what a hostile or careless input can do to a results folder or a job
script, tried as such a user would. Each case ends in one line, a non-zero exit and nothing left
behind, before any simulation starts."""

import json
import os
import pathlib
import shlex
import subprocess
import sys
import textwrap

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from saps_mjx.io import results_folder

from saps_mjx.analyses import sweep
from saps_mjx.cli import main
from saps_mjx.io.config_files import MAX_DEPTH, apply_setting, nesting_depth, parse_toml
from saps_mjx.io.files import check_plain_name, default_folder
from saps_mjx.store.launch import slurm_script

SWEEP = textwrap.dedent("""\
    name = "tiny"
    scene = "pick"
    variants = ["nominal"]
    episodes = 1
    [[methods]]
    name = "policy"
    """)


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a simulation starts: every refusal must come before any work."""
    import saps_mjx.rollout.run
    import saps_mjx.analyses.sweep

    def started(*a, **k):
        raise AssertionError("work started before the input was refused")

    monkeypatch.setattr(saps_mjx.rollout.run, "run_study", started)
    monkeypatch.setattr(saps_mjx.analyses.sweep, "run", started)


def one_line_refusal(capsys, argv, status=2) -> str:
    assert main(argv) == status
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def entries(folder: pathlib.Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


# ---------------------------------------------------------------- job scripts


def test_a_newline_in_the_output_folder_never_reaches_the_job_script(tmp_path):
    bad = tmp_path / "out\ntouch pwned"
    with pytest.raises(ValueError, match="control character"):
        slurm_script(["saps-mjx", "sweep", "x.toml", "--out", str(bad)], 2, "x", bad / "slurm", tmp_path)


def test_every_path_of_the_job_script_is_quoted(tmp_path):
    odd = tmp_path / "a folder; rm -rf ~ $(id)"
    text = slurm_script(["saps-mjx", "sweep", "x.toml", "--out", str(odd)], 2, "x", odd / "slurm", odd)
    output = next(line for line in text.splitlines() if line.startswith("#SBATCH --output="))
    assert shlex.split(output.partition("=")[2]) == [f"{odd}/slurm/worker_%A_%a.log"]
    assert f"cd {shlex.quote(str(odd))}" in text.splitlines()
    # the script's shell lines parse back to exactly the command given (bash -n: no stray line runs)
    script = tmp_path / "s.sh"
    script.write_text(text)
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0


def test_the_printed_sbatch_line_is_quoted(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(SWEEP)
    out = tmp_path / "store with space"
    assert main(["sweep", str(config), "--out", str(out), "--slurm", "--workers", "2"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert shlex.split(line) == ["sbatch", str(out.resolve() / "slurm" / "sweep.sbatch")]


# ---------------------------------------------------------------- names


@pytest.mark.parametrize("name", ["../../../x", "/etc/x", ".hidden", "a/b", "a\nb", "", "x" * 101, "a\x00b"])
def test_a_config_name_that_is_a_path_is_refused(tmp_path, capsys, no_work, name):
    config = tmp_path / "bad.toml"
    config.write_text(SWEEP.replace('name = "tiny"', f"name = {json.dumps(name)}"))  # JSON's escapes are TOML's
    err = one_line_refusal(capsys, ["sweep", str(config)])
    assert "name: must be a plain name" in err
    assert not (tmp_path / "results").exists() and not pathlib.Path("results", "sweeps", name).exists()


def test_a_default_folder_cannot_leave_its_parent_through_a_link(tmp_path):
    parent = tmp_path / "results"
    parent.mkdir()
    (parent / "link").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ValueError, match="leads outside"):
        default_folder(parent, "link")
    assert default_folder(parent, "fine-name_1.0") == parent / "fine-name_1.0"


@given(st.text(max_size=120))
@settings(max_examples=300, deadline=None)
def test_a_plain_name_is_one_folder_inside_its_parent(name):
    try:
        check_plain_name("name", name)
    except ValueError as exc:
        assert str(exc).startswith("name: must be a plain name") and "\n" not in str(exc)
        return
    assert "/" not in name and not name.startswith(".") and name.isprintable() and 0 < len(name) <= 100
    assert (pathlib.Path("parent") / name).parent == pathlib.Path("parent")


# ---------------------------------------------------------------- one writer per folder


def test_a_second_writer_into_a_folder_is_refused_before_any_work(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    with results_folder.claimed(out, in_place=False):
        err = one_line_refusal(capsys, ["run", "--out", str(out), "--episodes", "1"])
    assert "is being written by pid" in err and "--out" in err
    assert not out.exists() and entries(tmp_path) == set()  # the claim is gone with its holder


def test_a_second_writer_of_an_in_place_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "calib"
    with results_folder.claimed(out):
        with pytest.raises(ValueError, match="is being written by"):
            with results_folder.claimed(out):
                pass
    with results_folder.claimed(out):  # released: the next one takes it
        pass
    assert entries(out) == set()


def test_a_claim_held_by_another_process_refuses_and_its_death_releases_it(tmp_path):
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom saps_mjx.io import results_folder\n"
         f"with results_folder.claimed({str(out)!r}, in_place=False):\n"
         "    print('held', flush=True)\n    time.sleep(60)\n"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=f"pid {holder.pid}"):
            with results_folder.claimed(out, in_place=False):
                pass
    finally:
        holder.kill()  # as the OOM killer would: no clean-up runs
        holder.wait()
    with results_folder.claimed(out, in_place=False):  # the kernel dropped the lock with the process
        pass


def test_a_killed_runs_staging_folder_is_removed_by_the_next_run(tmp_path):
    out = tmp_path / "out"
    left = tmp_path / ".out.partial-abcd1234"  # what a run killed mid-way leaves
    left.mkdir()
    (left / "episodes.csv").write_text("x\n")
    other = tmp_path / ".other.partial-abcd1234"  # another folder's: not this claim's to remove
    other.mkdir()
    with results_folder.claimed(out, in_place=False):
        assert not left.exists() and other.exists()


# ---------------------------------------------------------------- one line, nothing behind


def test_an_output_folder_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, no_work):
    target = tmp_path / "afile"
    target.write_text("mine")
    err = one_line_refusal(capsys, ["run", "--out", str(target), "--episodes", "1"])
    assert "is a file, not a folder" in err
    assert entries(tmp_path) == {"afile"} and target.read_text() == "mine"


@pytest.mark.parametrize("name", ["x" * 300, "x" * 250])
def test_an_over_long_output_folder_name_is_refused(tmp_path, capsys, no_work, name):
    err = one_line_refusal(capsys, ["run", "--out", str(tmp_path / "a" / name), "--episodes", "1"])
    assert "--out: the folder name" in err and "bytes" in err
    assert entries(tmp_path) == set()


def test_an_unreadable_config_is_one_line(tmp_path, capsys, monkeypatch, no_work):
    config = tmp_path / "tiny.toml"
    config.write_text(SWEEP)
    real = pathlib.Path.read_bytes

    def denied(self):
        if self == config:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(pathlib.Path, "read_bytes", denied)  # root reads any file, so deny it here
    err = one_line_refusal(capsys, ["sweep", str(config), "--out", str(tmp_path / "o")])
    assert "cannot read (Permission denied)" in err and not (tmp_path / "o").exists()


def test_an_unreadable_calibration_file_is_one_line(tmp_path, capsys, monkeypatch, no_work):
    calibration = tmp_path / "calibration.json"
    calibration.write_text("{}")
    real = pathlib.Path.read_bytes

    def denied(self):
        if self == calibration:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(pathlib.Path, "read_bytes", denied)
    err = one_line_refusal(capsys, ["run", "--calibration", str(calibration), "--out", str(tmp_path / "o")])
    assert "cannot read" in err and not (tmp_path / "o").exists()


def test_a_deep_inline_table_is_one_line(tmp_path, capsys, no_work):
    config = tmp_path / "deep.toml"
    config.write_text(SWEEP + "[screen]\nx = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n")
    err = one_line_refusal(capsys, ["sweep", str(config), "--out", str(tmp_path / "o")])
    assert f"nested more than {MAX_DEPTH}" in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("setting", ["episodes=" + "[" * 3000 + "]" * 3000, ".".join(["a"] * 3000) + "=1",
                                     "policy_params=" + "{a=" * 40 + "1" + "}" * 40])
def test_a_deep_set_value_is_one_line(tmp_path, capsys, no_work, setting):
    config = tmp_path / "tiny.toml"
    config.write_text(SWEEP)
    err = one_line_refusal(capsys, ["sweep", str(config), "--set", setting, "--out", str(tmp_path / "o")])
    assert "nested more than" in err or "dotted parts" in err
    assert not (tmp_path / "o").exists()


def test_ray_missing_leaves_no_store(tmp_path, capsys, monkeypatch, no_work):
    import builtins

    real_import = builtins.__import__

    def without_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", without_ray)
    config = tmp_path / "tiny.toml"
    config.write_text(SWEEP)
    err = one_line_refusal(capsys, ["sweep", str(config), "--out", str(tmp_path / "o"), "--ray", "auto"])
    assert "Ray is not installed" in err and not (tmp_path / "o").exists()


def test_a_full_disk_during_run_says_nothing_was_kept(tmp_path, capsys, monkeypatch):
    import errno

    import saps_mjx.rollout.run

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(saps_mjx.rollout.run, "run_study", full)
    assert main(["run", "--out", str(tmp_path / "o"), "--episodes", "1", "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the run's own header
    assert "filesystem is full" in err and "nothing was written" in err and "resume" not in err
    assert entries(tmp_path) == set()  # no staging folder, no claim


# ---------------------------------------------------------------- limits before work


def test_a_million_arm_grid_is_refused_at_once_with_its_size(tmp_path, capsys, no_work):
    config = tmp_path / "big.toml"
    config.write_text(SWEEP.replace('name = "policy"', 'name = "cosine"\nk = { range = [0.5, 24, 1000] }\n'
                                                       'eps = { range = [0.001, 0.1, 1000] }'))
    err = one_line_refusal(capsys, ["sweep", str(config), "--out", str(tmp_path / "o")])
    assert "1,000,000 arms" in err and "--max-arms 1000000" in err
    assert not (tmp_path / "o").exists()


def test_a_range_of_two_billion_values_is_refused_without_making_them(tmp_path):
    path = tmp_path / "huge.toml"
    path.write_text(SWEEP.replace('name = "policy"', 'name = "cosine"\nk = { range = [0.5, 24, 2147483647] }'))
    with pytest.raises(ValueError, match="2,147,483,647 arms"):
        sweep.load(path)


def test_an_episode_count_over_the_limit_names_its_memory(tmp_path):
    path = tmp_path / "many.toml"
    path.write_text(SWEEP.replace("episodes = 1", "episodes = 1000000"))
    with pytest.raises(ValueError, match=r"1,000,000 episodes .*GB of rows.*--max-episodes 1000000"):
        sweep.load(path, max_episodes=999_999)
    assert sweep.load(path, max_episodes=1_000_000)[1].episodes == 1_000_000


# ---------------------------------------------------------------- fuzz


toml_scalars = st.one_of(st.integers(-2**40, 2**40), st.floats(allow_nan=True), st.booleans(), st.text(max_size=8))
toml_values = st.recursive(toml_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text("abcdek_", min_size=1, max_size=5), inner, max_size=3)),
    max_leaves=12)


@given(st.dictionaries(st.sampled_from(["name", "scene", "episodes", "seed", "variants", "methods", "budget",
                                        "policy", "operator", "operator_grid", "screen", "junk"]),
                       toml_values, max_size=8))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_any_sweep_table_is_a_study_or_a_one_line_error(table):
    try:
        study = sweep.expand(table)
    except ValueError as exc:
        assert str(exc) and "\n" not in str(exc).strip()
        return
    check_plain_name("name", study.name)  # whatever is accepted names a folder of its own


@given(st.text(max_size=60))
@settings(max_examples=300, deadline=None)
def test_any_set_value_is_applied_or_refused_in_one_line(text):
    config = {"name": "x", "screen": {"confidence": 0.9}}
    try:
        apply_setting(config, text)
    except ValueError as exc:
        assert "\n" not in str(exc)


@given(st.text(alphabet="[]{}\"'\n ax=1,.#\\", max_size=120))
@settings(max_examples=400, deadline=None)
def test_any_bracketed_text_is_read_or_refused_in_one_line(text):
    try:
        parse_toml(text.encode(), "sweep config c.toml")
    except ValueError as exc:
        assert "\n" not in str(exc)


def test_the_depth_scan_counts_brackets_outside_strings_only():
    assert nesting_depth('a = [[1], {b = "[[[["}]') == 2
    assert nesting_depth("a = '{{{{'\nb = [1]") == 1
    assert nesting_depth("x = " + "[" * 40 + "]" * 40) == 40


def test_without_flock_the_claim_is_an_exclusive_file_a_dead_holder_frees(tmp_path, monkeypatch):
    import errno
    import fcntl

    def no_flock(fd, op):
        raise OSError(errno.ENOSYS, "Function not implemented")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    out = tmp_path / "out"
    with results_folder.claimed(out, in_place=False):
        with pytest.raises(ValueError, match="is being written by pid"):
            with results_folder.claimed(out, in_place=False):
                pass
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    claim = results_folder.claim_file(out, in_place=False)
    claim.write_text(f"pid {dead.stdout.strip()} on {__import__('socket').gethostname()} since then")
    with results_folder.claimed(out, in_place=False):  # its holder is gone: stale at once
        pass
    assert not claim.exists()
