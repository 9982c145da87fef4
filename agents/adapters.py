"""Per-agent policy adapters: what an agent process runs each tick.

An adapter is the small interface between the tick protocol and a policy::

    adapter.communicates             # True: it publishes a radio message every tick
    adapter.privileged               # True: it needs the world's privileged state (experts)
    adapter.message(obs [8]) -> np.ndarray [d] float32 | None
    adapter.act(obs [8], received [k, d] float32, state: WorldState | None, senders [k] ints = ()) -> np.ndarray [2]
    adapter.plan -> np.ndarray [K, 2] | None   # the action plan behind the last act (telemetry)

``received`` holds the k peers' messages of *this* tick that arrived within the comm window,
ordered by sender id (k = 0 when nothing arrived: a blackout, or every peer's message lost).
``state`` is a B=1 :class:`~commgen_swarm.simulator.WorldState` for privileged adapters, else None.
"""

from __future__ import annotations

import numpy as np

from commgen_swarm.agent_model import wrap_angle


class NonCooperativeAdapter:
    """Turn to the goal, drive at preferred speed, from the local observation alone:
    speed = v_pref = obs[2], heading change = -phi = -obs[1]."""

    communicates = False
    privileged = False

    def __init__(self) -> None:
        self.plan = None

    def message(self, obs):
        return None

    def act(self, obs, received, state, senders=()):
        action = np.array([obs[2], float(wrap_angle(-obs[1]))])
        self.plan = action[None]
        return action


class BatchedPolicyAdapter:
    """A batched :class:`~commgen_swarm.policies.base.Policy` (CADRL, ORCA) run for one agent on
    the B=1 world state the world sends to experts (controlled mask = just this agent). Called
    every tick while the agent is active, it sees the same state sequence as in the batched
    simulator, so its internal filters (CADRL's turning direction) evolve identically."""

    communicates = False
    privileged = True

    def __init__(self, policy, index: int, sim_config) -> None:
        self.policy = policy
        self.index = index
        self.sim_config = sim_config
        self._reset = False
        self.plan = None

    def message(self, obs):
        return None

    def act(self, obs, received, state, senders=()):
        if state is None:
            raise ValueError(f"{self.policy.name} needs the privileged state")
        controlled = np.zeros(state.status.shape, dtype=bool)
        controlled[0, self.index] = True
        if not self._reset:
            self.policy.reset(state, controlled, self.sim_config)
            self._reset = True
        action = np.asarray(self.policy.act(state, controlled), dtype=np.float64)[0, self.index]
        self.plan = action[None]
        return action


class EchoAdapter(NonCooperativeAdapter):
    """Test policy: non-cooperative motion plus a ``dim``-number radio message
    ``[sender, counter, obs[0], ...]``; remembers what it heard (``self.heard_log``)."""

    communicates = True

    def __init__(self, index: int, dim: int = 16) -> None:
        super().__init__()
        self.index = index
        self.dim = dim
        self.counter = 0
        self.heard_log: list[int] = []

    def message(self, obs):
        m = np.zeros(self.dim, dtype=np.float32)
        m[0] = self.index
        m[1] = self.counter
        m[2:2 + min(8, self.dim - 2)] = obs[: min(8, self.dim - 2)]
        self.counter += 1
        return m

    def act(self, obs, received, state, senders=()):
        self.heard_log.append(len(received))
        return super().act(obs, received, state, senders)


class CommgenAdapter:
    """The learned communication-conditioned policy's per-agent controller
    (``SwarmPolicy.agent_controller(index, seed)``): message(obs) -> m_i [d_m]; act(obs,
    received [k, d_m]) -> first action of the refined plan; plan [K, 2]."""

    communicates = True
    privileged = False

    def __init__(self, controller) -> None:
        self.ctrl = controller
        self.needs_pose = bool(controller.policy.model.config.message_pose)  # obs [8] + own pose [5]

    @property
    def plan(self):
        try:
            return np.asarray(self.ctrl.plan, dtype=np.float32)
        except Exception:  # a controller before its first act
            return None

    @property
    def shield_interventions(self) -> int:
        """Commands the controller's safety filter replaced so far (0 with the filter off)."""
        return int(self.ctrl.shield_interventions)

    def message(self, obs):
        return np.asarray(self.ctrl.message(np.asarray(obs, dtype=np.float32)), dtype=np.float32)

    def act(self, obs, received, state, senders=()):
        return np.asarray(self.ctrl.act(np.asarray(obs, dtype=np.float32),
                                        np.asarray(received, dtype=np.float32), senders=list(senders)),
                          dtype=np.float64)


_SWARM_CACHE: dict[str, object] = {}
CHECKPOINT_FILES = ("config.json", "model.safetensors")


class CheckpointError(ValueError):
    """A commgen checkpoint folder that cannot be loaded; the message names it and what is wrong."""


def load_swarm_policy(checkpoint: str, limits=None, **options):
    """The learned policy, loaded once per process (the launcher preloads it before forking).
    limits: the run's AgentLimits (the policy clips, and its safety filter searches, within them).
    Raises :class:`CheckpointError` (one line) for a folder that is missing, incomplete or corrupt."""
    from commgen_swarm.resources import checkpoint_folder

    checkpoint = checkpoint_folder(checkpoint)
    key = f"{checkpoint}|{limits!r}|{sorted(options.items())}"
    if key not in _SWARM_CACHE:
        try:
            from commgen_swarm import SwarmPolicy
        except ImportError as exc:
            raise ImportError("commgen agents need commgen_swarm.SwarmPolicy (the learned policy), "
                              "which is not available in this checkout") from exc
        _check_checkpoint_folder(checkpoint)
        try:
            _SWARM_CACHE[key] = SwarmPolicy.from_pretrained(checkpoint, limits=limits, **options)
        except Exception as exc:  # json, pydantic, safetensors and torch each raise their own
            detail = " ".join(str(exc).split())[:200]
            raise CheckpointError(
                f"checkpoint {checkpoint}: cannot be loaded ({type(exc).__name__}: {detail})") from None
    return _SWARM_CACHE[key]


def _check_checkpoint_folder(checkpoint) -> None:
    from pathlib import Path

    path = Path(checkpoint)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {checkpoint}: no such folder (a checkpoint is a folder "
                              f"with {' and '.join(CHECKPOINT_FILES)})")
    for name in CHECKPOINT_FILES:
        if not (path / name).is_file():
            raise CheckpointError(f"checkpoint {checkpoint}: {name} is missing")


def make_adapter(name: str, index: int, spec):
    """The adapter of agent ``index`` running policy ``name`` (its row of
    :mod:`commgen_swarm.policies.registry`; a RunSpec gives checkpoint, seed and the simulator
    config)."""
    from commgen_swarm.policies.registry import RUNTIME_POLICIES, policy_info, resolve

    return resolve(policy_info(name, RUNTIME_POLICIES).adapter)(name, index, spec)


def noncooperative_adapter(name: str, index: int, spec) -> NonCooperativeAdapter:
    return NonCooperativeAdapter()


def echo_adapter(name: str, index: int, spec) -> EchoAdapter:
    return EchoAdapter(index)


def batched_adapter(name: str, index: int, spec) -> BatchedPolicyAdapter:
    """A privileged batched policy (the experts, ORCA) for one agent."""
    from commgen_swarm.policies import make_policy

    return BatchedPolicyAdapter(make_policy(name), index, spec.sim_config())


def commgen_adapter(name: str, index: int, spec) -> CommgenAdapter:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    policy = load_swarm_policy(spec.checkpoint, limits=spec.sim_config().limits, **spec.policy_options)
    # CommgenPolicy(seed=spec.seed)'s noise for case 0, so the runtime and the batched mask
    # model draw the same noise
    return CommgenAdapter(policy.agent_controller(index, seed=spec.seed, episode=0))


def preload(spec) -> None:
    """Heavy imports and weights a launcher loads once before forking agents (each policy's
    ``preload`` in the registry)."""
    from commgen_swarm.policies.registry import BY_NAME, resolve

    for name in sorted(set(spec.policies)):
        info = BY_NAME.get(name)
        if info is not None and info.preload:
            resolve(info.preload)(spec)


def preload_cadrl(spec) -> None:
    from commgen_swarm.policies.cadrl import load_value_network

    load_value_network()


def preload_ga3c(spec) -> None:
    from commgen_swarm.policies.ga3c import load_weights

    load_weights()


def preload_commgen(spec) -> None:
    import torch

    torch.set_num_threads(1)
    # the NumPy weights too: built here, every forked agent shares one copy of them
    load_swarm_policy(spec.checkpoint, limits=spec.sim_config().limits, **spec.policy_options).fast_network()
