"""Where the shipped files are: the checkpoints and the scenario files.

They install with the package (``commgen_swarm.checkpoints``, ``commgen_swarm.scenarios``: the
repository's ``checkpoints/`` and ``scenarios/`` folders, mapped in ``pyproject.toml``), so they
are found through :mod:`importlib.resources` the same way from an editable install and from a
wheel, whatever the working directory. A path given by the user is taken as it is when it exists;
only a path that does not exist and names a shipped file (``checkpoints/commgen-default``,
``scenarios/random_4.yaml``, or just the last part) is looked up here.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

DEFAULT_CHECKPOINT = "commgen-default"


def _shipped(package: str, name: str) -> Path:
    # the package installs unzipped (an editable install or a wheel), so its data are real files
    return Path(str(files(package) / name))


def shipped_checkpoint(name: str = DEFAULT_CHECKPOINT) -> Path:
    """The folder of a shipped checkpoint (``commgen-default``: the learned policy's; ``commgen-paper``)."""
    return _shipped("commgen_swarm.checkpoints", name)


def shipped_scenario(name: str) -> Path:
    """A shipped scenario file by name (``random_4.yaml``)."""
    return _shipped("commgen_swarm.scenarios", name)


def checkpoint_folder(path: str | os.PathLike) -> str:
    """``path`` if it exists, else the shipped checkpoint it names (``checkpoints/<name>`` or
    ``<name>``), else ``path`` unchanged (for the caller's own error)."""
    return str(_existing_or_shipped(Path(path), "checkpoints", shipped_checkpoint))


def scenario_file(path: str | os.PathLike) -> Path:
    """``path`` if it exists, else the shipped scenario it names, else ``path`` unchanged."""
    return _existing_or_shipped(Path(path), "scenarios", shipped_scenario)


def _existing_or_shipped(path: Path, folder: str, shipped) -> Path:
    if path.exists() or path.is_absolute():
        return path
    parts = path.parts
    if len(parts) == 1 or (len(parts) == 2 and parts[0] == folder):
        candidate = shipped(parts[-1])
        if candidate.exists():
            return candidate
    return path
