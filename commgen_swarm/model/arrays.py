"""The few array primitives the model's input and output transforms need, for NumPy and torch.

The featurizer, the pair geometry, the tau embedding and the plan denormalisation are each
written once (in :mod:`.normalization`, :mod:`.communication` and :mod:`.flow`) against this
small interface, so the torch modules (training) and the NumPy network (inference,
:mod:`.fast`) run the very same formulas. ``ops_of(x)`` picks the backend from the array's type.
Every primitive keeps each backend's own arithmetic (NumPy's ``sqrt(x*x + y*y)`` for a 2-vector's
length, torch's ``vector_norm``), so neither side's numbers changed when the twins were merged.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


def _numpy_ops() -> SimpleNamespace:
    return SimpleNamespace(
        sqrt=np.sqrt, cos=np.cos, sin=np.sin, exp=np.exp, atan2=np.arctan2, remainder=np.remainder,
        norm2=lambda x, y: np.sqrt(x * x + y * y),
        at_most=np.minimum,
        broadcast=np.broadcast_arrays,
        stack=lambda parts: np.stack(parts, axis=-1),
        concat=lambda parts: np.concatenate(parts, axis=-1),
        arange=lambda n, like: np.arange(n, dtype=like.dtype),
    )


def _torch_ops() -> SimpleNamespace:
    import torch

    return SimpleNamespace(
        sqrt=torch.sqrt, cos=torch.cos, sin=torch.sin, exp=torch.exp, atan2=torch.atan2,
        remainder=torch.remainder,
        norm2=lambda x, y: torch.linalg.vector_norm(torch.stack([x, y], dim=-1), dim=-1),
        at_most=lambda x, bound: x.clamp(max=bound),
        broadcast=torch.broadcast_tensors,
        stack=lambda parts: torch.stack(parts, dim=-1),
        concat=lambda parts: torch.cat(parts, dim=-1),
        arange=lambda n, like: torch.arange(n, dtype=like.dtype, device=like.device),
    )


_NUMPY = _numpy_ops()
_TORCH = None


def ops_of(x):
    """The primitives for ``x``'s backend: NumPy for an ndarray (or scalar), torch for a tensor."""
    global _TORCH
    if isinstance(x, (np.ndarray, np.generic, float, int)):
        return _NUMPY
    if _TORCH is None:
        _TORCH = _torch_ops()
    return _TORCH
