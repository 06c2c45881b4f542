"""Numpy/torch dispatch: geometry is written once in torch and called with either array type."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
import torch

Array = np.ndarray | torch.Tensor
F = TypeVar("F", bound=Callable[..., Any])


def check_shape(x: torch.Tensor, name: str, tail: Sequence[int]) -> None:
    """Raise ValueError unless ``x`` has shape ``(..., *tail)``."""
    tail = tuple(tail)
    if x.ndim < len(tail) or tuple(x.shape[x.ndim - len(tail) :]) != tail:
        dims = ", ".join(str(d) for d in tail)
        raise ValueError(f"{name} must have shape (..., {dims}), got {tuple(x.shape)}")


def broadcast_batch(**inputs: tuple[torch.Tensor, int]) -> torch.Size:
    """Broadcast batch shape of ``name=(tensor, n_trailing_dims)``; ValueError if incompatible."""
    batches = {name: tuple(x.shape[: x.ndim - n]) for name, (x, n) in inputs.items()}
    try:
        return torch.broadcast_shapes(*batches.values())
    except RuntimeError:
        shapes = ", ".join(f"{name} {shape}" for name, shape in batches.items())
        raise ValueError(f"batch dimensions do not broadcast: {shapes}") from None


def _common_float_dtype(values: list[torch.Tensor], numpy_mode: bool) -> torch.dtype:
    floats = [v.dtype for v in values if v.is_floating_point()]
    if floats:
        # Integer inputs (e.g. a literal translation) follow the floating ones, as in torch.
        return functools.reduce(torch.promote_types, floats)
    # numpy promotes integers to float64, torch to its default float dtype
    return torch.float64 if numpy_mode else torch.get_default_dtype()


def _torch_compatible(x: np.ndarray) -> np.ndarray:
    # torch.from_numpy needs native byte order and warns on read-only memory (e.g. message buffers)
    x = np.ascontiguousarray(x, dtype=x.dtype.newbyteorder("="))
    return x if x.flags.writeable else x.copy()


def numpy_or_torch(*array_args: str, keep_dtype: Sequence[str] = ()) -> Callable[[F], F]:
    """Decorate a torch implementation so that it also takes and returns numpy arrays.

    The named parameters are the array inputs. If any of them is a torch tensor the call runs in
    torch (differentiable; numpy inputs are moved to that tensor's device) and returns tensors;
    otherwise array-likes are converted with ``np.asarray``, the call runs without autograd and
    tensors in the result (also inside tuples and lists) come back as numpy arrays. Integer
    inputs are promoted to float, and all array inputs to one common dtype, except those named
    in ``keep_dtype`` (e.g. weights): they keep their own floating dtype (integers become float64
    in numpy, the default float dtype in torch) and do not take part in choosing the common one.
    """
    keep_dtype = tuple(keep_dtype)

    def decorate(fn: F) -> F:
        signature = inspect.signature(fn)
        unknown = (set(array_args) | set(keep_dtype)) - set(signature.parameters)
        if unknown:
            raise TypeError(f"{fn.__name__} has no parameters {sorted(unknown)}")
        stray = set(keep_dtype) - set(array_args)
        if stray:
            raise TypeError(f"keep_dtype names non-array parameters {sorted(stray)}")

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            given = bound.arguments
            present = [n for n in array_args if given.get(n) is not None]
            tensors = [given[n] for n in present if isinstance(given[n], torch.Tensor)]
            numpy_mode = not tensors
            device = None if numpy_mode else tensors[0].device
            converted = {}
            for name in present:
                value = given[name]
                if not isinstance(value, torch.Tensor):
                    value = torch.from_numpy(_torch_compatible(np.asarray(value)))
                converted[name] = value.to(device=device) if device is not None else value
            shared = [v for n, v in converted.items() if n not in keep_dtype]
            common = _common_float_dtype(shared, numpy_mode) if shared else None
            for name, value in converted.items():
                own = name in keep_dtype or common is None
                dtype = _common_float_dtype([value], numpy_mode) if own else common
                given[name] = value.to(dtype=dtype)
            if not numpy_mode:
                return fn(*bound.args, **bound.kwargs)
            with torch.no_grad():
                return _to_numpy(fn(*bound.args, **bound.kwargs))

        return wrapper  # type: ignore[return-value]

    return decorate


def _to_numpy(result: Any) -> Any:
    if isinstance(result, torch.Tensor):
        return result.numpy()
    if isinstance(result, tuple) and hasattr(result, "_fields"):
        return type(result)(*(_to_numpy(r) for r in result))
    if isinstance(result, (tuple, list)):
        return type(result)(_to_numpy(r) for r in result)
    return result


def as_numpy(x: Any, name: str) -> np.ndarray:
    """Convert an array-like or (possibly differentiable, GPU) tensor to a float numpy array."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains non-finite values")
    return x
