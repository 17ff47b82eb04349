"""Small shared builders for tests."""

from saps_mjx.evaluate import run_study
from saps_mjx.study import MethodSpec, Study


def small_study(methods=("policy",), variants=None, episodes=4, seed=0, **kw) -> Study:
    return Study(name="test", scene="pick", methods=tuple(MethodSpec(m) for m in methods),
                 variants=variants, episodes=episodes, seed=seed, **kw)


def rates(rows, method=None):
    """Success rate per variant name (optionally for one method)."""
    out = {}
    for r in rows:
        if method is None or r["method"] == method:
            out.setdefault(r["variant"], []).append(r["success"])
    return {k: sum(v) / len(v) for k, v in out.items()}


def run(study, **kw):
    return run_study(study, backend=kw.pop("backend", "mujoco"), **kw)
