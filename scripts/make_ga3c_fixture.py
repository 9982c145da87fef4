"""Make ``tests/data/ga3c_reference.npz``: GA3C-CADRL's outputs computed by TensorFlow itself.

This script needs TensorFlow and is NOT run by CI or the tests; the tests only read the fixture it
writes. Run it in a throwaway environment, never in the project's venv::

    python3 -m venv /tmp/tfenv
    /tmp/tfenv/bin/pip install tensorflow-cpu==2.21.0
    /tmp/tfenv/bin/python scripts/make_ga3c_fixture.py \\
        --checkpoint .venv/lib/python3.11/site-packages/gym_collision_avoidance/envs/policies/GA3C_CADRL/checkpoints/IROS18/network_01900000

It

1. reads the checkpoint with ``tf.train.load_checkpoint`` and with our
   :mod:`commgen_swarm.tf_checkpoint` and prints the largest difference over all variables;
2. loads the network the way gym-collision-avoidance's ``GA3C_CADRL/network.py`` does
   (``import_meta_graph`` + ``restore``; input ``X:0``, policy ``Softmax:0``) and evaluates it on
   synthetic observation vectors with 0 to 19 other agents (geometrically consistent: positions,
   velocities and radii drawn at random, ordered farthest first as the sensor does);
3. saves inputs and outputs (``obs`` [M, 138], ``probs`` and ``logits`` [M, 11]) and the graph's
   normalisation constants (``graph_mean``, ``graph_std`` [138]) to the fixture.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
MAX_OBSERVED, OBS_SIZE = 19, 138


def synthetic_observation(rng: np.random.Generator, num_others: int) -> np.ndarray:
    """One raw observation vector [138] with ``num_others`` observed agents (goal frame: x-axis to
    the goal), the others' rows ordered by decreasing surface distance, zero padding after."""
    radius = rng.uniform(0.2, 0.8)
    obs = np.zeros(OBS_SIZE)
    obs[:5] = [num_others, rng.uniform(0.0, 12.0), rng.uniform(-np.pi, np.pi), rng.uniform(0.5, 2.0), radius]
    rows = []
    for _ in range(num_others):
        r_other = rng.uniform(0.2, 0.8)
        rel = rng.uniform(-8.0, 8.0, size=2)
        vel = rng.uniform(-1.5, 1.5, size=2) * (rng.random() > 0.15)  # some stopped agents
        surface = np.linalg.norm(rel) - radius - r_other
        rows.append([rel[0], rel[1], vel[0], vel[1], r_other, radius + r_other, surface])
    rows.sort(key=lambda row: (-round(row[6], 2), row[1]))
    if rows:
        obs[5:5 + 7 * num_others] = np.ravel(rows)
    return obs


def observation_set(seed: int = 7) -> np.ndarray:
    """[M, 138]: every count 0..19 once, plus a few close-encounter cases (an overlapping
    neighbour, a host on its goal)."""
    rng = np.random.default_rng(seed)
    obs = [synthetic_observation(rng, n) for n in range(MAX_OBSERVED + 1)]
    close = synthetic_observation(rng, 2)
    close[5:12] = [0.6, 0.1, -1.0, 0.0, 0.5, close[4] + 0.5, 0.6 - close[4] - 0.5]  # overlapping, ahead
    obs.append(close)
    at_goal = synthetic_observation(rng, 3)
    at_goal[1] = 0.0
    obs.append(at_goal)
    return np.stack(obs).astype(np.float32)


def compare_reader(prefix: str, tf) -> float:
    sys.path.insert(0, str(REPO))
    from commgen_swarm.tf_checkpoint import read_checkpoint

    ours = read_checkpoint(prefix)
    reference = tf.train.load_checkpoint(prefix)
    names = sorted(reference.get_variable_to_shape_map())
    if sorted(ours) != names:
        raise SystemExit(f"variable names differ: ours {sorted(ours)} vs TF {names}")
    worst = 0.0
    for name in names:
        theirs = reference.get_tensor(name)
        if ours[name].shape != theirs.shape or ours[name].dtype != theirs.dtype:
            raise SystemExit(f"{name}: ours {ours[name].shape} {ours[name].dtype}, TF {theirs.shape} {theirs.dtype}")
        worst = max(worst, float(np.max(np.abs(ours[name].astype(np.float64) - theirs), initial=0.0)))
    print(f"reader vs tf.train.load_checkpoint: {len(names)} variables, max abs diff {worst:g}")
    return worst


def reference_outputs(prefix: str, obs: np.ndarray, tf) -> dict[str, np.ndarray]:
    graph = tf.Graph()
    with graph.as_default():
        session = tf.Session(graph=graph)
        saver = tf.train.import_meta_graph(prefix + ".meta", clear_devices=True)
        session.run(tf.global_variables_initializer())
        saver.restore(session, prefix)
        x = graph.get_tensor_by_name("X:0")
        probs, logits = session.run(
            [graph.get_tensor_by_name("Softmax:0"), graph.get_tensor_by_name("logits_p/BiasAdd:0")],
            feed_dict={x: obs})
        mean, std = (tf.make_ndarray(graph.get_operation_by_name(n).get_attr("value")) for n in ("Const", "Const_1"))
    return {"probs": probs, "logits": logits, "graph_mean": mean, "graph_std": std}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, help="checkpoint prefix (path without .index)")
    parser.add_argument("--out", default=str(REPO / "tests" / "data" / "ga3c_reference.npz"))
    args = parser.parse_args(argv)

    import tensorflow.compat.v1 as tf

    tf.disable_v2_behavior()
    compare_reader(args.checkpoint, tf)
    obs = observation_set()
    out = reference_outputs(args.checkpoint, obs, tf)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, obs=obs, **out)
    print(f"wrote {args.out}: {len(obs)} observations, actions {np.argmax(out['probs'], axis=1).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
