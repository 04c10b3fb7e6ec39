"""How a record's Fourier transforms relate to a model's frequency response: the sampling
metadata (``sample_time``, ``input_hold``) that frequency data transformed from a record carry,
written to and read from files, and turned into the keyword arguments of
:meth:`aeframe.core.model.Model.frequency_response` / ``sensitivities``."""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..lti.held import check_below_nyquist, held_response
from .errors import InputError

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


def measured_columns(metadata: dict[str, Any]) -> list[str] | None:
    """The inputs of frequency data that are measured, continuous signals (transformed by the
    cubic rule): ``metadata["measured_inputs"]`` (:func:`aeframe.signals.fourier.time_to_frequency`
    records it); for data from before that key, the ``ratio_inputs`` of a single commanded input
    (no ``reference_input``: those are exactly the measured ones); else ``None`` (unknown)."""
    if metadata.get("measured_inputs") is not None:
        return [str(u) for u in metadata["measured_inputs"]]
    if metadata.get("ratio_inputs") is not None and metadata.get("reference_input") is None:
        return [str(u) for u in metadata["ratio_inputs"]]
    return None


def sampled_response_options(model: Any, data: Any) -> dict[str, Any]:
    """Keyword arguments of :meth:`Model.frequency_response` / :meth:`Model.sensitivities` for
    frequency data transformed from a record with held inputs (``metadata["input_hold"]`` in
    ``("zoh", "zoh-mid")``, ``metadata["sample_time"]``): ``{"sample_time": dt, "input_hold":
    hold, "measured_inputs": [...]}`` (the exact sampled-data response those transforms see in
    the held inputs' columns, the continuous response in the measured inputs' columns --
    :func:`measured_columns`, :func:`sampled_response`); else ``{}``, and ``{}`` for a model
    whose ``sensitivities`` override takes no ``sample_time`` keyword (it keeps working as
    before; one without ``input_hold`` gets ``sample_time`` alone for a ``"zoh-mid"`` record,
    one without ``measured_inputs`` no ``measured_inputs``)."""
    meta = getattr(data, "metadata", None) or {}
    dt, hold = meta.get("sample_time"), meta.get("input_hold")
    if dt is None or hold not in ("zoh", "zoh-mid"):
        return {}
    try:
        params = inspect.signature(model.sensitivities).parameters
    except (TypeError, ValueError):
        return {}
    anything = any(p.kind is p.VAR_KEYWORD for p in params.values())
    if "input_hold" in params or anything:
        out: dict[str, Any] = {"sample_time": float(dt), "input_hold": str(hold)}
        measured = measured_columns(meta)
        if measured is not None and ("measured_inputs" in params or anything):
            out["measured_inputs"] = measured
        return out
    return {"sample_time": float(dt)} if "sample_time" in params and hold == "zoh-mid" else {}


def sampled_response(model: Any, w: np.ndarray, theta: Any, sample_time: float, input_hold: str,
                      measured_inputs, jacobian: bool
                      ) -> tuple[np.ndarray, np.ndarray | None]:
    r"""The response as the rectangle-rule transform of a record sampled every
    ``sample_time`` s, divided by its held input's exact transform, sees it: exactly
    :math:`H_d(e^{j\omega\Delta t})/\eta(\omega)`, the sampled-data transfer function of
    the held, delayed inputs over the hold's factor (:mod:`aeframe.lti.held`; the
    continuous response is its limit for :math:`\omega\Delta t \to 0`), in the columns of
    the held (commanded) inputs; the continuous response in those of ``measured_inputs``
    (measured, continuous signals whose cubic-rule transform approximates the continuous
    Fourier integral; ``None``: the model's own ``measured_inputs``). ``H`` (and ``dH``)
    batched, delays included (``Model.frequency_response`` / ``sensitivities`` with
    ``sample_time``; ``w`` and ``theta`` checked there). Frequencies above Nyquist
    ``pi/sample_time``: a named ``InputError``."""
    check_below_nyquist(w, sample_time)
    lin = model._linearization()
    th = np.atleast_2d(model.theta0 if theta is None else theta)
    full, _ = model._full_vectors(th)
    # every input of the state space (a frequency view may show fewer) and its delay
    names, free = model.parameters.names, model.free_names
    inputs = list(lin.ss0.input_names) or [f"u{j}" for j in range(lin.ss0.B.shape[-1])]
    cont = _continuous_columns(model, inputs, measured_inputs)
    held = [j for j in range(len(inputs)) if j not in cont]
    if cont:
        # the measured columns: the continuous response (all columns, one engine call)
        H, dH, _ = model._continuous_response(w, theta, jacobian)
        if not held:
            return H, dH
    if not jacobian:
        A, B, C, D = model.statespace_batch(th)
        derivs: dict[str, Any] = {}
    elif lin.affine:
        A, B, C, D = model.statespace_batch(th)
        derivs = {"dA": lin.dA, "dB": lin.dB, "dC": lin.dC, "dD": lin.dD}
    else:
        A, B, C, D, dA, dB, dC, dD = model._batch_value_and_jacobian(full)
        derivs = {"dA": dA, "dB": dB, "dC": dC, "dD": dD}
    tau = np.zeros((th.shape[0], len(inputs)))
    free_delays = []
    for j, u in enumerate(inputs):
        p = f"delay_{u}"
        if p in model.parameters:
            tau[:, j] = full[:, names.index(p)]
            if p in free and j in held:
                free_delays.append((held.index(j), free.index(p)))
    if cont:        # the held columns only
        B, D, tau = B[..., held], D[..., held], tau[:, held]
        for key in ("dB", "dD"):
            if key in derivs:
                derivs[key] = np.asarray(derivs[key])[..., held]
    r = held_response(A, B, C, D, sample_time, w, tau, input_hold, **derivs,
                      delay_sensitivity=jacobian and bool(free_delays))
    Hh, dHh = r.H, r.dH
    if dHh is not None and r.dH_ddelay is not None:
        for j, q in free_delays:
            dHh[..., j, q] += r.dH_ddelay[..., j]
    if not cont:
        return Hh, dHh
    H = H.copy()
    H[..., held] = Hh
    if dH is not None and dHh is not None:
        dH = dH.copy()
        dH[..., held, :] = dHh
    return H, dH

def _continuous_columns(model: Any, inputs: list[str], measured_inputs) -> list[int]:
    """Indices into ``inputs`` of the measured ones (:func:`sampled_response`)."""
    given = measured_inputs is not None
    names = list(getattr(model, "measured_inputs", None) or []) if not given else (
        [measured_inputs] if isinstance(measured_inputs, str) else list(measured_inputs))
    unknown = [u for u in names if u not in inputs]
    if unknown and given:
        raise InputError(f"measured_inputs names {unknown}, not inputs of the model (its "
                         f"inputs are {inputs})", field="measured_inputs",
                         fix="name model inputs that are measured, continuous signals "
                             "(V, theta), or pass [] for every input held")
    return [j for j, u in enumerate(inputs) if u in names]

