"""Numpy/torch dispatch: geometry is written once in torch and called with either array type.

A function may also register a numpy implementation of the same contract. It runs when no array
input is a torch tensor: for the small arrays of one camera frame (a few 3x3 rotations) torch's
per-operation overhead costs far more than the arithmetic. The torch body stays the reference;
`torch_reference` runs it for numpy inputs too (tests and benchmarks compare the two paths).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import functools
import inspect
from collections.abc import Callable, Iterator, Sequence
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


def broadcast_batch(**inputs: tuple[Array, int]) -> tuple[int, ...]:
    """Broadcast batch shape of ``name=(array, n_trailing_dims)``; ValueError if incompatible.

    A ``torch.Size`` when any input is a tensor, else a tuple.
    """
    batches = {name: tuple(x.shape[: x.ndim - n]) for name, (x, n) in inputs.items()}
    try:
        # numpy's rule for both: torch.broadcast_shapes imports sympy on its first call
        # (torch.fx's symbolic shapes), ~16,000 functions more for the garbage collector to visit
        batch = np.broadcast_shapes(*batches.values())
    except ValueError:
        shapes = ", ".join(f"{name} {shape}" for name, shape in batches.items())
        raise ValueError(f"batch dimensions do not broadcast: {shapes}") from None
    if any(isinstance(x, torch.Tensor) for x, _ in inputs.values()):
        return torch.Size(batch)
    return batch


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


_TORCH_REFERENCE = contextvars.ContextVar("torch_reference", default=False)


@contextlib.contextmanager
def torch_reference() -> Iterator[None]:
    """Within the block (in this thread), numpy inputs run the torch body, not the numpy one."""
    token = _TORCH_REFERENCE.set(True)
    try:
        yield
    finally:
        _TORCH_REFERENCE.reset(token)


def numpy_or_torch(
    *array_args: str, keep_dtype: Sequence[str] = (), numpy_impl: Callable[..., Any] | None = None
) -> Callable[[F], F]:
    """Decorate a torch implementation so that it also takes and returns numpy arrays.

    The named parameters are the array inputs. If any of them is a torch tensor the call runs in
    torch (differentiable; numpy inputs are moved to that tensor's device) and returns tensors;
    otherwise array-likes are converted with ``np.asarray``, the call runs without autograd and
    tensors in the result (also inside tuples and lists) come back as numpy arrays. Integer
    inputs are promoted to float, and all array inputs to one common dtype, except those named
    in ``keep_dtype`` (e.g. weights): they keep their own floating dtype (integers become float64
    in numpy, the default float dtype in torch) and do not take part in choosing the common one.

    ``numpy_impl``, with the same parameters, replaces the torch body for numpy inputs whose
    converted dtypes are all float32 or float64 (others, e.g. float16, still run in torch). It
    gets native-byte-order numpy arrays converted by the rules above and must return what the
    torch body returns for them (dtypes, shapes, errors), as fresh arrays, never views of its
    inputs; numpy scalars in its result come back as 0-d arrays.
    """
    keep_dtype = tuple(keep_dtype)

    def decorate(fn: F) -> F:
        signature = inspect.signature(fn)
        _check_parameters(fn, signature, array_args, keep_dtype, numpy_impl)
        layout = _Layout.of(signature, array_args)

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if numpy_impl is not None and not _TORCH_REFERENCE.get():
                given = layout.gather(args, kwargs)
                arrays = None if given is None else _numpy_inputs(given, keep_dtype)
                if arrays is not None:
                    args, kwargs = layout.substitute(args, kwargs, arrays)
                    return _numpy_result(numpy_impl(*args, **kwargs))
            bound = signature.bind(*args, **kwargs)
            present = [n for n in array_args if bound.arguments.get(n) is not None]
            return _run_torch(fn, bound, present, keep_dtype)

        wrapper.numpy_impl = numpy_impl  # type: ignore[attr-defined]
        return wrapper  # type: ignore[return-value]

    return decorate


def _check_parameters(
    fn: Callable[..., Any],
    signature: inspect.Signature,
    array_args: Sequence[str],
    keep_dtype: Sequence[str],
    numpy_impl: Callable[..., Any] | None,
) -> None:
    unknown = (set(array_args) | set(keep_dtype)) - set(signature.parameters)
    if unknown:
        raise TypeError(f"{fn.__name__} has no parameters {sorted(unknown)}")
    stray = set(keep_dtype) - set(array_args)
    if stray:
        raise TypeError(f"keep_dtype names non-array parameters {sorted(stray)}")
    if numpy_impl is not None:
        if any(p.kind is not p.POSITIONAL_OR_KEYWORD for p in signature.parameters.values()):
            raise TypeError(f"numpy_impl needs plain parameters, {fn.__name__} has {signature}")
        spec = [(p.name, p.kind, p.default) for p in signature.parameters.values()]
        impl = inspect.signature(numpy_impl).parameters.values()
        if [(p.name, p.kind, p.default) for p in impl] != spec:
            raise TypeError(
                f"numpy_impl {numpy_impl.__name__} must have the parameters of {fn.__name__}"
            )


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where a function's array arguments are, to find them without `inspect.Signature.bind`
    (~3 µs a call here, a fifth of what the numpy implementation of a 3x3 function costs)."""

    names: frozenset[str]
    count: int
    required: tuple[tuple[int, str], ...]  # (position, name) of parameters without a default
    arrays: dict[str, int]  # array parameter -> position

    @classmethod
    def of(cls, signature: inspect.Signature, array_args: Sequence[str]) -> _Layout:
        params = list(signature.parameters.values())
        required = tuple((i, p.name) for i, p in enumerate(params) if p.default is p.empty)
        arrays = {p.name: i for i, p in enumerate(params) if p.name in array_args}
        return cls(frozenset(p.name for p in params), len(params), required, arrays)

    def gather(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> dict[str, Any] | None:
        """The non-None array arguments by name; None for a call that `bind` must reject."""
        if len(args) > self.count or not kwargs.keys() <= self.names:
            return None
        if any(i >= len(args) and name not in kwargs for i, name in self.required):
            return None
        given = {}
        for name, i in self.arrays.items():
            if i < len(args):
                if name in kwargs:
                    return None
                value = args[i]
            else:
                value = kwargs.get(name)
            if value is not None:
                given[name] = value
        return given

    def substitute(
        self, args: tuple[Any, ...], kwargs: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> tuple[list[Any], dict[str, Any]]:
        args = list(args)
        for name, value in arrays.items():
            i = self.arrays[name]
            if i < len(args):
                args[i] = value
            else:
                kwargs[name] = value
        return args, kwargs


def _run_torch(
    fn: Callable[..., Any],
    bound: inspect.BoundArguments,
    present: list[str],
    keep_dtype: Sequence[str],
) -> Any:
    given = bound.arguments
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


_FLOAT32, _FLOAT64 = np.dtype(np.float32), np.dtype(np.float64)
_NUMPY_FLOATS = (_FLOAT32, _FLOAT64)


def _numpy_float_dtype(dtypes: list[np.dtype]) -> np.dtype:
    # the rules of _common_float_dtype in numpy mode (np.result_type agrees with
    # torch.promote_types on float16/32/64)
    floats = [d for d in dtypes if d.kind == "f"]
    if not floats:
        return np.dtype(np.float64)
    return np.result_type(*floats).newbyteorder("=")


def _numpy_inputs(given: dict[str, Any], keep_dtype: Sequence[str]) -> dict[str, np.ndarray] | None:
    """The array inputs converted as the torch path converts them, or None where only torch can
    run the call: a tensor among them, or a dtype other than bool, integer, float32, float64."""
    arrays = {}
    for name, value in given.items():
        if isinstance(value, torch.Tensor):
            return None
        arrays[name] = np.asarray(value)
    # the common case, all float64 (or all float32), by identity: builtin dtypes are singletons
    first = next(iter(arrays.values())).dtype if arrays else None
    if (first is _FLOAT64 or first is _FLOAT32) and all(a.dtype is first for a in arrays.values()):
        return arrays
    if any(a.dtype.kind not in "biuf" for a in arrays.values()):
        return None
    shared = [a.dtype for n, a in arrays.items() if n not in keep_dtype]
    common = _numpy_float_dtype(shared) if shared else None
    for name, a in arrays.items():
        own = name in keep_dtype or common is None
        dtype = _numpy_float_dtype([a.dtype]) if own else common
        if dtype not in _NUMPY_FLOATS:
            return None
        arrays[name] = a.astype(dtype, copy=False)
    return arrays


def _numpy_result(result: Any) -> Any:
    if isinstance(result, np.generic):
        return np.asarray(result)
    if isinstance(result, tuple) and hasattr(result, "_fields"):
        return type(result)(*(_numpy_result(r) for r in result))
    if isinstance(result, (tuple, list)):
        return type(result)(_numpy_result(r) for r in result)
    return result


def _to_numpy(result: Any) -> Any:
    if isinstance(result, torch.Tensor):
        return result.numpy()
    if isinstance(result, tuple) and hasattr(result, "_fields"):
        return type(result)(*(_to_numpy(r) for r in result))
    if isinstance(result, (tuple, list)):
        return type(result)(_to_numpy(r) for r in result)
    return result
