"""The operator's distributions from per-step records: one extraction, two sources.

A person's pilot traces (``saps-mjx pilot``) and the synthetic operator's simulated steps (the C
engine's recorded rollout, :mod:`saps_mjx.traces.step_records`) are both reduced to the same per-episode
columns -- ``time_s``, ``command`` (n, 7), ``active``, ``done`` -- and :func:`episode_samples`
turns those columns into the samples of every distribution in :data:`DISTRIBUTIONS`. A person's
command is the trace's ``command``; the synthetic operator's is the executed action under
teleoperation, which is the operator's command while the episode is live (``teleop_only``: alpha
= 0). So a distribution target is a teleoperation cell: the operator alone, a calibration input.

What each distribution measures (every statistic reads only the steps before the episode ended):

- ``reaction_time`` (s, one per episode): from the episode's start -- when the scene first shows
  the unsolved task, and under teleoperation nothing moves until the operator does -- to the first
  step with a motion command (a key down, a stick out of its dead zone);
- ``onset`` (s, one per episode): the first step counted active (the controller's activity test,
  ``||command[:6]|| > eps``); under teleoperation it is the reaction time unless the first command
  was below the activity threshold;
- ``active_share`` (fraction, one per episode): the share of live steps counted active;
- ``speed`` (m/s, one per moving step): the commanded translation speed while moving;
- ``submovement_duration`` (s) and ``submovement_peak_speed`` (m/s), one per submovement: a
  submovement is a maximal run of steps whose commanded speed exceeds :data:`MOVING_M_S`;
- ``pause`` (s, one per gap): the steps below that speed between two submovements;
- ``jitter`` (m/s, one per pair of consecutive moving steps of a submovement): the size of the
  step-to-step change of the motion command (device and hand noise; 0 for a held key).

The pilot side is read in :mod:`saps_mjx.traces.pilot_traces` (``distribution_episodes``).

A distribution target's loss is the Wasserstein-1 distance between the person's fitted episodes and
the candidate's simulated ones, in units of the standard error of a difference of means with each
side's episodes as its n (so a pure shift of the mean scores as the squared z a mean target would,
and a statistic sampled every step weighs no more than one sampled once an episode): ``(W1 / se)^2``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

# m/s: a commanded speed above this is a movement: 5% of the 0.2 m/s speed cap (a choice, after the
# usual rule of thumb of 5% of peak velocity for a movement's onset and end)
MOVING_M_S = 0.01
# The smallest standard error a distribution's mean is given, per unit: a sample that is all one
# value (every reaction on the same step, every held key at the same speed) has no spread. For times
# half a 20 Hz control step, the resolution of a time read off a trace (a measurement choice); for
# speeds and shares a thousandth, far below any difference a fit should chase (a choice).
SE_FLOOR = {"s": 0.025, "m/s": 1e-3, "fraction": 1e-3}
# The person's episodes held out of the fit: every second measured episode of a cell, in session
# order (a choice: practice, fatigue and the balanced method order fall alike on both halves).
HELD_OUT_EVERY = 2
# Quantiles the held-out report prints (a choice: the median, quartiles and the 10% tails).
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
# A held-out comparison "reproduces" the person where the two-sample KS test does not reject at
# this level (a convention, not a measurement).
KS_LEVEL = 0.05


@dataclasses.dataclass(frozen=True)
class Distribution:
    unit: str
    per: str    # what one sample is
    what: str   # how it is measured, for reports


DISTRIBUTIONS = {
    "reaction_time": Distribution("s", "episode", "episode start to the first motion command"),
    "onset": Distribution("s", "episode", "episode start to the first step counted active"),
    "active_share": Distribution("fraction", "episode", "share of live steps counted active"),
    "speed": Distribution("m/s", "moving step", "commanded translation speed while moving"),
    "submovement_duration": Distribution("s", "submovement", "length of a run of moving steps"),
    "submovement_peak_speed": Distribution("m/s", "submovement", "highest commanded speed of a run"),
    "pause": Distribution("s", "gap", "steps below the moving speed between two submovements"),
    "jitter": Distribution("m/s", "moving step pair", "step-to-step change of the motion command"),
}


# ---------------------------------------------------------------------------------- one episode

def runs(mask) -> list[tuple[int, int]]:
    """The ``[start, stop)`` ranges where ``mask`` holds, in order."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2])]


def live_columns(columns: dict) -> dict:
    """``columns`` cut to the steps before the episode ended (the step that saw the end and after
    it, the controller holds still whatever the command)."""
    done = np.asarray(columns["done"], bool)
    n = int(np.argmax(done)) if done.any() else len(done)
    return {"time_s": np.asarray(columns["time_s"], np.float64)[:n],
            "command": np.asarray(columns["command"], np.float64).reshape(len(done), 7)[:n],
            "active": np.asarray(columns["active"], bool)[:n]}


def episode_samples(columns: dict, ctrl_dt: float) -> dict[str, list[float]]:
    """Every distribution's samples from one episode's columns (``time_s``, ``command``, ``active``,
    ``done``): the one function both a pilot trace and a simulated record go through."""
    c = live_columns(columns)
    time_s, command, active = c["time_s"], c["command"], c["active"]
    speed = np.linalg.norm(command[:, :3], axis=1)
    moving = speed > MOVING_M_S
    commanded = np.flatnonzero(np.linalg.norm(command[:, :6], axis=1) > 0)
    first_active = np.flatnonzero(active)
    moves = runs(moving)
    jitter = [float(np.linalg.norm(command[t, :3] - command[t - 1, :3]))
              for s, e in moves for t in range(s + 1, e)]
    return {
        "reaction_time": [float(time_s[commanded[0]])] if len(commanded) else [],
        "onset": [float(time_s[first_active[0]])] if len(first_active) else [],
        "active_share": [float(active.mean())] if len(active) else [],
        "speed": [float(v) for v in speed[moving]],
        "submovement_duration": [(e - s) * ctrl_dt for s, e in moves],
        "submovement_peak_speed": [float(speed[s:e].max()) for s, e in moves],
        "pause": [(s - e) * ctrl_dt for (_, e), (s, _) in zip(moves, moves[1:])],
        "jitter": jitter,
    }


def pooled_samples(episodes: list[dict], name: str) -> np.ndarray:
    """``name``'s samples of every episode's :func:`episode_samples`, pooled."""
    return np.asarray([x for e in episodes for x in e[name]], np.float64)


# ---------------------------------------------------------------------------------- the simulated source

def simulated_columns(action, active, done, ctrl_dt: float) -> dict:
    """One simulated teleoperation episode's columns from its recorded steps: its executed action
    (the operator's command while live), the controller's activity and doneness."""
    n = len(done)
    return {"time_s": np.arange(n) * ctrl_dt, "command": np.asarray(action, np.float64).reshape(n, 7),
            "active": np.asarray(active, bool), "done": np.asarray(done, bool)}


# ---------------------------------------------------------------------------------- fit and held out

def split(entries: list) -> tuple[list, list]:
    """(fitted, held out): every :data:`HELD_OUT_EVERY`-th measured episode, from the second, is held out."""
    held = [e for i, e in enumerate(entries) if i % HELD_OUT_EVERY == HELD_OUT_EVERY - 1]
    fitted = [e for i, e in enumerate(entries) if i % HELD_OUT_EVERY != HELD_OUT_EVERY - 1]
    return fitted, held


def se_of_difference(a: np.ndarray, b: np.ndarray, unit: str, n_a: int, n_b: int) -> float:
    """The standard error of the difference of the two samples' means, each mean counted as one of
    ``n_a`` / ``n_b`` episodes (the samples of one episode are not independent: a submovement's steps,
    an episode's pauses), at least :data:`SE_FLOOR`."""
    var = lambda x, n: float(x.var(ddof=1)) / max(n, 1) if len(x) > 1 else 0.0
    return max(math.sqrt(var(a, n_a) + var(b, n_b)), SE_FLOOR[unit])


def distribution_loss(name: str, person: np.ndarray, simulated: np.ndarray, n_person: int, n_simulated: int) -> float:
    """``(W1 / se)^2`` between the person's and the simulated samples, from ``n_person`` and
    ``n_simulated`` episodes (inf where the simulation has no sample)."""
    from scipy.stats import wasserstein_distance

    if not len(simulated):
        return math.inf
    w1 = float(wasserstein_distance(person, simulated))
    return (w1 / se_of_difference(person, simulated, DISTRIBUTIONS[name].unit, n_person, n_simulated)) ** 2


def compare(name: str, person: np.ndarray, simulated: np.ndarray) -> dict:
    """The person's samples against the simulated: n, quantiles, W1, the two-sample KS p-value and
    whether the operator reproduces the person (KS does not reject at :data:`KS_LEVEL`)."""
    from scipy.stats import ks_2samp, wasserstein_distance

    quantiles = lambda x: [float(q) for q in np.quantile(x, QUANTILES)] if len(x) else []
    both = len(person) and len(simulated)
    w1 = float(wasserstein_distance(person, simulated)) if both else None
    p = float(ks_2samp(person, simulated).pvalue) if both else None
    return {"distribution": name, "unit": DISTRIBUTIONS[name].unit, "person_n": int(len(person)),
            "operator_n": int(len(simulated)), "quantiles": list(QUANTILES), "person_quantiles": quantiles(person),
            "operator_quantiles": quantiles(simulated), "w1": w1, "ks_p": p,
            "reproduced": bool(both and p >= KS_LEVEL)}


def simulated_value(name: str, person: tuple, n_person: int, rows: list[dict]) -> dict:
    """A distribution target's simulated side from ``rows`` (each with its episode's ``samples``):
    the median, the loss against the ``person`` samples (of ``n_person`` episodes), n and the
    simulated 10-90% range."""
    simulated = pooled_samples([r["samples"] for r in rows], name)
    x = np.asarray(person, np.float64)
    median = float(np.median(simulated)) if len(simulated) else math.nan
    lo, hi = (np.quantile(simulated, [0.1, 0.9]) if len(simulated) else (math.nan, math.nan))
    unit = DISTRIBUTIONS[name].unit
    se = se_of_difference(simulated, simulated[:0], unit, len(rows), 1) if len(simulated) else math.inf
    return {"value": median, "se": se, "n": len(rows), "ci": (float(lo), float(hi)),
            "loss": distribution_loss(name, x, simulated, n_person, len(rows)), "samples": len(simulated)}
