"""The few array primitives the model's input and output transforms need: NumPy, torch, floats.

The featurizer, the pair geometry, the tau embedding and the plan denormalisation are each
written once (in :mod:`.normalization`, :mod:`.communication` and :mod:`.flow`) against this
small interface, so the torch modules (training) and the NumPy network (inference,
:mod:`.fast`) run the very same formulas. ``ops_of(x)`` picks the backend from the input's type:
an ndarray, a tensor, or a list/tuple of plain floats (one observation: the per-agent form's
featurizer and pair geometry, where NumPy's per-call overhead would be most of the time).
Every primitive keeps each backend's own arithmetic (NumPy's ``sqrt(x*x + y*y)`` for a 2-vector's
length, torch's ``vector_norm``), so neither side's numbers changed when the twins were merged;
the float backend computes in float64 (``math``) and its callers round to float32.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np


def _numpy_columns(parts) -> np.ndarray:
    """Stack arrays (broadcast against each other) along a new last axis: [...] x P -> [..., P].
    (Concatenation or column assignment: on the per-agent form's tiny arrays a third of np.stack's time.)"""
    shape = parts[0].shape
    if all(p.shape == shape for p in parts):  # nothing to broadcast: one concatenation
        return np.concatenate([p[..., None] for p in parts], axis=-1)
    out = np.empty(np.broadcast(*parts).shape + (len(parts),), dtype=np.result_type(*parts))
    for k, part in enumerate(parts):
        out[..., k] = part
    return out


def _numpy_ops() -> SimpleNamespace:
    return SimpleNamespace(
        columns=lambda x: tuple(x[..., k] for k in range(x.shape[-1])),
        sqrt=np.sqrt, cos=np.cos, sin=np.sin, exp=np.exp, atan2=np.arctan2, remainder=np.remainder,
        norm2=lambda x, y: np.sqrt(x * x + y * y),
        at_most=np.minimum,
        stack=_numpy_columns,
        concat=lambda parts: np.concatenate(parts, axis=-1),
        arange=lambda n, like: np.arange(n, dtype=like.dtype),
    )


def _torch_ops() -> SimpleNamespace:
    import torch

    return SimpleNamespace(
        columns=lambda x: tuple(x[..., k] for k in range(x.shape[-1])),
        sqrt=torch.sqrt, cos=torch.cos, sin=torch.sin, exp=torch.exp, atan2=torch.atan2,
        remainder=torch.remainder,
        norm2=lambda x, y: torch.linalg.vector_norm(torch.stack([x, y], dim=-1), dim=-1),
        at_most=lambda x, bound: x.clamp(max=bound),
        stack=lambda parts: torch.stack(torch.broadcast_tensors(*parts), dim=-1),
        concat=lambda parts: torch.cat(parts, dim=-1),
        arange=lambda n, like: torch.arange(n, dtype=like.dtype, device=like.device),
    )


def _float_ops() -> SimpleNamespace:
    return SimpleNamespace(
        columns=tuple, sqrt=math.sqrt, cos=math.cos, sin=math.sin, exp=math.exp, atan2=math.atan2,
        norm2=math.hypot, at_most=min, stack=tuple,  # hypot: one C call (float64, rounded to float32 after)
    )


_NUMPY = _numpy_ops()
_FLOATS = _float_ops()
_TORCH = None


def ops_of(x):
    """``columns`` splits the last axis; ``stack`` joins along a new last axis, broadcasting its
    parts against each other. The primitives for ``x``'s backend: NumPy for an ndarray (or scalar), torch for a tensor."""
    global _TORCH
    if isinstance(x, (list, tuple)):
        return _FLOATS
    if isinstance(x, (np.ndarray, np.generic)):
        return _NUMPY
    if _TORCH is None:
        _TORCH = _torch_ops()
    return _TORCH
