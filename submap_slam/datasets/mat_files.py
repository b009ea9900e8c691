"""Checked access to the variables of a MATLAB file (``scipy.io.loadmat``): each error names the file and the variable."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .parsing import DataFileError

__all__ = ["mat_variable", "mat_numeric", "mat_vector", "require_increasing"]


def mat_variable(path: Path, mat: dict[str, Any], name: str) -> np.ndarray:
    """Variable ``name`` of a loaded MATLAB file ``mat`` (read from ``path``); the error lists the variables present."""
    if name not in mat:
        present = ", ".join(sorted(k for k in mat if not k.startswith("__"))) or "none"
        raise DataFileError(path, None, f"variable {name!r} is missing (variables present: {present})")
    return mat[name]


def mat_numeric(path: Path, name: str, value: np.ndarray, shape: tuple[int | None, int | None]) -> np.ndarray:
    """``value`` as a finite float matrix of ``shape`` (``None``: any length)."""
    value = np.asarray(value)
    if value.dtype.kind not in "iuf" or value.ndim != 2 or any(
        want is not None and got != want for got, want in zip(value.shape, shape)
    ):
        want = "×".join("N" if s is None else str(s) for s in shape)
        raise DataFileError(
            path, None, f"variable {name!r} is {value.dtype} of shape {value.shape}; expected a numeric {want} matrix"
        )
    value = value.astype(float)
    bad = ~np.isfinite(value)
    if bad.any():
        raise DataFileError(path, None, f"variable {name!r} has a non-finite value at index {np.argwhere(bad)[0].tolist()}")
    return value


def mat_vector(path: Path, mat: dict[str, Any], name: str, length: int | None = None) -> np.ndarray:
    """A 1×N or N×1 numeric variable as ``(N,)`` floats (N = ``length`` when given)."""
    value = np.asarray(mat_variable(path, mat, name))
    shape = (1, length) if value.ndim == 2 and value.shape[0] == 1 else (length, 1)
    return mat_numeric(path, name, value, shape).ravel()


def require_increasing(path: Path, name: str, t: np.ndarray, unit: str) -> None:
    """Raise a :class:`DataFileError` naming the first sample of ``t`` (``(N,)``, in ``unit``) not after its predecessor."""
    step = np.diff(t)
    if np.any(step <= 0):
        i = int(np.flatnonzero(step <= 0)[0]) + 1
        raise DataFileError(
            path,
            None,
            f"variable {name!r}: sample {i} ({float(t[i])!r} {unit}) is not after sample {i - 1} "
            f"({float(t[i - 1])!r} {unit}); "
            "expected strictly increasing times",
        )
