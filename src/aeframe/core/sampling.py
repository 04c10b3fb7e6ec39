"""How a record's Fourier transforms relate to a model's frequency response: the sampling
metadata (``sample_time``, ``input_hold``) that frequency data transformed from a record carry,
written to and read from files, and turned into the keyword arguments of
:meth:`aeframe.core.model.Model.frequency_response` / ``sensitivities``."""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

#: the metadata a record's transforms carry that the model's response depends on (the exact
#: sampled-data response, see ``Model._sampled_response``)
SAMPLING_KEYS = ("sample_time", "input_hold")


def sampling_comments(metadata: dict[str, Any]) -> list[str]:
    """``# key = value`` lines of :data:`SAMPLING_KEYS` present in ``metadata`` (for a file)."""
    return [f"# {k} = {metadata[k]}" for k in SAMPLING_KEYS if metadata.get(k) is not None]


def parse_sampling_comments(lines: Sequence[str]) -> dict[str, Any]:
    """The :data:`SAMPLING_KEYS` read back from :func:`sampling_comments` lines (others ignored)."""
    out: dict[str, Any] = {}
    for line in lines:
        key, sep, value = line.lstrip("# ").partition("=")
        key, value = key.strip(), value.strip()
        if sep and key in SAMPLING_KEYS and value:
            try:
                out[key] = float(value) if key == "sample_time" else value
            except ValueError:
                continue        # a comment that only looks like one: not ours to refuse
    return out


def sampled_response_options(model: Any, data: Any) -> dict[str, Any]:
    """Keyword arguments of :meth:`Model.frequency_response` / :meth:`Model.sensitivities` for
    frequency data transformed from a record with held inputs (``metadata["input_hold"]`` in
    ``("zoh", "zoh-mid")``, ``metadata["sample_time"]``): ``{"sample_time": dt, "input_hold":
    hold}`` (the exact sampled-data response those transforms see, ``Model._sampled_response``);
    else ``{}``, and ``{}`` for a model whose ``sensitivities`` override takes no
    ``sample_time`` keyword (it keeps working as before; one without ``input_hold`` gets
    ``sample_time`` alone for a ``"zoh-mid"`` record)."""
    meta = getattr(data, "metadata", None) or {}
    dt, hold = meta.get("sample_time"), meta.get("input_hold")
    if dt is None or hold not in ("zoh", "zoh-mid"):
        return {}
    try:
        params = inspect.signature(model.sensitivities).parameters
    except (TypeError, ValueError):
        return {}
    if "input_hold" in params or any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return {"sample_time": float(dt), "input_hold": str(hold)}
    return {"sample_time": float(dt)} if "sample_time" in params and hold == "zoh-mid" else {}
