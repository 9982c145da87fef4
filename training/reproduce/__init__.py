"""Reproduce the paper's Section IV (and more) with one command.

    commgen-swarm reproduce [--quick] [--out results] [--workers 2] [--train-workers 2] [--data data/cadrl_4agents]

Trains what is missing, evaluates everything in the batched harness, writes ``OUT/`` (JSON + CSV
+ PNG) and regenerates ``RESULTS.md`` (``RESULTS.quick.md`` and ``results/quick/`` with
``--quick``, which runs the same pipeline on tiny budgets for CI: its numbers mean nothing).

The work is a list of *units* (collect the data, train one method with one seed, evaluate one
method-seed on one setting, ...). A unit writes its result to ``OUT/units/NAME.json`` and then a
done-marker ``OUT/units/NAME.done`` holding its parameters' hash and its duration; a restarted run
skips every unit whose marker matches, so a killed run resumes without redoing finished work
(a killed training unit also resumes from its last checkpoint, via the trainers' own ``latest/``).
Training units run ``--train-workers`` at a time, one torch thread each (:mod:`commgen_swarm.training.side_by_side`).
The report (tables, figures, ``RESULTS.md``) is rebuilt from the unit results on every run.

Experiments (budgets in :data:`FULL` / :data:`QUICK`):

* **Table I** -- success / collision (and time-out, time-to-goal) on random cases with 4 and 8
  agents (plus 6 and 16), cooperative and with 2 non-cooperative agents; rates over the agents
  that run the method; mean ± std over (training seed x evaluation seed) runs. Methods: the
  proposed policy, its ablations (w/o auxiliary loss: lambda_2 = 0; w/o unconditioned loss:
  lambda_1 = 0; w/o communication: needs a training switch, see :data:`NO_COMM_SWITCH`), the
  proposed policy with messages ignored at test time (w = 0; no retraining), decentralized BC,
  decentralized BC with graph-attention communication, centralized BC (4 agents only), and the
  privileged SA-CADRL expert, ORCA and go-to-goal (no training seeds: ± over evaluation seeds).
* **Training curves** from the proposed runs' ``metrics.jsonl`` ("kind": "eval" records).
* **Communication dropout** 0-95% of timesteps without messages (the batched mask model), with
  the real lossy network's curve from a ``commgen_swarm.world.sweep`` result when one exists; trajectories of a
  representative case at 50/75/95%.
* **Guidance sweep** w in {0, 0.5, 1, 2}: trajectories of a 2-agent swap, success on random cases.
* **Real-robot-style execution** (:mod:`commgen_swarm.executor`): raw actions vs look-ahead
  waypoint tracking, without and with sensing + actuation noise, on the 4-robot diagonal swap and
  random cases.

The package, along its seams: :mod:`.experiments` (budgets, methods), :mod:`.units` (resumable
work), :mod:`.steps` (what each experiment runs), :mod:`.plots`, :mod:`.report` (``RESULTS.md``),
:mod:`.pipeline` (the order of the steps and the command line). ``python -m
commgen_swarm.training.reproduce`` runs it as ``commgen-swarm reproduce`` does.
"""

from commgen_swarm.training.reproduce.experiments import (
    DEFAULT_DATA, FULL, METHOD, METHODS, NO_COMM_SWITCH, PAPER_TABLE_I, QUICK, Budget, Method, method_unavailable,
)
from commgen_swarm.training.reproduce.pipeline import main, run_pipeline, scaled_budget
from commgen_swarm.training.reproduce.plots import plot_curves, plot_rate_curve, plot_trajectories
from commgen_swarm.training.reproduce.report import aggregate, build_report
from commgen_swarm.training.reproduce.steps import Context
from commgen_swarm.training.reproduce.units import Units

__all__ = [
    "DEFAULT_DATA", "FULL", "METHOD", "METHODS", "NO_COMM_SWITCH", "PAPER_TABLE_I", "QUICK", "Budget", "Context",
    "Method", "Units", "aggregate", "build_report", "main", "method_unavailable", "plot_curves", "plot_rate_curve",
    "plot_trajectories", "run_pipeline", "scaled_budget",
]
