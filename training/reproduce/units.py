"""Resumable units of work: each writes ``OUT/units/NAME.json`` and a done-marker holding its
parameters' hash, so a restarted run skips what already finished (:class:`Units`)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
from pydantic import BaseModel


# =========================================================================== units
def _hash(params) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:16]


def write_json(path: Path, payload) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=_json_default))
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, BaseModel):
        return o.model_dump(mode="json")
    raise TypeError(type(o))


class Units:
    """Resumable steps: result in ``units/NAME.json``, then the marker ``units/NAME.done``."""

    def __init__(self, root: Path, progress: bool) -> None:
        self.root = root / "units"
        self.progress = progress
        self.ran: list[str] = []
        self.skipped: list[str] = []

    def paths(self, name: str) -> tuple[Path, Path]:
        return self.root / f"{name}.json", self.root / f"{name}.done"

    def done(self, name: str, params) -> bool:
        result, marker = self.paths(name)
        if not (marker.exists() and result.exists()):
            return False
        return json.loads(marker.read_text()).get("params") == _hash(params)

    def run(self, name: str, params, fn):
        result_path, marker = self.paths(name)
        if self.done(name, params):
            self.skipped.append(name)
            return json.loads(result_path.read_text())
        marker.unlink(missing_ok=True)
        t0 = time.time()
        result = fn()
        seconds = time.time() - t0
        write_json(result_path, result)
        write_json(marker, {"params": _hash(params), "seconds": round(seconds, 2),
                             "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        self.ran.append(name)
        return result

    def seconds(self) -> dict[str, float]:
        """Duration of every finished unit (over all runs that contributed). A training unit that
        found its run already trained (a changed setting re-ran the unit, the trainer resumed at
        its last step) took a moment; it counts the training run's own clock instead."""
        out = {}
        for marker in sorted(self.root.rglob("*.done")):
            name = str(marker.relative_to(self.root))[:-5]
            seconds = json.loads(marker.read_text())["seconds"]
            if name.startswith("train/"):
                seconds = max(seconds, self._logged_training_seconds(name))
            out[name] = seconds
        return out

    def _logged_training_seconds(self, name: str) -> float:
        """The last ``elapsed_s`` in the unit's training log (``metrics.jsonl`` beside its
        checkpoint), 0 when there is none."""
        try:
            ckpt = json.loads(self.paths(name)[0].read_text()).get("checkpoint")
            lines = (Path(ckpt).parent / "metrics.jsonl").read_text().splitlines()
        except (OSError, ValueError, TypeError, AttributeError):
            return 0.0
        for line in reversed(lines):
            try:
                elapsed = json.loads(line).get("elapsed_s")
            except ValueError:
                continue
            if isinstance(elapsed, (int, float)):
                return float(elapsed)
        return 0.0
