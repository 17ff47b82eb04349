"""A synthetic parameter sweep with known answers, for the statistics and sweep-report tests."""

from __future__ import annotations

import numpy as np

K_VALUES = (2.0, 6.0, 11.0, 12.0)
EPS_VALUES = (0.001, 0.01, 0.1)
TYPES = ("expert", "novice")
VARIANTS = (("nominal", 0.0), ("d0.05", 0.05), ("d0.10", 0.10))


def tiny_sweep_toml(episodes: int) -> str:
    """A real sweep config small enough to run in seconds: policy and takeover on the nominal box."""
    return (f'name = "tiny"\nscene = "pick"\nvariants = ["nominal"]\nepisodes = {episodes}\nseed = 1\n'
            '[[methods]]\nname = "policy"\n[[methods]]\nname = "takeover"\n')


def cosine_success_p(k: float, eps: float) -> float:
    """Success rises with k; eps helps a little (0.01 a bit, 0.1 most but is over budget)."""
    return 0.25 + 0.05 * k + {0.001: 0.0, 0.01: 0.06, 0.1: 0.1}[eps]


def cosine_intervention(eps: float) -> float:
    return 0.05 + 3.0 * eps  # 0.053, 0.08, 0.35: eps = 0.1 breaks a 0.3 budget


def arm_specs() -> list[dict]:
    """(label, method_name, k, eps, alpha, success p, mean intervention) of the synthetic sweep."""
    specs = [dict(method=f"cosine_k{k:g}_eps{eps:g}", method_name="cosine", k=k, eps=eps, alpha=0.5,
                  p=cosine_success_p(k, eps), inter=cosine_intervention(eps))
             for k in K_VALUES for eps in EPS_VALUES]
    specs.append(dict(method="takeover", method_name="takeover", k=6.0, eps=1e-3, alpha=0.5, p=0.88, inter=0.55))
    specs.append(dict(method="policy", method_name="policy", k=6.0, eps=1e-3, alpha=0.5, p=0.2, inter=0.0))
    return specs


def synthetic_sweep(episodes: int = 30, seed: int = 0, types=TYPES, novice_penalty: float = 0.1) -> list[dict]:
    """Episode rows with common random numbers: one uniform per (scene, variant, episode, type).

    An arm succeeds when a uniform falls below its success probability; the uniform is the shared
    one in 90% of episodes and the arm's own otherwise, so arms are correlated on common
    episodes (as common random numbers make them) without being strictly nested.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for vi, (variant, d) in enumerate(VARIANTS):
        for op_type in types:
            u = rng.uniform(size=episodes)
            noise = rng.normal(size=(episodes, 3))
            for spec in arm_specs():
                p = spec["p"] - 2.0 * d - (novice_penalty if op_type == "novice" else 0.0)
                own = np.where(rng.uniform(size=episodes) < 0.9, u, rng.uniform(size=episodes))
                for ep in range(episodes):
                    success = bool(own[ep] < p)
                    rows.append({
                        "scene": "lift", "variant": variant, "variant_index": vi, "distance_m": d,
                        "method": spec["method"], "method_name": spec["method_name"], "k": spec["k"],
                        "eps": spec["eps"], "alpha": spec["alpha"], "interface": "", "operator_type": op_type,
                        "episode": ep, "seed": 7, "success": success, "diverged": False,
                        "stages_done": 2 if success else 1, "n_stages": 2,
                        "completion_time_s": 6.0 - 0.1 * spec["k"] + 0.3 * noise[ep, 0],
                        # Policy-only never hands over: exactly zero, no noise.
                        "intervention_rate": (float(np.clip(spec["inter"] + 0.02 * noise[ep, 1], 0, 1))
                                              if spec["inter"] else 0.0),
                        "ee_path_m": 1.0 + 0.1 * noise[ep, 2], "mean_alpha": 0.8, "steps": 200,
                    })
    return rows


def rows_of(rows, method):
    return [r for r in rows if r["method"] == method]
