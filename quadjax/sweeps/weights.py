"""The tunable weights and their files: ``TUNABLE`` and ``load_weights`` (a ``tuned.json`` read and
checked), shared by ``quadjax tune`` (which writes the file) and the sweeps and ``quadjax reproduce
--weights`` (which read it)."""

from __future__ import annotations

import json
import pathlib

import numpy as np

__all__ = ["TUNABLE", "load_weights", "check_weights"]

#: name -> (path in the Scenario, what it is); every one is also a scenario() override
TUNABLE = {
    "q_far": (("nmpc", "q_far"), "Table 5.2 Q_far diagonal (13,)"),
    "q_close": (("nmpc", "q_close"), "Table 5.2 Q_close diagonal (13,)"),
    "r": (("nmpc", "r"), "input weight diagonal (4,)"),
    "l1_cutoff": (("l1", "cutoff"), "L1 low-pass cutoff (rad/s)"),
    "l1_a": (("l1", "a"), "L1 As = -a I (1/s)"),
}


def load_weights(path) -> dict:
    """Read a ``tuned.json`` (or a directory holding one) as ``scenario()`` overrides, checked:
    known names, finite numbers, the right lengths (13 for q_far / q_close, 1 or 4 for r)."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "tuned.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"weights: no such file {str(path)!r}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"weights: {str(path)!r} is not JSON: {e}") from None
    weights = data.get("weights", data) if isinstance(data, dict) else None
    if not isinstance(weights, dict) or not weights:
        raise ValueError(f"weights: {str(path)!r} holds no weights table")
    return check_weights(weights, f"weights: {str(path)!r}")


def check_weights(weights, where: str = "weights") -> dict:
    """A weights table (name -> value) checked as :func:`load_weights` checks a file's: known
    names, finite numbers >= 0, the right lengths; values as plain floats and lists."""
    sizes = dict(q_far=(13,), q_close=(13,), r=((), (4,)), l1_cutoff=((),), l1_a=((),))
    out = {}
    for k, v in weights.items():
        if k not in TUNABLE:
            raise ValueError(f"{where}: {k!r} is not a tunable; known: {list(TUNABLE)}")
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {k} = {v!r} is not a number or a list of numbers") from None
        allowed = sizes[k] if isinstance(sizes[k][0], tuple) else (sizes[k],)
        if a.shape not in allowed:
            raise ValueError(f"{where}: {k} has shape {a.shape}, expected one of {allowed}")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{where}: {k} = {a.tolist()} must be finite and >= 0")
        out[k] = a.tolist() if a.ndim else float(a)
    return out
