"""Accepting wp.arrays and torch tensors at the API boundary, with one-line errors that name the argument."""

from __future__ import annotations

import warp as wp

_TORCH_DTYPE_NAMES = {wp.float32: "float32", wp.int32: "int32"}


def _scalar_and_width(dtype):
    """(scalar type, trailing width) of a Warp dtype: vec3 -> (float32, 3), transform -> (float32, 7)."""
    scalar = getattr(dtype, "_wp_scalar_type_", None)
    if scalar is None:
        return dtype, None
    return scalar, dtype._length_


def as_warp(x, dtype, shape: tuple[int, ...], what: str, device) -> wp.array:
    """``x`` as a wp.array of ``dtype`` and ``shape`` on ``device``, sharing memory (no copy).

    Accepts a wp.array of that dtype, or a torch tensor whose trailing dimension holds the vector (e.g.
    (E, B, 7) float32 for (E, B) transforms). The tensor may be a strided view (e.g. one body's poses
    out of Newton's body_q) as long as each vector is contiguous. Anything else raises ValueError naming ``what``.
    """
    shape = tuple(shape)
    device = wp.get_device(device)
    if isinstance(x, wp.array):
        if x.dtype != dtype or tuple(x.shape) != shape:
            raise ValueError(
                f"{what}: need a wp.array of {dtype.__name__} with shape {shape}, "
                f"got {x.dtype.__name__} with shape {tuple(x.shape)}"
            )
        if x.device != device:
            raise ValueError(f"{what}: the array is on {x.device}, this object is on {device}; move it with wp.clone")
        return x
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency, but the kernels do not need it
        torch = None
    if torch is not None and isinstance(x, torch.Tensor):
        scalar, width = _scalar_and_width(dtype)
        want_shape = shape if width is None else (*shape, width)
        want_dtype = getattr(torch, _TORCH_DTYPE_NAMES[scalar])
        if x.dtype != want_dtype or tuple(x.shape) != want_shape:
            raise ValueError(
                f"{what}: need a {want_dtype} tensor with shape {want_shape}, got {x.dtype} with shape {tuple(x.shape)}"
            )
        if width is not None and x.stride(-1) != 1:
            raise ValueError(f"{what}: each vector must be contiguous (stride 1 on the last axis); pass .contiguous()")
        out = wp.from_torch(x, dtype=dtype)
        if out.device != device:
            raise ValueError(f"{what}: the tensor is on {x.device}, this object is on {device}")
        return out
    raise ValueError(f"{what}: need a wp.array or torch.Tensor, got {type(x).__name__}")
