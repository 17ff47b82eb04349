"""A pre-registration that binds: the plan of a prediction run, committed to git on its own before the
run, so that no one can choose the seed, the cells or the metrics after seeing the results.

``saps-mjx validate STUDY --preregister`` writes the plan (:func:`plan`) to
``experiments/preregistrations/NAME.json`` and commits that file alone, refusing a working tree with
changes (their code could not be recovered). The prediction seed is drawn from the plan's content,
never from a commit, so a later fix to a comment does not draw a new seed. ``saps-mjx validate
STUDY`` then runs only when :func:`binding` finds the plan committed in the history of the commit it
runs on, unchanged, and equal to the plan it would write now; every model file changed since the
pre-registration is named in the report, and a run on uncommitted model changes is refused.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import subprocess

from saps_mjx.io.files import PROJECT_ROOT, atomic_write_text
from saps_mjx.core.errors import UserError

FORMAT = "saps-mjx-preregistration/2"
FOLDER = pathlib.Path("experiments", "preregistrations")  # inside the checkout: they travel with the code
# What the prediction depends on, inside the checkout: a change here after the pre-registration is
# named in the report (the documentation and the pre-registrations themselves are not the model).
MODEL_PATHS = ("saps_mjx", "operators", "scenes", "experiments", "pyproject.toml", "constraints.txt")
NOT_MODEL = (FOLDER.as_posix(), "experiments/calibrations/fitted", "experiments/chains")  # results, not the model
GIT_TIMEOUT_S = 30  # a choice: git answers in well under a second on a checkout of this size


def seed_of(record: dict) -> int:
    """The prediction seed: the first 31 bits of the sha256 of the plan (its ``seed`` field left out)."""
    content = {k: v for k, v in record.items() if k not in ("seed", "sha256")}
    digest = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()
    seed = int(digest[:8], 16) & 0x7FFFFFFF
    avoid = record.get("calibration", {}).get("seed")
    return seed + 1 if seed == avoid else seed  # never the calibration's own seed


def with_seed(record: dict) -> dict:
    """``record`` with its seed and its content's sha256."""
    record = {**record, "format": FORMAT}
    record["seed"] = seed_of(record)
    record["sha256"] = hashlib.sha256(json.dumps({k: v for k, v in record.items() if k != "sha256"},
                                                 sort_keys=True).encode()).hexdigest()
    return record


def path_for(name: str, root: pathlib.Path = PROJECT_ROOT) -> pathlib.Path:
    from saps_mjx.io.files import check_plain_name

    return root / FOLDER / f"{check_plain_name('pre-registration name', name)}.json"


# ---------------------------------------------------------------- git


def git(root: pathlib.Path, *args: str) -> str:
    """``git ARGS`` in ``root``; a one-line ValueError when git is missing or the folder is no checkout."""
    try:
        done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=GIT_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError) as exc:
        raise UserError(f"pre-registration: git is needed and failed ({exc})") from None
    if done.returncode != 0:
        reason = " ".join(done.stderr.split())[:200] or f"exit status {done.returncode}"
        raise UserError(f"pre-registration: git {' '.join(args[:2])} failed in {root.name}: {reason}")
    return done.stdout.rstrip()  # a porcelain line may start with a space


def is_model_path(path: str) -> bool:
    return path.split("/")[0] in MODEL_PATHS and not any(path.startswith(p + "/") for p in NOT_MODEL)


def changed_model_files(root: pathlib.Path) -> list[str]:
    """The model files with changes not committed (tracked, or new and not ignored)."""
    lines = git(root, "status", "--porcelain", "--untracked-files=all", "--", *MODEL_PATHS).splitlines()
    return sorted(p for p in (line[3:].split(" -> ")[-1] for line in lines) if is_model_path(p))


def commit(path: pathlib.Path, record: dict, root: pathlib.Path = PROJECT_ROOT) -> str:
    """Write ``record`` to ``path`` and commit that file alone; refused (one line) when the model has
    uncommitted changes or the file is already committed with other content. Returns the commit."""
    dirty = changed_model_files(root)
    if dirty:
        raise UserError(f"--preregister: the working tree has uncommitted changes ({', '.join(dirty[:3])}"
                        f"{' ...' if len(dirty) > 3 else ''}); commit them first, so that the code the "
                        f"plan rests on can be recovered")
    relative = path.relative_to(root).as_posix()
    if path.exists():
        raise UserError(f"--preregister: {relative} exists; a pre-registration is never rewritten (give the "
                        f"new plan another name with --name)")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(record, indent=2, sort_keys=True) + "\n")
    try:
        git(root, "add", "--", relative)
        git(root, "commit", "--quiet", "--no-verify", "-m", f"Pre-register {record['study']} "
            f"({record['name']}): seed {record['seed']}", "--", relative)
    except ValueError:
        git_quiet(root, "reset", "--quiet", "--", relative)
        path.unlink(missing_ok=True)
        raise
    return git(root, "rev-parse", "HEAD")


def git_quiet(root: pathlib.Path, *args: str) -> None:
    try:
        git(root, *args)
    except ValueError:
        pass


def binding(path: pathlib.Path, planned: dict, root: pathlib.Path = PROJECT_ROOT) -> dict:
    """Check that the pre-registration at ``path`` binds the run about to start (``planned``, as
    :func:`with_seed` would write it now): committed, unchanged since, the same plan, and no uncommitted
    model change. Returns its record with ``commit`` (the pre-registration's), ``run_commit`` (HEAD)
    and ``changed_since`` (model files changed between them); a failure is a one-line ValueError."""
    relative = path.relative_to(root).as_posix()
    if not path.is_file():
        raise UserError(f"validate: no pre-registration at {relative}; write and commit it first with "
                        f"--preregister (or run an exploratory check with --unregistered)")
    committed_in = git(root, "log", "-n", "1", "--format=%H", "--", relative)
    if not committed_in:
        raise UserError(f"validate: {relative} is not committed; a pre-registration binds only once it is")
    if git(root, "status", "--porcelain", "--", relative):
        raise UserError(f"validate: {relative} has changed since it was committed; restore it")
    found = json.loads(path.read_text(encoding="utf-8"))
    differs = sorted(k for k in set(found) | set(planned) if k != "commit_note" and found.get(k) != planned.get(k))
    if differs:
        raise UserError(f"validate: the run differs from its pre-registration {relative} in "
                        f"{', '.join(differs)}; run what was registered, or pre-register the new plan")
    dirty = changed_model_files(root)
    if dirty:
        raise UserError(f"validate: the model has uncommitted changes ({', '.join(dirty[:3])}"
                        f"{' ...' if len(dirty) > 3 else ''}); commit them, so that the run's code can be named")
    head = git(root, "rev-parse", "HEAD")
    changed = git(root, "diff", "--name-only", committed_in, head, "--", *MODEL_PATHS).splitlines()
    return {**found, "commit": committed_in, "run_commit": head,
            "changed_since": sorted(p for p in changed if is_model_path(p))}
