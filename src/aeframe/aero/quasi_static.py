r"""Quasi-static (residualized) elastic modes in a nonlinear model, point by point.

The linear models residualize on the coefficient matrix once
(:meth:`~aeframe.aero.equations.ModalSystem.residualize`, Eqs. 3-4). A nonlinear model whose
generalized forces scale with the dynamic pressure (``nonlinear-flexible``) solves Eq. (3) at
every sample instead: with :math:`s = \bar q/\bar q_0` and the stiffness
:math:`K_i = \omega_i^2/k_{\eta_i}` the residualized modes :math:`R` obey
:math:`\omega_i^2\eta_i = k_{\eta_i} s\,\Gamma_{\eta_i} v` with :math:`\ddot\eta_R, \dot\eta_R`
dropped, i.e.

.. math::

    (K_R - s\,\Gamma_{R,\eta_R})\,\eta_R = s\,\Gamma_{R,\bar R}\,v_{\bar R}

including the elastic-elastic coupling among the residualized modes, as the linear model does.
At the trim (:math:`s = 1`) this is the linear model's :math:`\eta_R = E v_{\bar R}` exactly, so
the nonlinear model linearizes to the linear ``residualized`` one. The sensors see what the
linear model's sensor rows give a quasi-static mode: a vane its slope
:math:`-\phi'_R\eta_R`, an accelerometer and a gyro nothing (no rate, no acceleration).

Everything here works on batches (leading axis ``B``: samples times parameter sets) and
carries complex values (complex-step differentiation).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import ParameterError


def quasi_static_deflection(stiffness: np.ndarray, gamma_rr: np.ndarray, force: np.ndarray,
                            pressure_ratio: Any = 1.0) -> np.ndarray:
    r"""The residualized modes' generalized coordinates :math:`\eta_R` of Eq. (3).

    Solves :math:`(K_R - s\,\Gamma_{R,\eta_R})\,\eta_R = s\,f` row by row (one batched solve).

    Parameters
    ----------
    stiffness
        :math:`K_R = \omega_R^2/k_{\eta_R}` of the residualized modes, ``(r,)`` (shared by
        every row) or ``(B, r)``.
    gamma_rr
        Their coefficients on their own coordinates :math:`\Gamma_{R,\eta_R}`, ``(r, r)`` or
        ``(B, r, r)`` (rows: the residualized modes' equations).
    force
        :math:`f = \Gamma_{R,\bar R} v_{\bar R}`, the generalized force of everything else
        (rigid-body state, controls, the dynamic modes' coordinates and rates), ``(B, r)``.
    pressure_ratio
        :math:`s = \bar q/\bar q_0`, scalar or ``(B,)``: the generalized forces scale with
        the dynamic pressure, the structural stiffness does not.

    Returns
    -------
    numpy.ndarray
        :math:`\eta_R`, ``(B, r)``.
    """
    force = np.asarray(force)
    s = np.asarray(pressure_ratio)
    s = np.broadcast_to(s, force.shape[:1]) if s.ndim == 0 else s
    r = force.shape[-1]
    if r == 1:      # one mode: the note's F = (K - C^eta_eta)^-1 (at s = 1), a division
        return s[:, None] * force / (stiffness[..., :1] - s[:, None] * gamma_rr[..., 0, :1])
    a = stiffness[..., :, None] * np.eye(r) - s[:, None, None] * gamma_rr
    # (b as a stack of column vectors: numpy 2 reads a 2-d b as matrices)
    return np.linalg.solve(a, (s[:, None] * force)[..., None])[..., 0]


def mode_partition(dynamic: Iterable[int] | int | None, residualized: Iterable[int] | int | None,
                   n: int, *, dynamic_field: str = "modes",
                   residualized_field: str = "residualized") -> tuple[list[int], list[int]]:
    """0-based, sorted dynamic and residualized modes from 1-based numbers.

    ``dynamic=None`` means every mode that is not residualized; modes in neither list are
    dropped. Named errors (:class:`~aeframe.core.errors.ParameterError`) for a number that is
    not one of the aircraft's modes ``1..n``, one listed twice, or one both dynamic and
    residualized.
    """
    res = _numbers(residualized, n, residualized_field)
    if dynamic is None:
        return [k for k in range(n) if k not in res], res
    dyn = _numbers(dynamic, n, dynamic_field)
    both = sorted(set(dyn) & set(res))
    if both:
        raise ParameterError(f"mode(s) {[k + 1 for k in both]} both dynamic ({dynamic_field}=) "
                             f"and residualized", field=residualized_field,
                             fix=f"put each mode in one list: {dynamic_field}= keeps a mode's "
                                 f"dynamics, {residualized_field}= makes it quasi-static")
    return dyn, res


def _numbers(spec: Any, n: int, field: str) -> list[int]:
    if spec is None:
        return []
    items = [spec] if isinstance(spec, int | str) else list(spec)
    out: list[int] = []
    for k in items:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= n:
            raise ParameterError(f"mode {k!r} is not one of the aircraft's modes 1..{n}",
                                 field=field, fix=f"give 1-based mode numbers between 1 and {n}")
        if k - 1 in out:
            raise ParameterError(f"mode {k} listed twice", field=field, fix="list each mode once")
        out.append(int(k) - 1)
    return sorted(out)


def relevant_quantity(name: str, retained: Iterable[int], residualized: Iterable[int]) -> bool:
    """Whether the aircraft quantity ``name`` (``omega_1``, ``Ceta_2_etadot_3``, ...) acts in a
    model retaining the 0-based modes ``retained`` of which ``residualized`` are quasi-static:
    dropped modes' quantities do not, nor a residualized mode's damping or any coefficient of
    its rate (the partition rule of :class:`~aeframe.aero.modal.ModalModel`)."""
    parts = name.split("_")
    modes = [int(x) - 1 for x in parts if x.isdigit()]
    if not set(modes) <= set(retained):
        return False
    res = set(residualized)
    if parts[0] == "zeta" and modes and modes[0] in res:
        return False
    return not ("etadot" in parts and modes and modes[-1] in res)


@dataclass(frozen=True)
class SensorRow:
    """One sensor of an aircraft file restricted to a model's modes: station ``x`` (m), mode
    shape ``phi`` and slope ``slope`` at the dynamic modes, ``slope_static`` at the
    residualized ones (a vane's quasi-static term)."""

    kind: str
    x: float
    phi: np.ndarray
    slope: np.ndarray
    slope_static: np.ndarray


def sensor_rows(sensors: Sequence[Any], dynamic: Sequence[int],
                residualized: Sequence[int] = ()) -> list[SensorRow]:
    """:class:`SensorRow` of each :class:`~aeframe.aero.aircraft.Sensor` for the 0-based
    ``dynamic`` and ``residualized`` modes of the aircraft."""
    d, r = list(dynamic), list(residualized)
    return [SensorRow(s.kind, float(s.x), np.asarray(s.phi, float)[d],
                      np.asarray(s.slope, float)[d], np.asarray(s.slope, float)[r])
            for s in sensors]


def sensor_outputs(rows: Sequence[SensorRow], alpha: Any, q: Any, V: Any, a_z: Any, q_dot: Any,
                   eta: np.ndarray, etadot: np.ndarray, eta_ddot: np.ndarray, gravity: float,
                   eta_static: np.ndarray | None = None) -> list[Any]:
    r"""Each sensor's output at a batch of points (SPEC.md's sensor equations, mean axes).

    Accelerometer :math:`a_z - x\dot q/g + \phi\ddot\eta/g` (g), vane
    :math:`\alpha - xq/V - \phi'\eta + \phi\dot\eta/V - \phi'_R\eta_R` (rad), gyro
    :math:`q - \phi'\dot\eta` (rad/s); ``eta``, ``etadot``, ``eta_ddot`` ``(B, n)`` of the
    dynamic modes, ``eta_static`` ``(B, r)`` of the residualized ones (their rates and
    accelerations are zero: only a vane sees them, as in the linear model's sensor rows). The
    c.g. quantities ``alpha, q, V, a_z, q_dot`` are ``(B,)``. Returns one ``(B,)`` array per
    row.
    """
    out = []
    for s in rows:
        if s.kind == "accelerometer":
            out.append(a_z - s.x * q_dot / gravity + eta_ddot @ s.phi / gravity)
        elif s.kind == "vane":
            y = alpha - s.x * q / V - eta @ s.slope + (etadot @ s.phi) / V
            if eta_static is not None and s.slope_static.size:
                y = y - eta_static @ s.slope_static
            out.append(y)
        else:
            out.append(q - etadot @ s.slope)
    return out


def generalized_forces(gamma: np.ndarray, v: np.ndarray, n_controls: int,
                       groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""The coefficient matrix's rows applied to a batch of points.

    Parameters
    ----------
    gamma
        :class:`~aeframe.aero.equations.ModalSystem` coefficient matrix, rows
        ``[z, m, eta_1..eta_n]``: one ``(2 + n, ncol)`` system for every row of ``v``, or a
        stack ``(G, 2 + n, ncol)`` of distinct systems with ``groups``.
    v
        ``(B, ncol)`` points :math:`v = [\alpha - \alpha_0, \hat q, \delta, \eta,
        \dot\eta\bar c/2V_0]`.
    n_controls
        Number of control columns (the elastic columns start at ``2 + n_controls``).
    groups
        ``(B,)`` index of each row's system in ``gamma`` (``None``: one system).

    Returns
    -------
    tuple
        The rigid-body coupling (``z`` and ``m`` rows on the elastic columns only), ``(B, 2)``,
        and the generalized forces (the elastic rows on every column), ``(B, n)``.
    """
    e = 2 + n_controls
    if groups is None:
        return v[:, e:] @ gamma[:2, e:].T, v @ gamma[2:].T
    # one small product per distinct system, on the rows sorted by system (a batch holds few)
    order = np.argsort(groups, kind="stable")
    edges = np.searchsorted(groups[order], np.arange(gamma.shape[0] + 1))
    vs = v[order]
    both = np.empty((v.shape[0], gamma.shape[-2]), dtype=np.result_type(gamma, v))
    for g in range(gamma.shape[0]):
        a, b = edges[g], edges[g + 1]
        both[a:b, :2] = vs[a:b, e:] @ gamma[g, :2, e:].T
        both[a:b, 2:] = vs[a:b] @ gamma[g, 2:].T
    out = np.empty_like(both)
    out[order] = both
    return out[:, :2], out[:, 2:]
