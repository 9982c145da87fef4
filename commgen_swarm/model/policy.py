"""SwarmPolicy: the trained policy as an API other programs can drive (paper Section III-E).

>>> policy = SwarmPolicy.from_pretrained("checkpoints/commgen-default")
>>> policy.reset(num_agents=4, seed=0)
>>> actions = policy.act(observations, comm_mask)      # [N, 8], [N, N] bool -> [N, 2]

Actions are ``[speed m/s, heading change rad]``, clipped to the agent model's limits
(speed in [0, v_pref], heading change in [-max_heading_change, max_heading_change]).
``comm_mask[i, j]`` is True when agent i received agent j's message (diagonal ignored; None means
every agent hears every other).

Receding horizon, per agent:

* first decision: ``A ~ N(0, I)`` and S Euler steps of the (guided) field from tau = 0 to 1;
* later decisions: warm start ``[a2..aK, aK]`` from the previous plan, corrupt to tau = alpha =
  1 - 1/S, one field evaluation back to tau = 1;
* no message received: the field is conditioned on the null embedding (independent behaviour) or,
  with ``refine_without_messages=False``, the shifted plan is executed unchanged;
* only the first action of the plan is executed;
* with ``inference.shield`` set (only when asked for: ``from_pretrained(path, shield=True)``),
  that action passes the local safety filter of :mod:`commgen_swarm.shield` (each agent's own
  observation and last speed only; not learned, beyond the paper), which replaces it when it
  would bring the agent into its nearest neighbour; the plan itself is kept.

Randomness is per agent and counter-based (:mod:`commgen_swarm.model.noise`): agent i of
episode e draws its d-th decision's noise as a function of ``(seed, e, i, d)`` alone, so the swarm
form, the batched form (any batching of episodes) and the per-agent form
(:meth:`SwarmPolicy.agent_controller`) give the same numbers on the same inputs.

The batched form computes only what acts: episodes whose agents are all done cost nothing, and
the pairwise part of the aggregation runs for the receivers that act this step.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.model.communication import extrapolate_held, raw_dim
from commgen_swarm.model.config import InferenceConfig, ModelConfig
from commgen_swarm.model.fast import plan_step as fast_plan_step
from commgen_swarm.model.network import CommGenModel
from commgen_swarm.model.noise import NoiseStream, agent_keys, plan_noise
from commgen_swarm.resources import checkpoint_folder
from commgen_swarm.shield import command_is_safe, message_obstacles, shield_commands, shield_setting

CHECKPOINT_FORMAT = "commgen-swarm/commgen-policy/v1"
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


class SwarmPolicy:
    """Decentralised communication-conditioned flow policy for N agents (or B x N in batch)."""

    def __init__(self, model: CommGenModel, inference: InferenceConfig | None = None,
                 limits: AgentLimits | None = None) -> None:
        self.model = model.eval()
        self.inference = inference or InferenceConfig()
        if self.inference.shield is not None and self.inference.shield.messages != "off" and \
                not model.config.message_pose:
            raise ValueError("the filter's messages option reads the senders' poses: this checkpoint's "
                             "messages carry none (message_pose is off)")
        if self.inference.ignore_arrived is not None and not model.config.pair_geometry:
            raise ValueError("ignore_arrived reads the sender's observation in its message: this checkpoint's "
                             "messages carry none (pair_geometry is off)")
        self.limits = limits or AgentLimits()
        self._plans: np.ndarray | None = None        # [B, N, K, 2] float32 standardised
        self._has_plan: np.ndarray | None = None     # [B, N] bool
        self._noise_keys: np.ndarray | None = None   # [B, N] uint64 (noise.agent_keys)
        self._noise_count: np.ndarray | None = None  # [B, N] int64 draws so far
        self._seed = 0
        self._last_speed: np.ndarray | None = None  # [B, N] speed executed last step (the shield's)
        self.shield_interventions = 0  # commands the shield replaced since reset
        self._fast = None  # (weights' version stamp, FastNetwork) shared by the agent controllers
        self._weights: list[torch.Tensor] | None = None  # the model's parameters and buffers

    # ----------------------------------------------------------------- settings
    @property
    def guidance_weight(self) -> float:
        return self.inference.guidance_weight

    @guidance_weight.setter
    def guidance_weight(self, w: float) -> None:
        self.inference = self.inference.model_copy(update={"guidance_weight": float(w)})

    @property
    def euler_steps(self) -> int:
        return self.inference.euler_steps

    @euler_steps.setter
    def euler_steps(self, s: int) -> None:
        self.inference = InferenceConfig(**{**self.inference.model_dump(), "euler_steps": int(s)})

    @property
    def horizon(self) -> int:
        return self.model.config.horizon

    @property
    def message_dim(self) -> int:
        """Size of a broadcast message (the learned part, plus the raw observation with pair geometry)."""
        c = self.model.config
        return c.message_dim + raw_dim(c)

    @property
    def input_dim(self) -> int:
        """Numbers per agent :meth:`act` reads: the 8 observed (+ the shared-frame pose, 5, when
        the model has ``message_pose``: :func:`commgen_swarm.observation.policy_inputs`)."""
        return self.model.config.input_dim

    # ----------------------------------------------------------------- checkpoints
    @classmethod
    def from_pretrained(cls, path: str | Path, inference: InferenceConfig | None = None,
                        limits: AgentLimits | None = None, shield=False, **inference_overrides) -> "SwarmPolicy":
        """Load a checkpoint folder (``config.json`` + ``model.safetensors``; no network, no
        pickle; a path that does not exist may name a shipped checkpoint, ``checkpoints/commgen-default``):
        the learned network with the checkpoint's inference settings, and nothing else.
        ``inference_overrides`` (e.g. ``guidance_weight=0.5``) update those settings. The local
        safety filter (:mod:`commgen_swarm.shield`, not learned) is composed only when asked for:
        ``shield=True`` (its defaults) or its fields; False or None leave it out. A filter
        setting stored by an older checkpoint is ignored."""
        path = Path(checkpoint_folder(path))
        meta = json.loads((path / CONFIG_FILE).read_text())
        model = CommGenModel(ModelConfig(**meta["model"]))
        model.load_state_dict(load_file(str(path / WEIGHTS_FILE)))
        stored = {k: v for k, v in meta.get("inference", {}).items() if k != "shield"}
        inf = inference or InferenceConfig(**stored)
        inf = InferenceConfig(**{**inf.model_dump(), **inference_overrides, "shield": shield_setting(shield or None)})
        return cls(model, inf, limits)

    def save_pretrained(self, path: str | Path, extra: dict | None = None) -> None:
        save_checkpoint(self.model, path, self.inference, extra)

    # ----------------------------------------------------------------- episodes
    def reset(self, num_agents: int, seed: int = 0, batch_size: int | None = None,
              episodes=None) -> None:
        """Forget all plans; re-key the per-agent noise. batch_size None = the swarm form (B=1);
        episodes [B] int: the episodes' numbers the noise is keyed on (default 0..B-1); seed an
        int, or [B] (each episode's: Cases.seeds)."""
        b = 1 if batch_size is None else int(batch_size)
        n = int(num_agents)
        self._seed = seed if np.ndim(seed) == 0 else np.asarray(seed, dtype=np.int64).reshape(b)
        self._plans = np.zeros((b, n, self.horizon, 2), dtype=np.float32)
        self._has_plan = np.zeros((b, n), dtype=bool)
        self._plan_reference = np.ones((b, n, 2))  # (v_pref, phi) of the observation behind each plan
        ids = np.arange(b) if episodes is None else np.asarray(episodes, dtype=np.int64).reshape(b)
        self._noise_keys = agent_keys(seed, ids, np.arange(n))
        self._noise_count = np.zeros((b, n), dtype=np.int64)
        self._held: np.ndarray | None = None                      # [B, N, N, d_m] i's last message from j
        self._held_age = np.full((b, n, n), np.iinfo(np.int32).max // 2, dtype=np.int64)  # steps since
        self._last_speed = np.zeros((b, n))  # agents start at rest
        self.shield_interventions = 0

    def select_episodes(self, index) -> None:
        """Batched form: keep the episodes ``index`` [B'] (plans, noise counters, last speeds) and
        forget the others."""
        index = np.asarray(index, dtype=np.int64)
        self._plans, self._plan_reference = self._plans[index], self._plan_reference[index]
        self._has_plan, self._last_speed = self._has_plan[index], self._last_speed[index]
        self._noise_keys, self._noise_count = self._noise_keys[index], self._noise_count[index]
        self._held_age = self._held_age[index]
        if np.ndim(self._seed):
            self._seed = self._seed[index]
        if self._held is not None:
            self._held = self._held[index]

    def act(self, observations: np.ndarray, comm_mask: np.ndarray | None = None,
            active: np.ndarray | None = None, pose: np.ndarray | None = None) -> np.ndarray:
        """Swarm form. observations [N, 8]; comm_mask [N, N] bool or None; active [N] bool or None
        (inactive agents keep their plan and get zeros); pose [N, 5] the agents' shared-frame
        poses, needed by a ``message_pose`` model (:meth:`inputs`) -> actions [N, 2] float64."""
        obs = np.asarray(observations)[None]
        mask = None if comm_mask is None else np.asarray(comm_mask, dtype=bool)[None]
        act = None if active is None else np.asarray(active, dtype=bool)[None]
        return self.act_batch(obs, mask, act, None if pose is None else np.asarray(pose)[None])[0]

    def inputs(self, observations: np.ndarray, pose: np.ndarray | None = None) -> np.ndarray:
        """What the network reads per agent: observations [..., 8], and for a ``message_pose``
        model the shared-frame poses [..., 5] (``observation.shared_pose``: x, y, heading, v_x,
        v_y) after them; inputs that already have the pose ([..., 13]) pass as they are."""
        observations = np.asarray(observations, dtype=np.float64)
        width = observations.shape[-1]
        if width == self.input_dim and pose is None:
            return observations
        if width == 8 and self.input_dim > 8:
            if pose is None:
                raise ValueError("this checkpoint's messages carry the sender's pose (message_pose): pass "
                                 "pose=[..., 5] ([x, y, heading, v_x, v_y] in a frame all agents share), or "
                                 "use checkpoints/commgen-local, whose messages need none")
            return np.concatenate([observations, np.asarray(pose, dtype=np.float64)], axis=-1)
        raise ValueError(f"observations must be [..., 8]{' (+ pose [..., 5])' if self.input_dim > 8 else ''}, "
                         f"got [..., {width}]{' and a pose this checkpoint does not use' if pose is not None else ''}")

    def act_batch(self, observations: np.ndarray, comm_mask: np.ndarray | None = None,
                  active: np.ndarray | None = None, pose: np.ndarray | None = None) -> np.ndarray:
        """Batched form. observations [B, N, 8]; comm_mask [B, N, N] bool or None (all links);
        active [B, N] bool or None (all); pose [B, N, 5] (a ``message_pose`` model's; :meth:`inputs`)
        -> actions [B, N, 2] float64 (zeros where inactive).
        Every agent, active or not, sends its message (done agents are still obstacles); only the
        episodes with an active agent are computed, and the aggregation only for active agents.
        Runs on the execution network (:meth:`fast_network`), the per-agent form's."""
        observations = self.inputs(observations, pose)
        b, n, _ = observations.shape
        if self._plans is None or self._plans.shape[:2] != (b, n):
            if np.ndim(self._seed):
                raise ValueError(f"reset with one seed per episode for {len(self._seed)} episodes; got {b}")
            self.reset(n, self._seed, b)
        act = np.ones((b, n), dtype=bool) if active is None else np.asarray(active, dtype=bool)
        out = np.zeros((b, n, 2))
        rows = np.argwhere(act)
        if len(rows) == 0:
            return out
        bi, ri = rows[:, 0], rows[:, 1]
        live = np.flatnonzero(act.any(axis=1))                      # episodes computed this step
        li = np.searchsorted(live, bi)                              # row -> its episode among `live`
        net = self.fast_network()
        obs = observations[live]
        features_all = net.features(obs)                            # [L, N, F]
        messages = net.messages(features_all, obs)                  # [L, N, d_m]
        received = ~np.eye(n, dtype=bool)[ri]                       # [M, N]
        if comm_mask is not None:
            received &= np.asarray(comm_mask, dtype=bool)[bi, ri]
        shield = self.inference.shield
        heard = (messages[li], received) if shield is not None and shield.messages != "off" else None
        if self.inference.ignore_arrived is not None:  # the network's input only: the filter still sees them
            received = received & ~net.from_arrived(messages, self.inference.ignore_arrived)[li]
        if self.inference.message_hold > 0:
            m_bar, has_message = self._aggregate_held(net, messages, live, li, bi, ri, received)
        else:
            m_bar, has_message = net.aggregate_all(messages, li, ri, received)
        own = observations[bi, ri]
        plans, commands, replaced = decide(
            net, self.inference, self.limits, features_all[li, ri], m_bar, has_message, self._plans[bi, ri],
            self._has_plan[bi, ri], own, self._last_speed[bi, ri], lambda draw: self._draw_noise(bi, ri, draw),
            heard)
        self.shield_interventions += int(replaced.sum())
        self._plans[bi, ri] = plans
        self._has_plan[bi, ri] = True
        self._plan_reference[bi, ri] = own[:, [2, 1]]
        out[bi, ri] = commands
        self._last_speed = out[..., 0].copy()  # inactive agents stand still
        return out

    def _aggregate_held(self, net, messages, live, li, bi, ri, received):
        """Aggregation with held messages (``inference.message_hold``): what each acting receiver
        heard this step replaces what it held from that sender; a sender not heard for more than
        ``message_hold`` steps drops out."""
        b, n = self._held_age.shape[:2]
        if self._held is None:
            self._held = np.zeros((b, n, n, messages.shape[-1]), dtype=np.float32)
        self._held_age[bi, ri] += 1
        fresh = np.argwhere(received)                               # (row, sender)
        rows, senders = fresh[:, 0], fresh[:, 1]
        self._held[bi[rows], ri[rows], senders] = messages[li[rows], senders]
        self._held_age[bi[rows], ri[rows], senders] = 0
        usable = self._held_age[bi, ri] <= self.inference.message_hold
        usable[np.arange(len(ri)), ri] = False
        held = self._held[bi, ri]                                   # [M, N, d_m] (a copy)
        if self.inference.held_pose_dt > 0 and self.model.config.message_pose:
            extrapolate_held(held, np.where(usable, self._held_age[bi, ri], 0), self.model.config.message_dim,
                             self.inference.held_pose_dt)
        return net.aggregate_pairs(messages[li, ri], held, usable)

    def _draw_noise(self, bi: np.ndarray, ri: np.ndarray, draw: np.ndarray) -> np.ndarray:
        """Starting noise [M, K, 2] float32 of the rows (episode bi, agent ri) that draw (zeros
        elsewhere), scaled by the inference's noise_scale; advances those agents' counters."""
        noise = np.zeros((len(bi), self.horizon, 2), dtype=np.float32)
        if draw.any():
            eb, ea = bi[draw], ri[draw]
            noise[draw] = plan_noise(self._noise_keys[eb, ea], self._noise_count[eb, ea], self.horizon)
            self._noise_count[eb, ea] += 1
        return noise * np.float32(self.inference.noise_scale)

    def current_plans(self, pref_speed: np.ndarray | None = None) -> np.ndarray:
        """Current plans [B, N, K, 2] ``[speed, heading change]`` in physical units (not clipped),
        the first row being the policy's action before the safety filter (the executed one unless the
        filter replaced it); zeros before an agent's first act. Plans are
        read against the observation they were made from (its v_pref and phi), so ``pref_speed``
        is accepted for compatibility and not needed."""
        assert self._plans is not None, "call reset/act first"
        plans = self.fast_network().plans_in_units(self._plans, self._plan_reference)
        return np.where(self._has_plan[..., None, None], plans, 0.0)

    def fast_network(self):
        """The execution-time copy of the network (:class:`commgen_swarm.model.fast.FastNetwork`,
        ~1.5 MB of float32 weights), built once and shared by every :class:`AgentController` of
        this policy; built before a fork (the launcher's preload), by every agent process too: one
        copy of the weights in memory and in the CPU caches instead of one per process. Rebuilt
        when the weights changed since (torch's in-place version counters)."""
        from commgen_swarm.model.fast import FastNetwork

        if self._weights is None:  # the tensors themselves never change, only their contents
            self._weights = list(itertools.chain(self.model.parameters(), self.model.buffers()))
        try:
            stamp = tuple(t._version for t in self._weights)
        except RuntimeError:  # inference-mode tensors keep no version counter: never cache
            return FastNetwork(self.model)
        if self._fast is None or self._fast[0] != stamp:
            self._fast = (stamp, FastNetwork(self.model))
        return self._fast[1]

    def agent_controller(self, agent_index: int, seed: int = 0, episode: int = 0) -> "AgentController":
        """Per-agent form for the process runtime (same numbers as the swarm form reset with the
        same seed)."""
        return AgentController(self, agent_index, seed, episode)


class AgentController:
    """One agent's policy: ``message(obs)`` to broadcast, then ``act(obs, received)``.

    Runs the swarm form's code on one row (:func:`decide` on the execution copy of the network,
    :mod:`commgen_swarm.model.fast`), so both forms give the same numbers; without torch's
    per-op overhead one decision takes a fraction of a millisecond on one core."""

    def __init__(self, policy: SwarmPolicy, agent_index: int, seed: int = 0, episode: int = 0) -> None:
        self.policy = policy
        self.agent_index, self.seed, self.episode = int(agent_index), int(seed), int(episode)
        self._net = policy.fast_network()
        self._input_dim = policy.input_dim
        self.reset()

    def reset(self) -> None:
        self._plan = np.zeros((1, self.policy.horizon, 2), dtype=np.float32)  # [1, K, 2]: one row of the swarm form
        self._has_plan = np.zeros(1, dtype=bool)
        self._noise = NoiseStream(self.seed, self.episode, self.agent_index, self.policy.horizon,
                                  scale=self.policy.inference.noise_scale)
        self._obs = np.zeros(8)
        self._last_speed = np.zeros(1)  # the speed executed last step (the shield's own velocity)
        self.shield_interventions = 0
        self._cache: tuple | None = None  # (obs bytes, obs, features, message)
        self._held: dict[int, tuple] = {}  # sender -> (message, the step it arrived) (message_hold)
        self._step = 0

    def _with_held(self, received: np.ndarray, senders) -> np.ndarray:
        """``inference.message_hold``: this step's messages replace what was held from their
        senders; every sender heard within the last message_hold steps counts -> [k', d_m]."""
        hold = self.policy.inference.message_hold
        if senders is None:
            raise ValueError("message_hold needs the senders of the received messages (act(..., senders=...))")
        if len(senders) != received.shape[0]:
            raise ValueError(f"{received.shape[0]} messages but {len(senders)} senders")
        self._step = step = self._step + 1
        held = self._held
        for j, m in zip(senders, received):
            held[int(j)] = (m, step)
        held.pop(self.agent_index, None)
        if len(held) > len(senders):  # some held messages did not arrive this step: drop the stale ones
            self._held = held = {j: e for j, e in held.items() if step - e[1] <= hold}
        if not held:
            return received[:0]
        if len(held) == len(senders) and all(a < b for a, b in zip(senders, senders[1:])):
            return received  # every held message arrived this step, in sender order: nothing to gather
        order = sorted(held)
        out = np.empty((len(order), received.shape[1]), dtype=np.float32)
        for row, j in enumerate(order):
            out[row] = held[j][0]
        dt = self.policy.inference.held_pose_dt
        if dt > 0 and self.policy.model.config.message_pose:
            ages = np.array([step - held[j][1] for j in order], dtype=np.int64)
            extrapolate_held(out, ages, self.policy.model.config.message_dim, dt)
        return out

    def _encode(self, observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """obs [8] -> (obs [8] float64, features [1, F], message [1, d_m]), cached per observation
        (its bytes: message() and act() of one tick encode the same observation once)."""
        obs = np.asarray(observation, dtype=np.float64).reshape(self._input_dim)
        key = obs.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1:]
        row = obs[None].astype(np.float32)  # the network reads float32: converted once for both
        features = self._net.features(row)
        self._cache = (key, obs.copy(), features, self._net.messages(features, row))
        return self._cache[1:]

    def message(self, observation: np.ndarray, pose: np.ndarray | None = None) -> np.ndarray:
        """obs [8] (and the agent's shared-frame pose [5] for a ``message_pose`` model, or the
        two as one [13]) -> message m_i [d_m] float32."""
        return self._encode(self._inputs(observation, pose))[2][0].copy()

    def _inputs(self, observation, pose):
        if pose is None and np.size(observation) == self._input_dim:
            return observation  # the common case, without a copy
        return self.policy.inputs(np.asarray(observation, dtype=np.float64).reshape(-1), pose)

    def act(self, observation: np.ndarray, received: np.ndarray | None = None, senders=None,
            pose: np.ndarray | None = None) -> np.ndarray:
        """obs [8] (+ pose [5], as in :meth:`message`), received [k, d_m] messages of the peers
        heard this step (k may be 0, or None), senders [k] their agent indices (needed with
        ``message_hold``) -> action [2] float64 within the agent model's limits. The swarm form's
        decision (:func:`decide`) for one row."""
        net, inference = self._net, self.policy.inference
        obs, features, own = self._encode(self._inputs(observation, pose))
        rec = np.zeros((0, own.shape[1]), np.float32) if received is None else \
            np.asarray(received, dtype=np.float32).reshape(-1, own.shape[1])
        heard = None if inference.shield is None or inference.shield.messages == "off" else \
            (rec[None], np.ones((1, len(rec)), dtype=bool))  # this step's messages, before any held ones
        if inference.ignore_arrived is not None and len(rec):  # the network's input only (the filter sees them)
            keep = ~net.from_arrived(rec, inference.ignore_arrived)
            if not keep.all():
                rec = rec[keep]
                senders = None if senders is None else [j for j, k in zip(senders, keep) if k]
        if inference.message_hold > 0:
            rec = self._with_held(rec, [] if received is None and senders is None else senders)
        heard_pairs = net.heard_one(own, rec[None])  # the aggregation runs inside the guided step's graph
        m_bar, has_message = (heard_pairs, _ONE_TRUE) if heard_pairs is not None else \
            net.aggregate_pairs(own, rec[None], one_agent=True)
        plans, commands, replaced = decide(
            net, inference, self.policy.limits, features, m_bar, has_message, self._plan, self._has_plan,
            obs[None], self._last_speed, self._draw_noise, heard)
        self.shield_interventions += int(replaced[0])
        self._plan, self._obs = plans, obs
        self._has_plan[0] = True
        self._last_speed[0] = commands[0, 0]
        return commands[0]

    def _draw_noise(self, draw: np.ndarray) -> np.ndarray:
        """[1] bool -> this decision's starting noise [1, K, 2] (zeros when it draws none)."""
        if not draw[0]:
            return np.zeros((1, self.policy.horizon, 2), dtype=np.float32)
        return self._noise.next_row()

    @property
    def plan(self) -> np.ndarray:
        """Current plan [K, 2] in physical units (before clipping; zeros before the first act)."""
        if not self._has_plan[0]:
            return np.zeros((self.policy.horizon, 2))
        return self._net.plans_in_units(self._plan[0], self._obs[[2, 1]])


_ONE_TRUE, _ONE_FALSE = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
_ONE_TRUE.flags.writeable = _ONE_FALSE.flags.writeable = False


def decide(net, inference: InferenceConfig, limits: AgentLimits, features: np.ndarray, m_bar: np.ndarray,
           has_message: np.ndarray, previous: np.ndarray, has_plan: np.ndarray, obs: np.ndarray,
           last_speed: np.ndarray, draw_noise, heard=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One decision of M agents, the same for the swarm, batched and per-agent forms: the
    receding-horizon step (:func:`commgen_swarm.model.fast.plan_step`), the plan's first command
    clipped to the limits, then the safety filter if the inference asks for it.

    features [M, F]; m_bar [M, d_c]; has_message, has_plan [M] bool; previous [M, K, 2]
    standardised plans; obs [M, 8 (+ 5 pose)] raw (float64); last_speed [M]; draw_noise: keep [M]
    bool -> the starting noise [M, K, 2] of the rows marked (scaled; zeros elsewhere); heard: for
    the filter's ``messages`` option, (messages [M, J, d_m], heard [M, J] bool) this step's. Returns
    (plans [M, K, 2] float32, commands [M, 2] float64, replaced [M] bool)."""
    if len(obs) == 1:  # the per-agent form: its one row's kind from plain bools
        kept = bool(has_plan[0]) and not inference.refine_without_messages and not bool(has_message[0])
        keep, draw = (_ONE_TRUE, _ONE_FALSE) if kept else (_ONE_FALSE, _ONE_TRUE)
    else:
        keep = np.zeros_like(has_plan) if inference.refine_without_messages else has_plan & ~has_message
        draw = ~keep
    noise = draw_noise(draw)
    plans = fast_plan_step(net, inference, features, m_bar, has_message, previous, has_plan, noise, keep, obs[:, 1])
    if len(obs) == 1:  # the per-agent form: the same arithmetic in plain floats
        commands = limits.clip_one(*net.first_action_one(plans[0], float(obs[0, 2]), float(obs[0, 1])),
                                   float(obs[0, 2]))[None]
    else:
        commands = limits.clip(net.first_actions(plans, obs), obs[:, 2])
    if inference.shield is None:
        return plans, commands, _ONE_FALSE if len(obs) == 1 else np.zeros(len(obs), dtype=bool)
    others = None if heard is None else message_obstacles(obs, *heard, net.message_dim, inference.shield)
    if others is None and inference.shield.messages != "off":
        raise ValueError("the filter's messages option needs this step's messages (decide(..., heard=...))")
    if len(obs) == 1 and others is None and command_is_safe(obs[0], commands[0, 0], commands[0, 1],
                                                            float(last_speed[0]), inference.shield):
        return plans, commands, _ONE_FALSE  # the filter's test in plain floats
    commands, replaced = shield_commands(obs[:, :8], commands, last_speed, limits, inference.shield, others)
    return plans, commands, replaced


def save_checkpoint(model: CommGenModel, path: str | Path, inference: InferenceConfig | None = None,
                    extra: dict | None = None) -> None:
    """Write ``config.json`` + ``model.safetensors`` into the folder ``path``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": CHECKPOINT_FORMAT,
        "model": model.config.model_dump(mode="json"),
        "inference": (inference or InferenceConfig()).model_dump(mode="json"),
        **(extra or {}),
    }
    state = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    save_file(state, str(path / WEIGHTS_FILE))
    (path / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
