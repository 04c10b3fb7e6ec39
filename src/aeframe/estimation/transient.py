r"""The transient (leakage) term of a record's finite Fourier transform, as nuisance parameters.

The finite transform of :math:`\dot x = Ax + Bu` over a record of length :math:`T` is
:math:`j\omega X = AX + BU - (x(T)e^{-j\omega T} - x(0))`, so the outputs' transforms are

.. math::

    Z(\omega) = H(j\omega)U(\omega) + C(j\omega I - A)^{-1}\,(x(0) - x(T)e^{-j\omega T}).

On the record's own Fourier bins :math:`\omega_k = 2\pi k/T` the exponential is one and the
second term is :math:`C R(\omega)\,\Delta x`, :math:`R = (j\omega I - A)^{-1}`, with one real
vector :math:`\Delta x = x(0) - x(T)` per record (Pintelon & Schoukens' transient term). A
manoeuvre that does not end at trim leaves it in the data; a model without it is biased (5-30
std on flexwing's orthogonal multisines, ~200 std on C2's ``Cm_q``).

The data of :func:`aeframe.signals.fourier.time_to_frequency` are ratios :math:`Z/U_r` (the
reference input's transform, ``metadata["input_transform"]``), so the term is
:math:`G(\omega)\Delta x` with :math:`G = C R / U_r`. Outputs transformed by the rectangle rule
(held inputs, whose model response is the exact sampled one, :mod:`aeframe.lti.held`) are sums
over samples of the exact recursion :math:`x_{n+1} = \Phi x_n + \ldots`, whose transient is
exactly its discrete counterpart :math:`\Delta t\,C(zI - \Phi)^{-1}z\,\Delta x`,
:math:`z = e^{j\omega\Delta t}`, :math:`\Phi = e^{A\Delta t}`, :math:`\Delta x = x_0 - x_N`
(the same vector, its basis the continuous one to :math:`O((\omega\Delta t)^2)`); the cubic
rule integrates over :math:`[0, T]` exactly and keeps the continuous basis.

:math:`\Delta x` enters linearly: :class:`Transient` solves for it by weighted least squares at
every :math:`\theta` and projects it out of the Jacobian (variable projection), so the
Gauss-Newton step, the Fisher information and every sandwich built on the projected
sensitivities are those of :math:`\theta` with :math:`\Delta x` estimated jointly -- its
uncertainty is in :math:`\theta`'s standard errors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.data import FrequencyResponseData
from ..core.errors import DataError, InputError
from ..core.model import Model
from ..core.sampling import sampled_response_options
from ..lti.held import discrete_resolvent

__all__ = ["TRANSIENT_MODES", "Transient", "transient_mode", "transient_term"]

TRANSIENT_MODES = ("auto", "estimate", "none")


def _on_grid(omega: np.ndarray, T: float) -> bool:
    k = np.asarray(omega, dtype=float) * T / (2 * np.pi)
    return bool(np.all(np.abs(k - np.round(k)) < 1e-6 * np.maximum(1.0, np.abs(k))))


def transient_mode(mode: str, data: FrequencyResponseData, field: str = "transient"
                   ) -> tuple[bool, str]:
    """Whether to estimate the transient for ``data``, and why (for ``result.info``).

    ``"auto"``: for data transformed from a record (``metadata["record_length"]`` and
    ``metadata["input_transform"]``) on the record's Fourier bins; not for exact or simulated
    frequency responses. ``"estimate"`` refuses data it cannot apply to (named ``DataError``).
    """
    if mode not in TRANSIENT_MODES:
        raise InputError(f"unknown transient mode {mode!r}", field=field,
                         fix="use 'auto', 'estimate' or 'none'")
    if mode == "none":
        return False, "none"
    meta = data.metadata
    src = str(meta.get("source", "data"))
    T, U = meta.get("record_length"), meta.get("input_transform")
    why = None
    if T is None or U is None:
        why = ("the data are not the Fourier transform of a record (no metadata "
               "'record_length' / 'input_transform')")
    elif np.shape(U) != (data.omega.size,):
        why = "metadata 'input_transform' does not match the frequencies"
    elif data.response.shape[2] != 1:
        why = "the data have several input columns (a record's transform has one)"
    elif not _on_grid(data.omega, float(T)):
        why = (f"the frequencies are off the record's 1/T grid (2 pi k / {float(T):g} s), where "
               "the transient has an x(T) exp(-j w T) term besides x(0)")
    if why is None:
        return True, "estimated"
    if mode == "estimate":
        raise DataError(f"transient='estimate' cannot be applied: {why}", source=src, field=field,
                        fix="transform the record on its own Fourier bins (time_to_frequency "
                            "without omega=), or use transient='none'")
    return False, f"none ({why})"


class Transient:
    r"""The transient term :math:`G(\omega;\theta)\Delta x` of a record's transform (module).

    Parameters
    ----------
    model
        The model the problem fits (or its frequency view); its ``statespace`` and
        ``statespace_jacobian`` give :math:`A, C` and their derivatives.
    data
        The record's transform (:func:`transient_mode` said yes).
    out_idx
        The model outputs the data hold, in the data's order.
    """

    def __init__(self, model: Model, data: FrequencyResponseData, out_idx: list[int]) -> None:
        self.model, self.out_idx = model, out_idx
        meta = data.metadata
        w = np.asarray(data.omega, dtype=float)
        self.jw = 1j * w
        self.w = w
        scale = 1.0 / np.asarray(meta["input_transform"], dtype=complex)
        quad = meta.get("quadrature") or {}
        rect = (quad.get("outputs") if isinstance(quad, dict) else None) == "rectangle"
        #: sample interval of a held record whose model response is the sampled one (then the
        #: discrete basis dt C (zI - Phi)^{-1} z, consistent with it), else None
        self.dt: float | None = (float(meta["sample_time"])
                                 if rect and sampled_response_options(model, data) else None)
        if self.dt is not None:
            scale = scale * self.dt * np.exp(1j * w * self.dt)
        elif rect:
            # rectangle sums over samples t_n = n dt integrate over [-dt/2, T - dt/2]
            scale = scale * np.exp(0.5j * w * float(meta["sample_time"]))
        self.scale = scale                                   # (nf,)
        self.n_states = int(model.statespace().A.shape[-1])

    def basis(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``G = C R / U`` ``(nf, ny, nx)`` (times ``dt z`` for a sampled record), ``R``
        ``(nf, nx, nx)`` (the continuous or the discrete resolvent, module docstring) and ``C``."""
        return self._parts(theta, None)[:3]

    def _parts(self, theta: np.ndarray, dA: np.ndarray | None):
        """:meth:`basis` and the derivatives of the matrix ``R`` inverts against: ``dA``
        itself, or for a sampled record the exact ``dPhi`` (``None`` without ``dA``)."""
        ss = self.model.statespace(theta)
        C = np.asarray(ss.C, dtype=complex)[self.out_idx]
        if self.dt is not None:
            R, _, dM = discrete_resolvent(np.asarray(ss.A, dtype=float), self.dt, self.w, dA)
        else:
            A = np.asarray(ss.A, dtype=complex)
            n = A.shape[0]
            M = self.jw[:, None, None] * np.eye(n) - A[None]
            R = np.linalg.solve(M, np.broadcast_to(np.eye(n, dtype=complex), M.shape))
            dM = dA
        G = np.einsum("yi,fij->fyj", C, R) * self.scale[:, None, None]
        return G, R, C, dM

    def fit(self, theta: np.ndarray, r: np.ndarray, dH: np.ndarray, W: np.ndarray
            ) -> dict[str, Any]:
        r"""Solve for :math:`\Delta x` at ``theta`` and project it out.

        ``r = z - H`` and ``dH`` squeezed to ``(nf, ny)`` / ``(nf, ny, k)``, ``W`` the weights
        ``(nf, ny)``. Returns the residual ``e``, the projected sensitivities, :math:`\Delta x`,
        the term :math:`G\Delta x`, and the blocks of the joint information."""
        dA0, _, dC, _ = self.model.statespace_jacobian(theta)
        G, R, C, dA = self._parts(theta, np.asarray(dA0, dtype=float))
        Wg = W[..., None] * G
        Fxx = np.real(np.einsum("fyi,fyj->ij", np.conj(Wg), G))
        gx = np.real(np.einsum("fyi,fy->i", np.conj(Wg), r))
        # unobservable directions of the state (and a rank-deficient record) carry no term
        Fxx_pinv = np.linalg.pinv(Fxx, rcond=1e-12, hermitian=True)
        dx = Fxx_pinv @ gx
        term = G @ dx
        e = r - term
        # the model's prediction moves with theta at fixed dx: d(C R)dx = dC R dx + C R dA R dx
        # (dA: the derivative of A, or of Phi for a sampled record)
        v = np.einsum("fij,j->fi", R, dx)                                   # R dx
        dCv = np.einsum("kyi,fi->fyk", np.asarray(dC, dtype=complex)[:, self.out_idx], v)
        dAv = np.einsum("kij,fj->fki", np.asarray(dA, dtype=complex), v)
        CRdAv = np.einsum("yi,fij,fkj->fyk", C, R, dAv)
        dP = dH + (dCv + CRdAv) * self.scale[:, None, None]
        Fxt = np.real(np.einsum("fyi,fyk->ik", np.conj(Wg), dP))
        dproj = dP - np.einsum("fyi,ik->fyk", G, Fxx_pinv @ Fxt)
        return {"e": e, "dH": dproj, "dx": dx, "term": term, "Fxx": Fxx, "Fxt": Fxt,
                "Ftt": np.real(np.einsum("fyk,fyl->kl", np.conj(W[..., None] * dP), dP))}

    def summary(self, fit: dict[str, Any]) -> dict[str, Any]:
        r""":math:`\Delta x` and its standard errors (from the joint information, factor 2 of
        complex residuals), for ``result.info``."""
        Fxx, Fxt, Ftt = 2 * fit["Fxx"], 2 * fit["Fxt"], 2 * fit["Ftt"]
        S = Fxx - Fxt @ np.linalg.pinv(Ftt, hermitian=True) @ Fxt.T if Ftt.size else Fxx
        cov = np.linalg.pinv(S, rcond=1e-12, hermitian=True)
        names = list(getattr(self.model.statespace(), "state_names", []) or [])
        return {"transient_dx": np.asarray(fit["dx"]).tolist(),
                "transient_dx_std": np.sqrt(np.maximum(np.diag(cov), 0.0)).tolist(),
                "transient_states": names}


def transient_term(model: Model, data: FrequencyResponseData, info: dict[str, Any],
                   outputs: list[str]) -> np.ndarray | None:
    r"""The fitted transient term :math:`G\Delta x` ``(n_freq, len(outputs))`` at the model's
    current values, in the data's units (a transfer function, like ``data.response``), from a
    fit's ``result.info`` (``"transient_dx"``); ``None`` when the fit estimated none. What a
    model check adds to the model's response to compare with what the fit fitted."""
    dx = info.get("transient_dx")
    if info.get("transient") != "estimated" or dx is None:
        return None
    names = list(model.output_names)
    G = Transient(model, data, [names.index(o) for o in outputs]).basis(model.theta0)[0]
    return np.asarray(G @ np.asarray(dx, dtype=float))

