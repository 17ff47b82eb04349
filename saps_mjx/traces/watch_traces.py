"""Watch-and-flag traces (``saps-mjx pilot --watch``) as the releasing operator's thresholds: the
evidence and closing speed the operator's own blocks compute along a trace, and the thresholds at
which a person's flag went down and came up."""

from __future__ import annotations

import math

import numpy as np

from saps_mjx.core.trace_statistics import Distribution

# ---------------------------------------------------------------------------------- watch and flag
#
# A watch-and-flag trace (``saps-mjx pilot --watch``) records, per step, whether the person held the
# flag ("I would step in now") while the policy ran alone, and what the operator model judges: the
# gripper, the objects and the expert machine's subgoal when the step began, the action executed.
# From them :func:`watch_series` computes, step by step and with the operator's own blocks
# (:mod:`saps_mjx.operators.blocks`), the two quantities the releasing operator
# (``release = "progress"``) thresholds: the smoothed evidence of trouble, as a trigger that is not
# pushing judges it (its onset: ``on_threshold``), and the speed at which the gripper closed on the
# subgoal over the last test release's length (its release: ``release_speed``). A flag's onset is
# the person's response, one reaction delay (``delay_steps``) after the evidence they acted on; its
# release likewise. For a person who steps in as the evidence crosses a threshold, the threshold lies
# between the evidence of the step before and that of the step acted on; :func:`fit_watch_thresholds`
# takes the median of those brackets' midpoints over a folder's events.

WATCH_PARAMETERS = {
    "on_threshold": Distribution("evidence", "flag onset", "smoothed evidence of trouble one reaction delay "
                                 "before the flag went down"),
    "release_speed": Distribution("m/s", "flag release", "speed at which the gripper closed on the subgoal over "
                                  "a test release's length, one reaction delay before the flag came up"),
}
# A flag onset or release whose bracket starts before the trace (within a reaction delay and, for a
# release, a test release's length of the start) is not attributed to any evidence: it is counted,
# not used.


def flag_changes(flag) -> tuple[np.ndarray, np.ndarray]:
    """(steps where the flag went down, steps where it came up): a flag held at the first step is an
    onset there; one still held at the end has no release."""
    f = np.asarray(flag, bool)
    before = np.concatenate([[False], f[:-1]])
    return np.flatnonzero(f & ~before), np.flatnonzero(~f & before)


def watch_series(columns: dict, params, ctrl_dt: float) -> dict[str, np.ndarray]:
    """Per step of a watch trace's live steps: ``evidence`` (the operator's smoothed evidence of
    trouble, judged as by a trigger that is not pushing: against the direction to its subgoal, of
    the executed action it saw last step, or the policy's proposal for a trigger that watches that),
    ``closing`` (m/s, :func:`saps_mjx.operators.blocks.closing_speed` over the last
    ``test_release_steps``; NaN before that many steps), ``gap`` (m, gripper to subgoal) and
    ``tolerance`` (m, the offset its perception cannot resolve). ``params`` are the operator's
    (:func:`saps_mjx.operators.operator_params`); the subgoal is the expert machine's on the true
    state, as the trace recorded it (the camera's per-episode bias is not drawn)."""
    import jax
    import jax.numpy as jnp

    from saps_mjx.operators import blocks as m
    from saps_mjx.operators.composable import code

    p = jax.tree.map(lambda x: np.asarray(x).item() if np.ndim(x) == 0 else np.asarray(x), params)
    n = live_length(columns)
    tcp = np.asarray(columns["tcp"], np.float32).reshape(-1, 3)[:n]
    subgoal = np.asarray(columns["subgoal"], np.float32).reshape(-1, 3)[:n]
    objects = np.asarray(columns["objects"], np.float32).reshape(len(columns["done"]), -1, 3)[:n]
    grip = np.asarray(columns["grip"], np.float32)[:n]
    action = np.asarray(columns["action"], np.float32).reshape(-1, 7)[:n]
    proposal = np.asarray(columns["policy_action"], np.float32).reshape(-1, 7)[:n]
    trigger, intent = int(p.trigger), int(p.intent)
    persistent = trigger == code["trigger"]["persistent"]
    executed = persistent or trigger == code["trigger"]["executed"]
    # what it saw: the action executed the step before (zero before the first), or the proposal
    watched = np.concatenate([np.zeros((1, 7), np.float32), action[:-1]]) if executed else proposal
    if int(p.perception) == code["perception"]["camera"]:
        std = math.sqrt(p.depth_bias_m ** 2 + 2 * p.lateral_bias_m ** 2 + p.percept_noise_m ** 2)
        near = jax.vmap(lambda o, t: jnp.min(m.near_factor(o, t, p.near_sight_m, p.near_error)))(objects, tcp)
        tolerance = p.judge_sigmas * std * np.asarray(near)
    else:
        tolerance = np.zeros(n, np.float32)

    def judged(target, pos, tol, g):
        v = m.judged_intent(target, pos, p.gain, p.speed, tol) if intent == code["intent"]["fitts"] else \
            m.proportional_intent(target, pos, p.gain, p.speed)  # min-jerk judged as its proportional direction
        return jnp.concatenate([v, jnp.zeros(3), g[None]])

    def step(carry, x):
        ema, still = carry
        target, pos, tol, g, seen = x
        intent_now = judged(target, pos, tol, g)
        still = m.still_steps(still, seen, p.stall_speed)
        still_long = (still > p.stall_patience_steps) if persistent else True
        now = (m.stall_evidence(intent_now, seen, p.stall_speed, still_long) if trigger == code["trigger"]["stall"]
               else m.deviation_evidence(intent_now, seen, p.stall_speed, still_long))
        ema = ema + p.evidence_rate * (now - ema)
        return (ema, still), ema

    _, evidence = jax.lax.scan(step, (jnp.float32(0.0), jnp.int32(0)),
                               (jnp.asarray(subgoal), jnp.asarray(tcp), jnp.asarray(tolerance, jnp.float32),
                                jnp.asarray(grip), jnp.asarray(watched)))
    w = int(p.test_release_steps)
    closing = np.full(n, np.nan)
    if n > w:
        closing[w:] = np.asarray(m.closing_speed(jnp.asarray(subgoal[w:]), jnp.asarray(tcp[:-w]), jnp.asarray(tcp[w:]),
                                                 w * ctrl_dt))
    return {"evidence": np.asarray(evidence, np.float64), "closing": closing,
            "gap": np.linalg.norm(subgoal - tcp, axis=1).astype(np.float64),
            "tolerance": np.asarray(tolerance, np.float64)}


def live_length(columns: dict) -> int:
    """The steps before the episode ended (as :func:`live_columns` cuts them)."""
    done = np.asarray(columns["done"], bool)
    return int(np.argmax(done)) if done.any() else len(done)


def flag_samples(columns: dict, params, ctrl_dt: float) -> dict:
    """One watch trace's flag events against its :func:`watch_series`, in decision time (the flag
    shifted back by the reaction delay, ``delay_steps``). Per onset at decision step ``s``: the
    evidence then (``at``) and the largest evidence over the unflagged decision steps since the last
    release decision (``before``; None where there were none: an onset right after a release, or at
    the start); a person who steps in when the evidence crosses a threshold has that threshold in
    ``(before, at]``. Per release likewise with the closing speed over the flagged steps since the
    onset decision, plus the gap to the subgoal and whether the gripper was in the hand-off region
    (within ``release_region_m`` plus the tolerance: such a release says nothing of
    ``release_speed``). Events within a reaction delay of the trace's start (and releases whose
    closing speed is not yet defined) are counted as unattributed."""
    series = watch_series(columns, params, ctrl_dt)
    n = len(series["evidence"])
    delay, region = int(np.asarray(params.delay_steps)), float(np.asarray(params.release_region_m))
    flag = np.asarray(columns["flag"], bool)[:n]
    decided = np.concatenate([flag[delay:], np.repeat(flag[-1:], min(delay, n))])[:n]  # the flag one delay earlier
    raw_onsets, raw_releases = flag_changes(flag)
    onsets, releases = flag_changes(decided)
    onsets = onsets[onsets >= 1]  # flagged within a reaction delay of the start: before anything was seen
    out = {"onsets": [], "releases": [],
           "unattributed": int(np.sum(raw_onsets <= delay) + np.sum(raw_releases <= delay))}
    last = lambda steps, s: int(steps[steps < s].max()) if np.any(steps < s) else -1

    def bound(values, lo, hi):  # the largest defined value over [lo, hi)
        window = values[max(lo, 0):hi]
        window = window[np.isfinite(window)]
        return float(window.max()) if len(window) else None

    e, c = series["evidence"], series["closing"]
    for s in onsets:
        out["onsets"].append({"step": int(s + delay), "at": float(e[s]), "before": bound(e, last(releases, s) + 1, s)})
    for s in releases:
        if not np.isfinite(c[s]):
            out["unattributed"] += 1
            continue
        gap = float(series["gap"][s])
        out["releases"].append({"step": int(s + delay), "at": float(c[s]), "before": bound(c, last(onsets, s) + 1, s),
                                "gap_m": gap, "in_region": bool(gap <= region + series["tolerance"][s])})
    return out


def bracket_estimate(events: list[dict]) -> dict:
    """A threshold from crossing brackets ``(before, at]``: the median of the midpoints of those with
    both ends (``value``; n of them, and ``one_sided`` the others, an upper end only), the values at
    every event (``at``: the distribution the person acted on) and the tightest common bracket
    (``low`` the largest lower end, ``high`` the smallest upper end: a threshold that never varied
    lies in it, so ``low >= high`` says the person's threshold varied, or that this is not their
    criterion)."""
    both = [e for e in events if e["before"] is not None]
    if not both:
        return {"value": None, "n": 0, "one_sided": len(events), "at": [e["at"] for e in events], "low": None,
                "high": float(min(e["at"] for e in events)) if events else None}
    mids = [(e["before"] + e["at"]) / 2 for e in both]
    return {"value": float(np.median(mids)), "n": len(both), "one_sided": len(events) - len(both),
            "at": [e["at"] for e in events], "low": float(max(e["before"] for e in both)),
            "high": float(min(e["at"] for e in events))}


def fit_watch_thresholds(episodes: list[dict], params, ctrl_dt: float) -> dict:
    """``on_threshold`` and ``release_speed`` of the releasing operator from watch traces'
    ``episodes`` (columns), with the operator's other ``params``: each a :func:`bracket_estimate`
    (releases in the hand-off region left out of ``release_speed``), plus the gaps to the subgoal at
    the region releases and the count of unattributed events."""
    samples = [flag_samples(c, params, ctrl_dt) for c in episodes]
    onsets = [e for s in samples for e in s["onsets"]]
    releases = [e for s in samples for e in s["releases"]]
    return {"on_threshold": bracket_estimate(onsets),
            "release_speed": bracket_estimate([e for e in releases if not e["in_region"]]),
            "region_release_gaps_m": [e["gap_m"] for e in releases if e["in_region"]],
            "unattributed": sum(s["unattributed"] for s in samples), "episodes": len(episodes)}
