"""How long MJX's rollout of a study would take at each slot count: a prediction.

On a GPU a substep of the study's program costs about ``a + b x slots`` (a large fixed part: an H100
took 7.22 ms at 8,224 slots and 16.53 ms at 32,800, so a = 4.10 ms, b = 0.379 us), and every slot is
stepped every substep, live or not. More slots make each episode cheaper, but a run ends only when its
last episode does, so fewer waves leave more slots idle in the drain. This replays a finished run's
episode lengths (its ``episodes.csv``, in grid order, repeated to ``--episodes`` episodes) through the
streamed schedule (slots refilled at segment boundaries, as ``StreamedRollout.stream``) and prices
every segment at the model's cost. A prediction from measured costs, not a measurement: it left out
the host's share and the restarts, and ran 15-21% under the two runs it was checked against (H100:
50,000 episodes at 6,144 slots, 10,000 at 8,192); the live shares it gives matched them (0.87 / 0.93,
0.52 / 0.52).

    python scripts/slot_model.py results/libero-distance-proxy/episodes.csv --episodes 50000
"""

import argparse
import csv

import numpy as np

from saps_mjx.backends.mjx_backend import TAIL_SLOTS, segment_length

# An H100's cost of one substep of the distance study's program, warm, every slot live (profile_segment
# at 8,224 and 32,800 slots, jax 0.11.2, docs/benchmarks.md): measurements, one run each.
H100_FIXED_MS, H100_PER_SLOT_MS = 4.10, 0.000379


def grid_order_lengths(rows: list[dict]) -> np.ndarray:
    """Control steps of every episode, in the order a run takes them (variant, method, episode)."""
    key = lambda r: (int(r["variant_index"]), r["method"], int(r["episode"]))
    return np.array([int(r["steps"]) for r in sorted(rows, key=key)], np.int64)


def streamed_segments(lengths: np.ndarray, slots: int, segment: int) -> tuple[int, int]:
    """(program calls, live control steps) of the streamed schedule: free slots take the next episodes
    before every call, a call steps every slot ``segment`` control steps, an episode's slot frees at
    the end of the call in which it ends."""
    remaining, taken, calls, live = np.zeros(slots, np.int64), 0, 0, 0
    while True:
        free = np.flatnonzero(remaining <= 0)
        take = min(len(free), len(lengths) - taken)
        remaining[free[:take]] = lengths[taken:taken + take]
        taken += take
        running = remaining > 0
        if not running.any():
            return calls, live
        live += int(np.minimum(remaining[running], segment).sum())
        remaining[running] -= segment
        calls += 1


def predicted_rollout(lengths: np.ndarray, slots: int, horizon: int, n_substeps: int,
                      fixed_ms: float = H100_FIXED_MS, per_slot_ms: float = H100_PER_SLOT_MS) -> dict:
    """Predicted seconds and live share of the rollout at ``slots`` usable slots (plus the tail slots
    every program carries)."""
    segment = segment_length(horizon)
    calls, live = streamed_segments(lengths, slots, segment)
    substep_ms = fixed_ms + per_slot_ms * (slots + TAIL_SLOTS)
    return {"slots": slots, "calls": calls, "seconds": calls * segment * n_substeps * substep_ms / 1e3,
            "live_share": live / max(calls * segment * slots, 1)}


def positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(text)


def slot_list(text: str) -> list[int]:
    return [positive_int(s.strip()) for s in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes_csv", help="a finished run's episodes.csv (any backend): its episode lengths")
    ap.add_argument("--episodes", type=positive_int, default=None, help="episodes to predict for (default: the file's)")
    ap.add_argument("--slots", type=slot_list, default="4096,6144,8192,12288,16384,24576,32768",
                    help="slot counts, comma-separated")
    ap.add_argument("--fixed-ms", type=float, default=H100_FIXED_MS)
    ap.add_argument("--per-slot-ms", type=float, default=H100_PER_SLOT_MS)
    args = ap.parse_args()
    try:
        rows = list(csv.DictReader(open(args.episodes_csv)))
    except OSError as exc:
        raise SystemExit(f"episodes_csv: cannot read {args.episodes_csv} ({exc.strerror})") from None
    if not rows or "steps" not in rows[0]:
        raise SystemExit(f"episodes_csv: {args.episodes_csv} has no episodes with a 'steps' column")
    from saps_mjx.scenes import get_scene

    scene = get_scene(rows[0]["scene"])
    lengths = grid_order_lengths(rows)
    total = args.episodes or len(lengths)
    lengths = np.resize(lengths, total)  # the file's episodes repeated in order, cut to the total
    print(f"{total} episodes, substep {args.fixed_ms:.2f} ms + {args.per_slot_ms * 1e3:.3f} us a slot")
    for slots in args.slots:
        p = predicted_rollout(lengths, slots, scene.horizon, scene.n_substeps, args.fixed_ms, args.per_slot_ms)
        print(f"{slots:>7} slots: {p['seconds']:7.1f} s predicted, live share {p['live_share']:.2f}")


if __name__ == "__main__":
    main()
