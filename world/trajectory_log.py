"""The recorder's compact trajectory log: JSON lines written and flushed record by record
(:class:`TrajectoryLog`), read back into arrays by :func:`load_trajectory` (a torn last line is skipped).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


# -- the trajectory log ------------------------------------------------------------------------------
class TrajectoryLog:
    """Append-only JSON-lines log, one object per line, flushed after every line.

    Line types: ``{"type": "scene", goals, radii, names, policies}``, ``{"type": "tick", tick,
    sim_time, positions [N][2], headings [N], velocities [N][2], statuses [N]}``,
    ``{"type": "event", tick, kind, agent, text}``, ``{"type": "links", tick, delivered [[s, r], ...]}``.
    :meth:`close` also writes the ticks as a compact ``.npz`` beside it (see :func:`load_trajectory`).
    """

    def __init__(self, path: str | Path, fsync: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 -- closed in close()
        self._fsync = fsync

    def write(self, record: dict[str, Any]) -> None:
        if self._file.closed:
            return
        self._file.write(json.dumps(record, separators=(",", ":"), allow_nan=True) + "\n")
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def close(self) -> Path | None:
        """Close the log and write ``<log stem>.npz``; returns the npz path (None if no ticks)."""
        if self._file.closed:
            return None
        self._file.close()
        data = load_trajectory(self.path)
        if data["tick"].size == 0:
            return None
        npz = self.path.with_suffix(".npz")
        tmp = npz.with_name(npz.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **{k: v for k, v in data.items() if isinstance(v, np.ndarray)})
        os.replace(tmp, npz)
        return npz


def load_trajectory(path: str | Path) -> dict[str, Any]:
    """Read a trajectory log (``.jsonl``, or the ``.npz`` written at close).

    Returns arrays ``tick`` [T], ``sim_time`` [T], ``positions`` [T, N, 2], ``headings`` [T, N],
    ``velocities`` [T, N, 2], ``statuses`` [T, N] (int8), and from a ``.jsonl`` also ``goals`` [N, 2],
    ``radii`` [N], ``names`` / ``policies`` (lists), ``events`` and ``links`` (lists of dicts).
    A torn last line (the process died mid-write) is skipped.
    """
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    ticks: list[dict] = []
    out: dict[str, Any] = {"events": [], "links": []}
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            kind = rec.get("type")
            if kind == "tick":
                ticks.append(rec)
            elif kind == "scene":
                out["goals"] = np.asarray(rec["goals"], dtype=np.float64).reshape(-1, 2)
                out["radii"] = np.asarray(rec["radii"], dtype=np.float64)
                out["names"], out["policies"] = rec.get("names"), rec.get("policies")
            elif kind == "event":
                out["events"].append(rec)
            elif kind == "links":
                out["links"].append(rec)
    n = len(ticks[0]["headings"]) if ticks else 0
    ticks = [t for t in ticks if len(t["headings"]) == n]
    t_len = len(ticks)
    out["tick"] = np.array([t["tick"] for t in ticks], dtype=np.int64)
    out["sim_time"] = np.array([t["sim_time"] for t in ticks], dtype=np.float64)
    out["positions"] = np.array([t["positions"] for t in ticks], dtype=np.float64).reshape(t_len, n, 2)
    out["headings"] = np.array([t["headings"] for t in ticks], dtype=np.float64).reshape(t_len, n)
    out["velocities"] = np.array([t["velocities"] for t in ticks], dtype=np.float64).reshape(t_len, n, 2)
    out["statuses"] = np.array([t["statuses"] for t in ticks], dtype=np.int8).reshape(t_len, n)
    return out


