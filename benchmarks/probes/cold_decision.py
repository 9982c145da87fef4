"""What the per-agent decision costs when many agent processes take turns on two cores.

``bench`` times one agent's decision in a tight loop: its weights, Python objects and code stay
in the caches. In the runtime 16-64 agent processes decide one after another every tick, so each
finds the caches holding the others' state. Here P processes (spawned, one thread each) build the
shipped network's per-agent form as ``bench`` does and decide every ``--sleep`` seconds; the
figure is the median CPU time of a decision (message + act, ``time.thread_time``) after the
first fifth, over all processes.

``--shared-weights`` gives every ONNX Runtime session its large initializers from one
memory-mapped file per tensor under /dev/shm (``SessionOptions.add_initializer``), with weight
prepacking off (ONNX Runtime copies and repacks prepacked weights per session, so sharing needs it
off): the P processes then read one physical copy of the 1.3 MB of weights instead of P. A probe
(it patches ``graph._session``); ``--no-prepack`` alone is its control.

    python benchmarks/probes/cold_decision.py --processes 1 --sleep 0.002
    python benchmarks/probes/cold_decision.py --processes 32 --sleep 0.03 [--shared-weights | --no-prepack]

Measured 2026-12-25 (SA-CADRL's decision 2.5 ms in bench that hour, a slow one; 3 messages):
alone 0.46-0.55 ms, 32 processes 0.76-0.81 ms (+60%: the cold penalty); 32 processes with shared
weights 0.83, prepacking off without sharing 0.93 (alone: 0.60 / 0.71). Sharing the weights wins
back 0.10 ms of the 0.18 that losing prepacking costs: no gain, not kept. The cold penalty is not
the weights' memory traffic.
"""

from __future__ import annotations

import argparse
import hashlib
import multiprocessing as mp
import os
import time

import numpy as np


def _patch_sessions(shared: bool, prepack: bool) -> None:
    """Replace ``graph._session`` by one that takes initializers from /dev/shm (``shared``) and/or
    turns weight prepacking off (not ``prepack``)."""
    import onnxruntime as ort
    from onnx import load_from_string, numpy_helper

    from commgen_swarm.model import graph

    keep = []  # the mapped arrays and their OrtValues live as long as the sessions

    def session(model: bytes, threads: int = 1):
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        if not prepack:
            options.add_session_config_entry("session.disable_prepacking", "1")
        if shared:
            os.makedirs("/dev/shm/commgen-probe", exist_ok=True)
            for init in load_from_string(model).graph.initializer:
                arr = numpy_helper.to_array(init)
                if arr.size < 1024:
                    continue
                path = f"/dev/shm/commgen-probe/{hashlib.sha1(arr.tobytes()).hexdigest()}.npy"
                if not os.path.exists(path):
                    tmp = f"{path[:-4]}.{os.getpid()}.npy"
                    np.save(tmp, arr)
                    os.replace(tmp, path)
                mapped = np.load(path, mmap_mode="r")
                value = ort.OrtValue.ortvalue_from_numpy(np.asarray(mapped))
                keep.append((mapped, value))
                options.add_initializer(init.name, value)
        return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])

    graph._session = session


def _decisions(args) -> np.ndarray:
    index, count, sleep, messages, shared, prepack = args
    from commgen_swarm.compute import set_compute_threads

    set_compute_threads(1)
    if shared or not prepack:
        _patch_sessions(shared, prepack)
    from commgen_swarm import bench
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.observation import shared_pose

    policy, _ = bench._load_policy("checkpoints/commgen-default")
    bare = SwarmPolicy(policy.model, policy.inference.model_copy(update={"shield": None}), policy.limits)
    sim = bench._scene(messages + 1, index)
    st = sim.state
    obs = bare.inputs(sim.observations()[0], shared_pose(st.position[0], st.heading[0], st.velocity[0]))
    ctrl = bare.agent_controller(0, index)
    received = np.stack([bare.agent_controller(j, index).message(obs[j]) for j in range(1, messages + 1)])
    senders = list(range(1, messages + 1))
    ctrl.act(obs[0], received, senders)
    mine = [obs[0], obs[0] + np.eye(obs.shape[1])[0] * 1e-3]
    out = np.empty(count)
    time.sleep(1.0)  # every process built before the timing starts
    for k in range(count):
        o = mine[k % 2]
        t0 = time.thread_time()
        ctrl.message(o)
        ctrl.act(o, received, senders)
        out[k] = time.thread_time() - t0
        time.sleep(sleep)
    return out[count // 5:]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--processes", type=int, default=32)
    p.add_argument("--decisions", type=int, default=150, help="per process")
    p.add_argument("--sleep", type=float, default=0.03, help="s between a process's decisions")
    p.add_argument("--messages", type=int, default=3)
    p.add_argument("--shared-weights", action="store_true")
    p.add_argument("--no-prepack", action="store_true")
    args = p.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    prepack = not (args.no_prepack or args.shared_weights)  # shared weights must not be repacked per session
    jobs = [(i, args.decisions, args.sleep, args.messages, args.shared_weights, prepack)
            for i in range(args.processes)]
    with mp.get_context("spawn").Pool(args.processes) as pool:
        ms = np.concatenate(pool.map(_decisions, jobs)) * 1e3
    print(f"{args.processes} processes, {args.messages} messages, shared weights {args.shared_weights}, "
          f"prepacking {prepack}: decision CPU median {np.median(ms):.3f} ms, "
          f"mean {ms.mean():.3f}, p90 {np.percentile(ms, 90):.3f}")


if __name__ == "__main__":
    main()
