"""The scenes of a DAgger round that lead up to a learner's failure, as a dataset of their own.

A round's scenes are mostly uneventful: at 4 agents with non-cooperative ones about 1 learner in
10 collides, and only its last second or two decide it, so the states the network fails in are
~1% of what it trains on. This tool keeps the scenes of the ``--window`` steps before each
learner's collision (and, with ``--timeouts``, before its time-out), so a training config can
give them a share of the batch of their own (``data_weights``): hard-example emphasis, beyond
the paper. The labels stay the expert's (SA-CADRL's, from the round); nothing is relabelled.

A learner's end is read from the round itself: the last step it is active, and where it stands
then (within ``goal_tolerance`` of its goal: arrived; touching another agent's disc: collided;
active in the episode's last recorded step: still running, not a failure).

    python -m commgen_swarm.training.hard_scenes data/dagger_r_n4nc --out data/dagger_r_n4nc_hard --window 15
"""

from __future__ import annotations

import argparse

import numpy as np

from commgen_swarm.dataset import FIELDS, SceneDataset, load_dataset, save_dataset

TOUCH_M = 0.02  # surface gap (m) under which a stopped learner counts as having collided


def failure_windows(data: SceneDataset, window: int, goal_tolerance: float = 0.2,
                    timeouts: bool = False) -> tuple[np.ndarray, dict]:
    """Scenes [S] of ``data`` -> (keep [S] bool: the scene lies within ``window`` steps before a
    learner's failure, counts). ``state`` [S, N, 7] is (position 2, heading, velocity 2, radius,
    pref speed), ``global_ref`` [S, N, 4] (position 2, goal 2)."""
    keep = np.zeros(len(data), dtype=bool)
    counts = {"learners": 0, "collided": 0, "timed_out": 0, "arrived": 0}
    cap = int(data.step.max())  # the round's last recorded step (its --max-steps, where it had one)
    for ep in np.unique(data.episode):
        rows = np.flatnonzero(data.episode == ep)
        rows = rows[np.argsort(data.step[rows])]
        steps = data.step[rows]
        for i in np.flatnonzero(data.expert[rows[0]]):
            counts["learners"] += 1
            active = data.active[rows, i]
            if not active.any():
                continue
            last = int(np.flatnonzero(active)[-1])
            if active[-1] and steps[-1] >= cap:
                continue  # still going when the round stopped recording (--max-steps): no failure seen
            after = rows[min(last + 1, len(rows) - 1)]  # the scene after its last step (its end state)
            slack = 0.0 if last + 1 < len(rows) else 0.35  # no scene after: a step's travel of slack
            st = data.state[after]
            to_goal = np.linalg.norm(data.global_ref[after, i, 2:] - st[i, :2])
            gap = np.linalg.norm(st[:, :2] - st[i, :2], axis=-1) - st[:, 5] - st[i, 5]
            gap[i] = np.inf
            if to_goal <= goal_tolerance + slack:
                counts["arrived"] += 1
                continue
            if gap.min() <= TOUCH_M + slack:
                counts["collided"] += 1
            else:
                counts["timed_out"] += 1
                if not timeouts:
                    continue
            end = steps[last]
            keep[rows[(steps > end - window) & (steps <= end)]] = True
    counts["scenes"] = int(keep.sum())
    return keep, counts


def subset(data: SceneDataset, keep: np.ndarray, meta: dict) -> SceneDataset:
    return SceneDataset(**{k: getattr(data, k)[keep] for k in FIELDS}, meta={**data.meta, **meta})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m commgen_swarm.training.hard_scenes", description=__doc__.split("\n\n")[0])
    p.add_argument("rounds", nargs="+", help="DAgger round folders (training/dagger.py's output)")
    p.add_argument("--out", required=True)
    p.add_argument("--window", type=int, default=15, help="steps before a failure kept (default 15: 1.5 s)")
    p.add_argument("--timeouts", action="store_true", help="also the steps before a time-out")
    args = p.parse_args(argv)
    if args.window < 1:
        p.error("--window must be >= 1")
    parts, total = [], {}
    for folder in args.rounds:
        data = load_dataset(folder)
        if data.meta.get("labels") != "first_action":
            p.error(f"{folder} is not a DAgger round (meta labels {data.meta.get('labels')!r})")
        keep, counts = failure_windows(data, args.window, timeouts=args.timeouts)
        print(f"{folder}: {counts}")
        parts.append(subset(data, keep, {}))
        total = {k: total.get(k, 0) + v for k, v in counts.items()}
    if total.get("scenes", 0) == 0:
        p.error("no failure in these rounds: nothing to keep")
    cat = {k: np.concatenate([getattr(d, k) for d in parts]) for k in FIELDS}
    out = SceneDataset(**cat, meta={**parts[0].meta, "hard_scenes": {"rounds": args.rounds, "window": args.window,
                                                                      "timeouts": args.timeouts, **total}})
    save_dataset(out, args.out)
    print(f"wrote {args.out}: {len(out)} scenes ({total})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
