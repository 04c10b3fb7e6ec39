r"""Exact sampled-data (zero-order-hold) form of batches of continuous LTI systems, their
simulation and their exact output sensitivities (one idea: the exact sampled-data system).

Everything here is generic linear-systems numerics (numpy/scipy only, no aircraft knowledge) and
is vectorized over a leading *batch* axis of parameter sets: ``A`` is ``(b, n, n)``, ``B``
``(b, n, m)``, ``C`` ``(b, p, n)``, ``D`` ``(b, p, m)``. No function loops in Python over the
batch; the only Python loops are over the (few) squarings of the matrix exponentials (and the
Taylor groups of :func:`expm_small`) and over the ``log2(N)`` levels of
:func:`linear_recurrence`. The matrix exponential has two algorithms here:
:func:`expm_batch` (Padé, any norm, the sampled systems of the estimators) and :func:`expm_small`
(Taylor by Paterson-Stockmeyer, products only: a Kalman filter's few-state step, where a
solve's overhead dominates).

Conventions
-----------
Samples are taken at :math:`t_n = n\,\Delta t`, :math:`n = 0..N-1`. An input sample sequence
:math:`u_n` defines the zero-order-held signal :math:`u_{zoh}(t) = u_n` for
:math:`t \in [t_n, t_{n+1})`; input channel *j* reaches the plant *delayed* by
:math:`\tau_j` (:math:`\tau_j < 0` is an advance),

.. math::

    \dot x(t) = A x(t) + \sum_j b_j\, u_{zoh,j}(t - \tau_j),\qquad
    y(t_n) = C x(t_n) + \sum_j d_j\, u_{zoh,j}(t_n - \tau_j).

A *mid-interval* hold (the input changes halfway between samples, :math:`u_n` acting on
:math:`[t_n - \Delta t/2,\ t_n + \Delta t/2)`) is the same with :math:`\tau = -\Delta t/2`, so
every hold and every transport delay goes through one formula.

Exact discretization with a fractional delay
--------------------------------------------
Split :math:`\tau = (k + f)\,\Delta t` with integer :math:`k` and :math:`0 \le f < 1`
(:func:`split_delay`). On :math:`[t_n, t_{n+1})` the delayed held input
:math:`u_{zoh}(t - \tau)` equals :math:`u_{n-k-1}` for :math:`t < t_n + f\Delta t` and
:math:`u_{n-k}` afterwards (the ZOH step that happened at :math:`t_{n-k}` arrives at
:math:`t_n + f\Delta t`). Integrating the state equation over the interval,

.. math::

    x_{n+1} = \Phi x_n + \Gamma_0\, u_{n-k} + \Gamma_1\, u_{n-k-1},\qquad
    \Phi = e^{A\Delta t},

    \Gamma_0 = \int_0^{(1-f)\Delta t} e^{A s}\,ds\;b = \Gamma\big((1-f)\Delta t\big),\qquad
    \Gamma_1 = e^{A(1-f)\Delta t}\,\Gamma(f\Delta t) = \Gamma(\Delta t) - \Gamma_0,

with :math:`\Gamma(h) = \int_0^h e^{As}ds\,B` read off one matrix exponential,
:math:`\exp\left(\begin{bmatrix}A & B\\ 0 & 0\end{bmatrix}h\right) =
\begin{bmatrix}e^{Ah} & \Gamma(h)\\ 0 & I\end{bmatrix}`. This is exact for held inputs (no
Padé or Thiran approximation of the delay); ``f = 0`` gives the plain ZOH shifted by ``k``
samples and ``k = -1, f = 1/2`` the mid-interval hold
(:math:`\Gamma_0 = \Gamma_h`, :math:`\Gamma_1 = \Phi_h\Gamma_h`). The feed-through sees
:math:`u_{zoh}(t_n - \tau) = u_{n-k-1}` if :math:`f > 0`, else :math:`u_{n-k}`. Samples
before the record (``n - k < 0``) repeat the first input sample and samples after it the last
(the held trim before and after a manoeuvre).

Delay sensitivities. With :math:`h = (1-f)\Delta t`, :math:`d\Gamma_0/d\tau = -e^{Ah}b` and
:math:`d\Gamma_1/d\tau = +e^{Ah}b` (``d f / d tau = 1/dt``); the integer shift ``k`` is piecewise
constant, so the state part of :math:`y` is continuous and piecewise smooth in :math:`\tau`
(kinks at whole samples, where the one-sided derivative from the right is returned). The
feed-through term of a held input is piecewise *constant* in :math:`\tau` (it jumps when the
delay crosses a whole sample), so its derivative is zero almost everywhere and is returned as
zero.

Parameter sensitivities
-----------------------
For a parameter :math:`\theta` with :math:`A' = \partial A/\partial\theta`,
:math:`B' = \partial B/\partial\theta`, the pair :math:`(x, \partial x/\partial\theta)` obeys
the augmented linear system :math:`\frac{d}{dt}[x; x'] = [[A, 0], [A', A]][x; x'] + [B; B']u`,
whose exact ZOH discretization

.. math::

    \exp\left(\begin{bmatrix} A & 0 & B \\ A' & A & B' \\ 0 & 0 & 0\end{bmatrix} h\right)
    = \begin{bmatrix} \Phi & 0 & \Gamma \\ \Phi' & \Phi & \Gamma' \\ 0 & 0 & I\end{bmatrix}

(Van Loan, IEEE TAC 23, 1978) gives the exact derivatives :math:`\Phi', \Gamma'` of the
sampled system (:func:`zoh_sensitivities`). The discrete sensitivity recursion
:math:`x'_{n+1} = \Phi x'_n + \Phi' x_n + \Gamma_0' u_{n-k} + \Gamma_1' u_{n-k-1}`,
:math:`y'_n = C x'_n + C' x_n + D' u_n`, is then the exact derivative of the sampled output:
no finite differences anywhere. The initial state enters as :math:`\partial y_n/\partial x_0 =
C\Phi^n` (the same recursion with :math:`x'_0 = I` and no drive).

Simulation
----------
The recursion :math:`x_{n+1} = \Phi x_n + d_n` with a *constant* :math:`\Phi` is evaluated by
recursive doubling (:func:`linear_recurrence`): even samples obey
:math:`x_{2m+2} = \Phi^2 x_{2m} + (\Phi d_{2m} + d_{2m+1})`, a recursion of half the length
with :math:`\Phi^2`; the odd samples follow in one vectorized step. ``log2(N)`` levels, about
:math:`4 N n^2` flops per column in total, every level one batched matrix product over all
samples, parameter sets and sensitivity columns.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..core.errors import InputError
from .modal import ModalForm, modal_form, modal_response

__all__ = [
    "expm_batch", "expm_small", "expm_frechet_rank1", "zoh", "zoh_sensitivities", "split_delay",
    "shift_inputs", "linear_recurrence", "SampledSystem", "Simulation", "HeldInputs", "held_inputs",
    "sample", "simulate", "simulate_sensitivities", "METHODS", "MODAL_MIN_STATES",
]

#: how :func:`sample` represents a system: ``"dense"`` (matrix exponentials, recursive doubling
#: with the full transition matrix), ``"modal"`` (:mod:`aeframe.lti.modal`: eigenvector basis,
#: scalar recursions; linear in the number of states) or ``"auto"`` (modal from
#: :data:`MODAL_MIN_STATES` states on when the eigenvectors are well conditioned, else dense)
METHODS = ("auto", "dense", "modal")
#: states from which ``method="auto"`` takes the modal route (below it the dense route's few
#: numpy calls are cheaper than an eigen-decomposition)
MODAL_MIN_STATES = 16

# ---------------------------------------------------------------------------------------------
# batched matrix exponential
# ---------------------------------------------------------------------------------------------

# Higham (2005), "The scaling and squaring method for the matrix exponential revisited":
# Pade degrees and the 1-norm bounds up to which each is accurate to double precision.
_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
          9: 2.097847961257068e0, 13: 5.371920351148152e0}
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0,
        110880.0, 3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
         40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}


def expm_batch(M: np.ndarray) -> np.ndarray:
    r"""Matrix exponential of a stack of square matrices, vectorized over the stack.

    Scaling and squaring with a diagonal Padé approximant (Higham 2005): the degree
    :math:`m \in \{3, 5, 7, 9, 13\}` is the smallest whose bound :math:`\theta_m` covers the
    largest 1-norm in the stack; above :math:`\theta_{13}` every matrix is scaled by its own
    :math:`2^{-s}`, :math:`s = \lceil\log_2(\|M\|_1/\theta_{13})\rceil`, and squared back
    :math:`s` times (the squarings of a batch with different :math:`s` are masked). The
    approximant :math:`r_m(X) = (V - U)^{-1}(V + U)`, :math:`U` odd and :math:`V` even in
    :math:`X`, is solved for the whole stack in one ``numpy.linalg.solve``.

    Parameters
    ----------
    M
        ``(..., n, n)`` real or complex.

    Returns
    -------
    numpy.ndarray
        :math:`e^{M}`, the shape of ``M``. Agrees with ``scipy.linalg.expm`` to rounding (tested);
        much faster for stacks of small matrices (scipy loops over the stack).
    """
    M = np.asarray(M)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise InputError(f"expm_batch needs (..., n, n) matrices, got shape {M.shape}",
                         field="M", fix="pass a stack of square matrices")
    shape = M.shape
    n = shape[-1]
    X = M.reshape((-1, n, n))
    if X.dtype.kind not in "fc":
        X = X.astype(float)
    if X.shape[0] == 0:
        return np.zeros(shape, dtype=X.dtype)
    norms = np.max(np.sum(np.abs(X), axis=-2), axis=-1)          # 1-norm per matrix
    if not np.all(np.isfinite(norms)):
        out = np.full(X.shape, np.nan, dtype=X.dtype)
        ok = np.isfinite(norms)
        if ok.any():
            out[ok] = expm_batch(X[ok])
        return out.reshape(shape)
    big = float(norms.max())
    eye = np.eye(n, dtype=X.dtype)
    s = np.zeros(X.shape[0], dtype=int)
    for m in (3, 5, 7, 9):
        if big <= _THETA[m]:
            b = _PADE[m]
            X2 = X @ X
            powers = [eye, X2]
            for _ in range(2, (m + 1) // 2):
                powers.append(powers[-1] @ X2)
            U = X @ sum(b[2 * i + 1] * P for i, P in enumerate(powers))
            V = sum(b[2 * i] * P for i, P in enumerate(powers))
            break
    else:
        with np.errstate(divide="ignore"):
            s = np.maximum(0, np.ceil(np.log2(np.maximum(norms, 1e-300) / _THETA[13]))).astype(int)
        X = X * (2.0 ** -s)[:, None, None]
        b = _PADE[13]
        X2 = X @ X
        X4 = X2 @ X2
        X6 = X4 @ X2
        U = X @ (X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2)
                 + b[7] * X6 + b[5] * X4 + b[3] * X2 + b[1] * eye)
        V = (X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2)
             + b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * eye)
    E = np.linalg.solve(V - U, V + U)
    for i in range(int(s.max(initial=0))):
        sq = s > i
        if sq.all():
            E = E @ E
        else:
            E[sq] = E[sq] @ E[sq]
    return E.reshape(shape)


def expm_small(M: np.ndarray, degree: int | None = None, norm: float | None = None) -> np.ndarray:
    r"""Matrix exponential of a small matrix or a stack of them (scaling and squaring).

    :math:`X = M/2^s` with :math:`\|X\|_1 \le 1/2`, a Taylor series of degree 6, 9 or 12 (the
    lowest whose truncation :math:`\|X\|^{d+1}/(d+1)!` is below :math:`10^{-16}`, else 12:
    :math:`\le 2^{-13}/13! \approx 2\times10^{-14}` relative) by Paterson-Stockmeyer, then
    :math:`s` squarings: numpy matrix products only, vectorized over a stack of matrices (the
    sigma points of the unscented filter). For the few-state matrices of a filter step this
    avoids the per-call overhead of the general ``scipy.linalg.expm`` (and its threaded BLAS,
    which stalls on a loaded machine), with the same accuracy for these norms.

    Parameters
    ----------
    M
        ``(n, n)`` or ``(..., n, n)``.
    degree
        Taylor degree (a multiple of 3); default chosen from the norm as above.
    norm
        A bound on the 1-norm of the part of ``M`` the series has to converge for (for
        block-triangular ``[[X, W], [0, 0]]`` the powers are ``[[X^j, X^(j-1) W], [0, 0]]``, so
        the norm of ``X`` alone suffices); default the largest 1-norm in the stack.

    Returns
    -------
    numpy.ndarray
        ``exp(M)``, the shape of ``M``.
    """
    M = np.asarray(M, dtype=float)
    nrm = float(np.max(np.sum(np.abs(M), axis=-2))) if norm is None else float(norm)
    s = max(0, int(np.ceil(np.log2(nrm / 0.5)))) if nrm > 0.5 else 0
    X = M / 2.0**s if s else M
    if degree is None:
        xn = nrm / 2.0**s
        degree = 6 if xn < _DEGREE_6 else 9 if xn < _DEGREE_9 else 12
    top = degree // 3
    coef = _taylor_groups(degree)
    # sum_j X^j/j! = sum_i (X^3)^i (c_3i I + c_3i+1 X + c_3i+2 X^2)
    X2 = X @ X
    X3 = X2 @ X
    basis = np.empty((3,) + M.shape)
    basis[0] = _eye(M.shape[-1])
    basis[1] = X
    basis[2] = X2
    groups = (coef @ basis.reshape(3, -1)).reshape((top + 1,) + M.shape)
    # the top group is c_degree I (degree a multiple of 3): its product with X^3 is a scaling
    # (the same numbers as the matrix product: the other terms are exact zeros)
    if top and not coef[top, 1:].any():
        E, first = coef[top, 0] * X3 + groups[top - 1], top - 2
    else:
        E, first = groups[top], top - 1
    for i in range(first, -1, -1):
        E = X3 @ E + groups[i]
    for _ in range(s):
        E = E @ E
    return E


def expm_frechet_rank1(M: np.ndarray, U: np.ndarray, V: np.ndarray, norm: float | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    r""":math:`e^{M}` of one small matrix and its Fréchet derivatives in rank-one directions
    :math:`u_p v_p^T`, :math:`L_p = \tfrac{d}{d\epsilon} e^{M + \epsilon u_p v_p^T}`.

    The Taylor polynomial of :func:`expm_small` (the same scaling :math:`X = M/2^s` and degree
    :math:`d` for the norm bound ``norm``), differentiated term by term:
    :math:`L(X, uv^T) = \sum_{i+l<d} X^i u\, v^T X^l / (i+l+1)!` is :math:`P H Q` with the
    Krylov columns :math:`P = [X^i u]`, rows :math:`Q = [v^T X^l]` and the Hankel matrix
    :math:`H_{il} = 1/(i+l+1)!`; then the squarings, :math:`L \leftarrow L e + e L`. That is
    the upper-right block of :func:`expm_small` of the Van Loan matrix
    :math:`[[M, uv^T], [0, M]]` (the same polynomial) from the powers of ``M`` alone: a handful
    of small products for any number of directions (a parameter that enters one row of a
    state matrix is such a direction; any matrix is a sum of its rows).

    Parameters
    ----------
    M
        ``(n, n)``.
    U, V
        ``(n, p)`` and ``(p, n)``: the directions' columns :math:`u_p` and rows :math:`v_p`.
    norm
        As :func:`expm_small`.

    Returns
    -------
    (expM, L)
        ``(n, n)`` and ``(p, n, n)``.
    """
    M = np.asarray(M, dtype=float)
    n = M.shape[0]
    nrm = float(np.max(np.sum(np.abs(M), axis=-2))) if norm is None else float(norm)
    s = max(0, int(np.ceil(np.log2(nrm / 0.5)))) if nrm > 0.5 else 0
    X = M / 2.0**s if s else M
    xn = nrm / 2.0**s
    d = 6 if xn < _DEGREE_6 else 9 if xn < _DEGREE_9 else 12
    c, H = _taylor_hankel(d)
    Xp = np.empty((d + 1, n, n))            # X^0 .. X^d, by doubling: X^(m+j) = X^m X^j
    Xp[0], Xp[1] = _eye(n), X
    m = 1
    while m < d:
        cnt = min(m, d - m)
        np.matmul(Xp[m], Xp[1:1 + cnt], out=Xp[m + 1:m + 1 + cnt])
        m += cnt
    E = (c @ Xp.reshape(d + 1, -1)).reshape(n, n)
    P = np.matmul(Xp[:d], U)                 # (d, n, p): X^i u_p
    Q = np.matmul(V, Xp[:d])                 # (d, p, n): v_p^T X^l
    L = (P.transpose(2, 1, 0) @ H) @ Q.transpose(1, 0, 2)
    if s:
        L /= 2.0**s                          # the direction of X = M / 2^s
        for _ in range(s):
            L = L @ E + E @ L
            E = E @ E
    return E, L


@functools.lru_cache(maxsize=8)
def _taylor_hankel(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """``1/j!`` (``j = 0..degree``) and the Hankel ``H_il = 1/(i+l+1)!`` (zero past the degree)."""
    c = np.array([1.0 / math.factorial(j) for j in range(degree + 1)])
    i = np.add.outer(np.arange(degree), np.arange(degree)) + 1
    H = np.where(i <= degree, c[np.minimum(i, degree)], 0.0)
    c.flags.writeable = False
    H.flags.writeable = False
    return c, H


#: largest norms for which degrees 6 and 9 truncate below 1e-16: x^(d+1)/(d+1)! < 1e-16
_DEGREE_6 = (1e-16 * math.factorial(7)) ** (1 / 7)
_DEGREE_9 = (1e-16 * math.factorial(10)) ** (1 / 10)


@functools.lru_cache(maxsize=8)
def _taylor_groups(degree: int) -> np.ndarray:
    """Taylor coefficients grouped in threes, ``(degree // 3 + 1, 3)``."""
    c = [1.0 / math.factorial(j) for j in range(degree + 1)] + [0.0, 0.0]
    return np.array([c[3 * i:3 * i + 3] for i in range(degree // 3 + 1)])


@functools.lru_cache(maxsize=16)
def _eye(n: int) -> np.ndarray:
    e = np.eye(n)
    e.flags.writeable = False
    return e


# ---------------------------------------------------------------------------------------------
# zero-order-hold discretization and its sensitivities
# ---------------------------------------------------------------------------------------------


def _bcast(x, shape: tuple[int, ...]) -> np.ndarray:
    """``np.broadcast_to`` that returns ``x`` itself when it already has ``shape`` (hot paths)."""
    x = np.asarray(x, dtype=float)
    return x if x.shape == shape else np.broadcast_to(x, shape)


def _as_steps(dt, lead: tuple[int, ...]) -> np.ndarray | float:
    if isinstance(dt, float | int) and not isinstance(dt, bool):
        if not (math.isfinite(dt) and dt > 0):
            raise InputError(f"sample interval must be finite and > 0 s, got {dt!r}", field="dt",
                             fix="give a positive sample interval (e.g. 1 / sample_rate)")
        return float(dt)          # a scalar broadcasts by itself
    h = np.asarray(dt, dtype=float)
    if not (np.all(np.isfinite(h)) and np.all(h > 0)):
        raise InputError(f"sample interval must be finite and > 0 s, got {dt!r}", field="dt",
                         fix="give a positive sample interval (e.g. 1 / sample_rate)")
    return np.broadcast_to(h, lead)


def zoh(A: np.ndarray, B: np.ndarray, dt: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretization of a batch of systems.

    .. math::

        \exp\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix}h\right)
        = \begin{bmatrix} \Phi & \Gamma \\ 0 & I \end{bmatrix},\qquad
        \Phi = e^{Ah},\quad \Gamma = \int_0^h e^{As}\,ds\,B.

    Parameters
    ----------
    A, B
        ``(..., n, n)`` and ``(..., n, m)`` with common leading (batch) axes.
    dt
        Step :math:`h` in s: a number or an array broadcastable to the leading axes.

    Returns
    -------
    Phi, Gamma : numpy.ndarray
        ``(..., n, n)`` and ``(..., n, m)``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    lead = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    n, m = A.shape[-1], B.shape[-1]
    h = np.asarray(_as_steps(dt, lead))[..., None, None]
    Mx = np.zeros(lead + (n + m, n + m))
    Mx[..., :n, :n] = A * h
    Mx[..., :n, n:] = B * h
    E = expm_batch(Mx)
    return E[..., :n, :n], E[..., :n, n:]


def zoh_sensitivities(A: np.ndarray, B: np.ndarray, dA: np.ndarray, dB: np.ndarray,
                      dt: float | np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""Exact ZOH discretization and its exact derivatives with respect to parameters.

    For each parameter :math:`\theta_i` one exponential of the augmented system

    .. math::

        \exp\left(\begin{bmatrix} A & 0 & B \\ A'_i & A & B'_i \\ 0 & 0 & 0\end{bmatrix} h\right)
        = \begin{bmatrix} \Phi & 0 & \Gamma \\ \Phi'_i & \Phi & \Gamma'_i \\ 0 & 0 & I
        \end{bmatrix}

    (Van Loan 1978), batched over parameter sets *and* parameters (a stack of
    ``(2n + m)``-square matrices; cheaper than one ``(n(1+k) + m)``-square matrix once
    :math:`k > 1`).

    Parameters
    ----------
    A, B
        ``(b, n, n)``, ``(b, n, m)``.
    dA, dB
        ``(b, k, n, n)``, ``(b, k, n, m)`` (or without the batch axis, shared by every set):
        :math:`\partial A/\partial\theta_i`, :math:`\partial B/\partial\theta_i`.
    dt
        Step in s, a number or ``(b,)``.

    Returns
    -------
    Phi, Gamma, dPhi, dGamma : numpy.ndarray
        ``(b, n, n)``, ``(b, n, m)``, ``(b, k, n, n)``, ``(b, k, n, m)``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    b, n, m = A.shape[0], A.shape[-1], B.shape[-1]
    dA = _bcast(dA, (b,) + np.shape(dA)[-3:])
    dB = _bcast(dB, (b,) + np.shape(dB)[-3:])
    k = dA.shape[1]
    if k == 0:
        Phi, Gam = zoh(A, B, dt)
        return Phi, Gam, np.zeros((b, 0, n, n)), np.zeros((b, 0, n, m))
    h = np.asarray(_as_steps(dt, (b,)))
    h4 = h[:, None, None, None] if h.ndim else h           # (b, 1, 1, 1) or a scalar
    h3 = h4[:, 0] if h.ndim else h
    Mx = np.zeros((b, k, 2 * n + m, 2 * n + m))
    Mx[:, :, :n, :n] = (A * h3)[:, None]
    Mx[:, :, n:2 * n, n:2 * n] = (A * h3)[:, None]
    Mx[:, :, n:2 * n, :n] = dA * h4
    Mx[:, :, :n, 2 * n:] = (B * h3)[:, None]
    Mx[:, :, n:2 * n, 2 * n:] = dB * h4
    E = expm_batch(Mx)
    return E[:, 0, :n, :n], E[:, 0, :n, 2 * n:], E[:, :, n:2 * n, :n], E[:, :, n:2 * n, 2 * n:]


def split_delay(tau: np.ndarray | float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Split delays into whole samples and a fraction: :math:`\tau = (k + f)\,\Delta t`,
    :math:`k` integer, :math:`0 \le f < 1`.

    Fractions within ``1e-9`` of a whole sample are rounded to it, so ``tau = 3 * dt`` computed
    in floating point gives ``k = 3, f = 0`` and not ``k = 2, f = 0.999999...``.

    Parameters
    ----------
    tau
        Delays in s (any shape; negative values are advances).
    dt
        Sample interval in s.

    Returns
    -------
    k : numpy.ndarray
        Integer shifts (``int``), the shape of ``tau``.
    f : numpy.ndarray
        Fractions in ``[0, 1)``.
    """
    dt = float(_as_steps(dt, ()))
    tau = np.asarray(tau, dtype=float)
    if not np.all(np.isfinite(tau)):
        raise InputError(f"delays must be finite, got {tau}", field="delay",
                         fix="give delays in seconds")
    r = tau / dt
    k = np.floor(r)
    f = r - k
    up = f > 1.0 - 1e-9
    k = np.where(up, k + 1.0, k)
    f = np.where(up | (f < 1e-9), 0.0, f)
    return k.astype(int), f


def shift_inputs(u: np.ndarray, shift: np.ndarray, periodic: bool = False) -> np.ndarray:
    """``u[n - shift_j, j]`` for every sample ``n`` and channel ``j``, clamped to the record.

    Parameters
    ----------
    u
        Input samples ``(N, m)`` (shared by the batch) or ``(b, N, m)``.
    shift
        Integer shifts ``(m,)`` or ``(b, m)`` (positive: delayed).
    periodic
        Wrap around instead (an input repeated with period ``N``).

    Returns
    -------
    numpy.ndarray
        ``(b, N, m)``; indices before the record take the first sample, after it the last
        (or wrap, ``periodic``).
    """
    u = np.asarray(u, dtype=float)
    shift = np.atleast_2d(np.asarray(shift, dtype=int))
    N = u.shape[-2]
    b = max(shift.shape[0], u.shape[0] if u.ndim == 3 else 1)
    ub = np.broadcast_to(u if u.ndim == 3 else u[None], (b,) + u.shape[-2:])
    if not shift.any():
        return ub
    idx = np.arange(N)[None, :, None] - shift[:, None, :]
    idx = idx % N if periodic else np.clip(idx, 0, N - 1)
    return np.take_along_axis(ub, np.broadcast_to(idx, ub.shape), axis=1)


# ---------------------------------------------------------------------------------------------
# the linear recursion
# ---------------------------------------------------------------------------------------------


def linear_recurrence(Phi: np.ndarray, drive: np.ndarray, x0: np.ndarray | None = None
                      ) -> np.ndarray:
    r"""States of :math:`x_{n+1} = \Phi x_n + d_n` for a constant :math:`\Phi`, by recursive
    doubling (no Python loop over samples).

    Parameters
    ----------
    Phi
        ``(b, n, n)``.
    drive
        ``(b, c, N, n)``: :math:`d_0..d_{N-1}` for ``c`` independent columns sharing
        :math:`\Phi` (a state and its sensitivities, say); :math:`d_{N-1}` is not used.
    x0
        ``(b, c, n)`` initial states (default zero).

    Returns
    -------
    numpy.ndarray
        ``(b, c, N, n)``: :math:`x_0..x_{N-1}`.

    Notes
    -----
    Pairs of steps give :math:`x_{2m+2} = \Phi^2 x_{2m} + (\Phi d_{2m} + d_{2m+1})`, the same
    problem at half the length; recursing ``log2(N)`` times and filling in the odd samples on the
    way back costs about :math:`4Nn^2` flops per column. Rounding behaves as in the sequential
    loop (one product with a power of :math:`\Phi` per level instead of one per step). Columns
    are processed in groups of about a megabyte (the working set stays in cache).
    """
    Phi = np.asarray(Phi, dtype=float)
    d = np.asarray(drive, dtype=float)
    b, c, N, n = d.shape
    x0 = np.zeros((b, c, n)) if x0 is None else _bcast(x0, (b, c, n))
    out = np.empty((b, c, N, n))
    out[:, :, 0] = x0
    if N == 1 or c == 0:
        return out
    PT = np.swapaxes(Phi, -1, -2)[:, None]              # row vectors: x @ Phi^T
    group = max(1, int(_GROUP_BYTES // (8 * b * N * n)))
    for g in range(0, c, group):
        sl = slice(g, min(c, g + group))
        out[:, sl, 1:] = _doubling(PT, d[:, sl, :N - 1], x0[:, sl])
    return out


_GROUP_BYTES = 1.5e6


def _doubling(PT: np.ndarray, d: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """``x_1..x_L`` of ``x_{n+1} = Phi x_n + d_n`` from ``x_0`` (``PT = Phi^T`` of ``(b, 1, n, n)``)."""
    L = d.shape[2]
    if L == 1:
        return (x0 @ PT[:, 0])[:, :, None, :] + d
    if L % 2:
        d = np.concatenate([d, np.zeros_like(d[:, :, :1])], axis=2)
    de, do = d[:, :, 0::2], d[:, :, 1::2]
    t = de @ PT
    t += do
    xe = _doubling(PT @ PT, t, x0)                        # x_2, x_4, ..., x_{2M}
    M = xe.shape[2]
    out = np.empty(xe.shape[:2] + (2 * M, xe.shape[3]))
    out[:, :, 1::2] = xe
    out[:, :, 0] = x0 @ PT[:, 0] + de[:, :, 0]            # x_1, x_3, ..., x_{2M-1}
    if M > 1:
        out[:, :, 2::2] = xe[:, :, :-1] @ PT + de[:, :, 1:]
    return out[:, :, :L]


# ---------------------------------------------------------------------------------------------
# sampled systems
# ---------------------------------------------------------------------------------------------


@dataclass
class SampledSystem:
    r"""A batch of continuous systems sampled exactly for held, delayed inputs.

    ``x[n+1] = Phi x[n] + Gamma0 u[n - shift] + Gamma1 u[n - shift - 1]`` (column by column over
    the inputs), ``y[n] = C x[n] + D u[n - shift - (frac > 0)]``; see the module docstring.

    Attributes
    ----------
    Phi, Gamma0, Gamma1, C, D
        ``(b, n, n)``, ``(b, n, m)``, ``(b, n, m)``, ``(b, p, n)``, ``(b, p, m)``.
    shift, frac
        ``(b, m)`` integer and fractional parts of each input's total delay, in samples.
    dt
        Sample interval, s.
    dPhi, dGamma0, dGamma1, dC, dD
        Parameter derivatives ``(b, k, ...)`` or ``None`` (not requested).
    dGamma0_dtau
        ``(b, n, m)``: column *j* is :math:`\partial\Gamma_0[:, j]/\partial\tau_j`
        (:math:`\partial\Gamma_1/\partial\tau` is its negative), or ``None``.
    modal
        The modal form (:mod:`aeframe.lti.modal`) when the system was sampled by the modal
        route; its parameter and delay derivatives are then carried there (``dPhi``,
        ``dGamma0``, ``dGamma1`` and ``dGamma0_dtau`` stay ``None``; ``dC``, ``dD`` are set).
    """

    Phi: np.ndarray
    Gamma0: np.ndarray
    Gamma1: np.ndarray
    C: np.ndarray
    D: np.ndarray
    shift: np.ndarray
    frac: np.ndarray
    dt: float
    dPhi: np.ndarray | None = None
    dGamma0: np.ndarray | None = None
    dGamma1: np.ndarray | None = None
    dC: np.ndarray | None = None
    dD: np.ndarray | None = None
    dGamma0_dtau: np.ndarray | None = None
    modal: ModalForm | None = None

    @property
    def n_parameters(self) -> int:
        if self.modal is not None:
            return self.modal.n_parameters
        return 0 if self.dPhi is None else self.dPhi.shape[1]

    @property
    def has_derivatives(self) -> bool:
        """Whether the system carries parameter derivatives (either route)."""
        if self.modal is not None:
            return self.modal.dmu is not None
        return self.dPhi is not None

    @property
    def has_delay_derivatives(self) -> bool:
        """Whether the system carries delay derivatives (either route)."""
        if self.modal is not None:
            return self.modal.g_tau is not None
        return self.dGamma0_dtau is not None

    def select_outputs(self, index) -> SampledSystem:
        """The same system observing only the outputs ``index`` (rows of ``C``, ``D``)."""
        idx = np.asarray(index, dtype=int)
        if idx.shape == (self.C.shape[1],) and np.array_equal(idx, np.arange(idx.size)):
            return self
        return replace(self, C=self.C[:, idx], D=self.D[:, idx],
                       dC=None if self.dC is None else self.dC[:, :, idx],
                       dD=None if self.dD is None else self.dD[:, :, idx])


def _batch(x, b: int, tail: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.broadcast_to(x, (b,) + x.shape) if x.ndim == tail else x


def sample(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float,
           delay: np.ndarray | None = None, *, dA: np.ndarray | None = None,
           dB: np.ndarray | None = None, dC: np.ndarray | None = None,
           dD: np.ndarray | None = None, delay_sensitivity: bool = False,
           method: str = "auto") -> SampledSystem:
    r"""Sample a batch of continuous systems exactly for ZOH inputs with per-input delays.

    Parameters
    ----------
    A, B, C, D
        ``(b, n, n)``, ``(b, n, m)``, ``(b, p, n)``, ``(b, p, m)`` (or without the batch axis).
    dt
        Sample interval, s.
    delay
        Total delay of each input in s (the hold's own offset included: ``-dt/2`` for a
        mid-interval hold), ``(m,)`` or ``(b, m)``; default none.
    dA, dB, dC, dD
        Parameter derivatives ``(b, k, ...)`` or ``(k, ...)`` (shared); give all four to get
        sensitivities (missing ones are zero).
    delay_sensitivity
        Also compute :math:`\partial\Gamma_0/\partial\tau` (for delay estimation).
    method
        One of :data:`METHODS`: the dense or the modal route (the same numbers to rounding;
        ``"modal"`` raises when the eigenvectors are ill-conditioned, ``"auto"`` falls back).

    Returns
    -------
    SampledSystem

    Notes
    -----
    One batched exponential of ``(n + m)``-square (or, with sensitivities, ``(2n + m)``-square)
    blocks at the full step, plus, for inputs with a fractional delay, one per input at
    :math:`(1 - f_j)\Delta t` (see the module docstring for the formulas).
    """
    A = np.asarray(A, dtype=float)
    b = A.shape[0] if A.ndim == 3 else 1
    A = _batch(A, b, 2)
    B, C, D = _batch(B, b, 2), _batch(C, b, 2), _batch(D, b, 2)
    n, m = A.shape[-1], B.shape[-1]
    dt = float(_as_steps(dt, ()))
    tau = np.zeros((b, m)) if delay is None else _bcast(delay, (b, m))
    shift, frac = split_delay(tau, dt)
    # the four parameter derivatives, broadcast to (b, k, ...); None when none were given
    derivs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    if any(x is not None for x in (dA, dB, dC, dD)):
        k = next(np.shape(x)[-3] for x in (dA, dB, dC, dD) if x is not None)
        derivs = (np.zeros((b, k, n, n)) if dA is None else _bcast(dA, (b, k, n, n)),
                  np.zeros((b, k, n, m)) if dB is None else _bcast(dB, (b, k, n, m)),
                  np.zeros((b, k) + C.shape[-2:]) if dC is None
                  else _bcast(dC, (b, k) + C.shape[-2:]),
                  np.zeros((b, k) + D.shape[-2:]) if dD is None
                  else _bcast(dD, (b, k) + D.shape[-2:]))
    dCo, dDo = (None, None) if derivs is None else (derivs[2], derivs[3])
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}", field="method", fix=f"use one of {METHODS}")
    if method == "modal" or (method == "auto" and n >= MODAL_MIN_STATES):
        mf = modal_form(A, B, dt, (1.0 - frac) * dt, None if derivs is None else derivs[0],
                        None if derivs is None else derivs[1], delay_sensitivity)
        if mf is not None:
            Phi, G0, G1 = mf.dense()
            return SampledSystem(Phi=Phi, Gamma0=G0, Gamma1=G1, C=C, D=D, shift=shift, frac=frac,
                                 dt=dt, dC=dCo, dD=dDo, modal=mf)
        if method == "modal":
            raise InputError("the modal route needs distinct eigenvalues and well-conditioned "
                             "eigenvectors", field="method",
                             fix="use method='dense' (or 'auto', which falls back to it)")
    dPhi: np.ndarray | None = None
    dG0: np.ndarray | None = None
    dG1: np.ndarray | None = None
    if np.all(frac == 0.5):
        # every input half a sample off (the mid-interval hold): one exponential at dt/2, the
        # full step by squaring: Phi = Phi_h^2, Gamma0 = Gamma_h, Gamma1 = Phi_h Gamma_h
        if derivs is not None:
            Ph, Gh, dPh, dGh = zoh_sensitivities(A, B, derivs[0], derivs[1], 0.5 * dt)
            Ph4, Gh4 = Ph[:, None], Gh[:, None]
            dPhi = dPh @ Ph4 + Ph4 @ dPh
            dG0, dG1 = dGh, dPh @ Gh4 + Ph4 @ dGh
        else:
            Ph, Gh = zoh(A, B, 0.5 * dt)
        Phi, G0, G1 = Ph @ Ph, Gh, Ph @ Gh
        eAh_b = Ph @ B if delay_sensitivity else None
        return SampledSystem(Phi=Phi, Gamma0=G0, Gamma1=G1, C=C, D=D, shift=shift, frac=frac,
                             dt=dt, dPhi=dPhi, dGamma0=dG0, dGamma1=dG1, dC=dCo, dD=dDo,
                             dGamma0_dtau=None if eAh_b is None else -eAh_b)
    dGam: np.ndarray | None = None
    if derivs is not None:
        Phi, Gam, dPhi, dGam = zoh_sensitivities(A, B, derivs[0], derivs[1], dt)
    else:
        Phi, Gam = zoh(A, B, dt)
    if not np.any(frac > 0):
        G0, G1 = Gam, np.zeros_like(Gam)
        dG0 = dGam
        dG1 = None if dGam is None else np.zeros_like(dGam)
        eAh_b = Phi @ B if delay_sensitivity else None           # h = dt: e^{A dt} b_j
    else:
        h = (1.0 - frac) * dt                                    # (b, m)
        # one (n+1)-square block per (set, input): [[A, b_j], [0, 0]] h_j
        Mx = np.zeros((b, m, n + 1, n + 1))
        Mx[:, :, :n, :n] = A[:, None] * h[:, :, None, None]
        Mx[:, :, :n, n] = np.swapaxes(B, 1, 2) * h[:, :, None]
        E = expm_batch(Mx)
        G0 = np.swapaxes(E[:, :, :n, n], 1, 2)                   # (b, n, m)
        G1 = Gam - G0
        eAh_b = np.swapaxes(np.einsum("bjik,bkj->bji", E[:, :, :n, :n], B), 1, 2) \
            if delay_sensitivity else None
        if derivs is not None and dGam is not None:              # both or neither (above)
            dA_, dB_ = derivs[0], derivs[1]
            kk = dA_.shape[1]
            Ms = np.zeros((b, kk, m, 2 * n + 1, 2 * n + 1))
            hh = h[:, None, :, None, None]
            Ms[:, :, :, :n, :n] = A[:, None, None] * hh
            Ms[:, :, :, n:2 * n, n:2 * n] = A[:, None, None] * hh
            Ms[:, :, :, n:2 * n, :n] = dA_[:, :, None] * hh
            Ms[:, :, :, :n, 2 * n] = np.swapaxes(B, 1, 2)[:, None] * h[:, None, :, None]
            Ms[:, :, :, n:2 * n, 2 * n] = np.swapaxes(dB_, 2, 3) * h[:, None, :, None]
            Es = expm_batch(Ms)
            dG0 = np.swapaxes(Es[:, :, :, n:2 * n, 2 * n], 2, 3)   # (b, k, n, m)
            dG1 = dGam - dG0
    return SampledSystem(Phi=Phi, Gamma0=G0, Gamma1=G1, C=C, D=D, shift=shift, frac=frac, dt=dt,
                         dPhi=dPhi, dGamma0=dG0, dGamma1=dG1, dC=dCo, dD=dDo,
                         dGamma0_dtau=None if eAh_b is None else -eAh_b)


# ---------------------------------------------------------------------------------------------
# simulation
# ---------------------------------------------------------------------------------------------


class Simulation:
    """Outputs, states and (optionally) exact output sensitivities of a sampled system.

    Attributes
    ----------
    y
        ``(b, N, p)`` outputs.
    x
        ``(b, N, n)`` states (the modal route forms them on first access: an ``O(N n^2)``
        product the outputs and sensitivities do not need).
    dy_dtheta
        ``(b, N, p, k)``: :math:`\\partial y/\\partial\\theta` (``None`` unless requested).
    dy_dx0
        ``(b, N, p, n)``: :math:`\\partial y_n/\\partial x_0 = C\\Phi^n` (or ``None``).
    dy_ddelay
        ``(b, N, p, m)``: :math:`\\partial y/\\partial\\tau_j` (or ``None``).
    """

    def __init__(self, y: np.ndarray, x: np.ndarray | Callable[[], np.ndarray],
                 dy_dtheta: np.ndarray | None = None, dy_dx0: np.ndarray | None = None,
                 dy_ddelay: np.ndarray | None = None) -> None:
        self.y = y
        self._x = x
        self.dy_dtheta = dy_dtheta
        self.dy_dx0 = dy_dx0
        self.dy_ddelay = dy_ddelay

    @property
    def x(self) -> np.ndarray:
        if callable(self._x):
            self._x = self._x()
        return self._x

    def __repr__(self) -> str:
        return f"Simulation(y={self.y.shape})"


@dataclass(frozen=True)
class HeldInputs:
    """The input samples each term of a sampled system reads, precomputed for one record.

    ``u0[n] = u[n - k]``, ``u1[n] = u[n - k - 1]`` and ``uf[n]`` (the feed-through's sample,
    ``u[n - k - (f > 0)]``), each ``(b, N, m)``, for the shifts ``k`` and fractions ``f`` they
    were made for (:func:`held_inputs`). Pass one to :func:`simulate` or
    :func:`simulate_sensitivities` instead of ``u`` when the same record is simulated many times
    with the same delays (an estimator's iterations): the gathers are done once.
    """

    u0: np.ndarray
    u1: np.ndarray
    uf: np.ndarray
    shift: np.ndarray
    fractional: np.ndarray

    def matches(self, sys: SampledSystem) -> bool:
        return (self.shift.shape == sys.shift.shape and np.array_equal(self.shift, sys.shift)
                and np.array_equal(self.fractional, sys.frac > 0))


def held_inputs(u: np.ndarray, shift: np.ndarray, frac: np.ndarray,
                periodic: bool = False) -> HeldInputs:
    """Precompute the shifted input sequences of a record (see :class:`HeldInputs`).

    Parameters
    ----------
    u
        ``(N, m)`` or ``(b, N, m)``.
    shift, frac
        ``(b, m)`` (or ``(m,)``) whole-sample shifts and fractions, e.g. ``sys.shift, sys.frac``.
    periodic
        The input repeats with period ``N`` (the shifts wrap around, :func:`shift_inputs`).
    """
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    shift = np.atleast_2d(np.asarray(shift, dtype=int))
    fr = np.atleast_2d(np.asarray(frac, dtype=float)) > 0
    return HeldInputs(shift_inputs(u, shift, periodic), shift_inputs(u, shift + 1, periodic),
                      shift_inputs(u, shift + fr, periodic), shift.copy(), fr)


def _drive_inputs(sys: SampledSystem, u):
    if isinstance(u, HeldInputs):
        if not u.matches(sys):
            raise InputError("the precomputed inputs were made for other delays", field="u",
                             fix="call held_inputs(u, sys.shift, sys.frac) for this system")
        return u.u0, u.u1, u.uf
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    m = sys.Gamma0.shape[-1]
    if u.shape[-1] != m:
        raise InputError(f"inputs have {u.shape[-1]} channel(s), the system {m}", field="u",
                         fix="pass (N, m) or (b, N, m) input samples")
    h = held_inputs(u, sys.shift, sys.frac)
    return h.u0, h.u1, h.uf


def simulate(sys: SampledSystem, u: np.ndarray | HeldInputs, x0: np.ndarray | None = None, *,
             w: np.ndarray | None = None, x0_sensitivity: bool = False) -> Simulation:
    """Simulate a batch of sampled systems (no parameter sensitivities).

    Parameters
    ----------
    sys
        From :func:`sample`.
    u
        Input samples ``(N, m)`` (shared) or ``(b, N, m)``.
    x0
        Initial states ``(n,)`` or ``(b, n)``; default zero.
    w
        Optional additive state disturbance ``(N, n)`` or ``(b, N, n)``:
        :math:`x_{n+1} = \\Phi x_n + \\ldots + w_n` (discrete process noise).
    x0_sensitivity
        Also :math:`\\partial y_n/\\partial x_0 = C\\Phi^n` (``dy_dx0``: the free responses, which
        enter an initial-state fit linearly).

    Returns
    -------
    Simulation
        ``y`` and ``x`` (and ``dy_dx0``).
    """
    u0, u1, uf = _drive_inputs(sys, u)
    b, n = sys.Phi.shape[0], sys.Phi.shape[-1]
    x0b = None if x0 is None else _bcast(x0, (b, n))
    wb = None if w is None else _bcast(w, (b, u0.shape[1], n))
    if sys.modal is not None:
        r = modal_response(sys.modal, sys.C, sys.D, u0, u1, uf, x0b, w=wb,
                           x0_sensitivity=x0_sensitivity)
        return Simulation(y=r["y"], x=r["states"], dy_dx0=r.get("dy_dx0"))
    d = u0 @ np.swapaxes(sys.Gamma0, 1, 2) + u1 @ np.swapaxes(sys.Gamma1, 1, 2)
    if wb is not None:
        d = d + wb
    x = linear_recurrence(sys.Phi, d[:, None], None if x0b is None else x0b[:, None])[:, 0]
    y = x @ np.swapaxes(sys.C, 1, 2) + uf @ np.swapaxes(sys.D, 1, 2)
    out = Simulation(y=y, x=x)
    if x0_sensitivity:
        out.dy_dx0 = _markov(sys, x.shape[1])
    return out


def _markov(sys: SampledSystem, N: int) -> np.ndarray:
    """``C Phi^t``, ``(b, N, p, n)``, from the transposed recursion ``r_{t+1} = Phi^T r_t``."""
    b, n = sys.Phi.shape[0], sys.Phi.shape[-1]
    p = sys.C.shape[1]
    h = linear_recurrence(np.swapaxes(sys.Phi, 1, 2), np.zeros((b, p, N, n)), sys.C)
    return np.swapaxes(h, 1, 2)


def simulate_sensitivities(sys: SampledSystem, u: np.ndarray | HeldInputs,
                           x0: np.ndarray | None = None, *,
                           x0_sensitivity: bool = True, delay_sensitivity: bool = False
                           ) -> Simulation:
    r"""Simulate and differentiate exactly: outputs and :math:`\partial y/\partial\theta`,
    :math:`\partial y/\partial x_0` and :math:`\partial y/\partial\tau`.

    After the state, every sensitivity column runs through one more :func:`linear_recurrence`:
    ``k`` parameter columns (drive :math:`\Phi' x_n + \Gamma_0' u_{n-k} + \Gamma_1'
    u_{n-k-1}`), ``m`` delay columns (drive :math:`(u_{n-k-1} - u_{n-k})\,e^{Ah}b_j`) and, when
    there are at least as many outputs as states, ``n`` initial-state columns (start
    :math:`e_i`, no drive); with fewer outputs than states :math:`\partial y_n/\partial x_0 =
    C\Phi^n` comes from the transposed recursion :math:`r_{t+1} = \Phi^T r_t`, :math:`r_0 =
    C^T` (``p`` columns instead of ``n``). Small systems (:math:`n(1+k) \le 24`) run the state
    and its parameter sensitivities as one block lower-triangular system
    :math:`[[\Phi, 0], [\Phi'_i, \Phi]]` instead (one recursion: fewer numpy calls, the same
    numbers to rounding; both routes are tested).

    Parameters
    ----------
    sys
        From :func:`sample` with parameter derivatives (and ``delay_sensitivity=True`` for
        delay columns).
    u, x0
        As :func:`simulate`.
    x0_sensitivity, delay_sensitivity
        Which extra columns to compute.

    Returns
    -------
    Simulation
        Every field filled as requested.
    """
    if not sys.has_derivatives:
        raise InputError("the sampled system carries no parameter derivatives", field="sys",
                         fix="call sample(..., dA=, dB=, dC=, dD=)")
    if delay_sensitivity and not sys.has_delay_derivatives:
        raise InputError("the sampled system carries no delay derivatives", field="sys",
                         fix="call sample(..., delay_sensitivity=True)")
    if sys.modal is not None:
        u0, u1, uf = _drive_inputs(sys, u)
        b, n = sys.Phi.shape[0], sys.Phi.shape[-1]
        r = modal_response(sys.modal, sys.C, sys.D, u0, u1, uf,
                           None if x0 is None else _bcast(x0, (b, n)), dC=sys.dC, dD=sys.dD,
                           sensitivities=True, x0_sensitivity=x0_sensitivity,
                           delay_sensitivity=delay_sensitivity)
        return Simulation(y=r["y"], x=r["states"], dy_dtheta=r["dy_dtheta"],
                          dy_dx0=r.get("dy_dx0"), dy_ddelay=r.get("dy_ddelay"))
    # sample() fills the five parameter derivatives together (has_derivatives checked above)
    assert sys.dPhi is not None and sys.dGamma0 is not None and sys.dGamma1 is not None
    assert sys.dC is not None and sys.dD is not None
    u0, u1, uf = _drive_inputs(sys, u)
    b, n = sys.Phi.shape[0], sys.Phi.shape[-1]
    m = u0.shape[-1]
    k = sys.n_parameters
    G0T, G1T = np.swapaxes(sys.Gamma0, 1, 2), np.swapaxes(sys.Gamma1, 1, 2)
    d = u0 @ G0T + u1 @ G1T
    x0b = np.zeros((b, n)) if x0 is None else _bcast(x0, (b, n))
    if n * (1 + k) <= _AUGMENT_MAX:
        return _sensitivities_augmented(sys, u0, u1, uf, d, x0b, x0_sensitivity, delay_sensitivity)
    x = linear_recurrence(sys.Phi, d[:, None], x0b[:, None])[:, 0]          # (b, N, n)
    N = x.shape[1]
    CT = np.swapaxes(sys.C, 1, 2)
    # drives of the parameter and delay columns: (b, c, N, n) as batched matrix products
    cols = [x[:, None] @ np.swapaxes(sys.dPhi, 2, 3) + u0[:, None] @ np.swapaxes(sys.dGamma0, 2, 3)
            + u1[:, None] @ np.swapaxes(sys.dGamma1, 2, 3)]
    if delay_sensitivity:
        g = sys.dGamma0_dtau                                                  # (b, n, m)
        assert g is not None                                                  # checked above
        cols.append(np.swapaxes(u0 - u1, 1, 2)[..., None] * np.swapaxes(g, 1, 2)[:, :, None, :])
    p = sys.C.shape[1]
    direct_x0 = x0_sensitivity and p >= n      # else Markov rows C Phi^t: p columns, not n
    starts = None
    if direct_x0:
        cols.append(np.zeros((b, n, N, n)))
        starts = np.zeros((b, sum(c.shape[1] for c in cols), n))
        starts[:, -n:] = np.eye(n)
    dd = np.concatenate(cols, axis=1) if len(cols) > 1 else cols[0]
    dy = linear_recurrence(sys.Phi, dd, starts) @ CT[:, None]                  # (b, c, N, p)
    dy_th = dy[:, :k] + x[:, None] @ np.swapaxes(sys.dC, 2, 3) + uf[:, None] @ np.swapaxes(sys.dD, 2, 3)
    y = x @ CT + uf @ np.swapaxes(sys.D, 1, 2)
    out = Simulation(y=y, x=x, dy_dtheta=np.moveaxis(dy_th, 1, -1))
    if delay_sensitivity:
        out.dy_ddelay = np.moveaxis(dy[:, k:k + m], 1, -1)
    if direct_x0:
        out.dy_dx0 = np.moveaxis(dy[:, -n:], 1, -1)
    elif x0_sensitivity:
        out.dy_dx0 = _markov(sys, N)                                          # (b, N, p, n)
    return out


#: state dimension n (1 + k) up to which the state and its sensitivities run as one augmented
#: system (one recursion instead of two: fewer numpy calls for small models; larger systems use
#: the cheaper separate recursions)
_AUGMENT_MAX = 24


def _sensitivities_augmented(sys: SampledSystem, u0, u1, uf, d, x0b, x0_sensitivity: bool,
                             delay_sensitivity: bool) -> Simulation:
    r""":func:`simulate_sensitivities` through the block lower-triangular augmented recursion
    :math:`[x; x'_1..x'_k]_{n+1} = [[\Phi, 0], [\Phi'_i, \Phi]] [x; x']_n + [d; d'_i]`, with the
    initial-state and delay columns as further columns of the same recursion (their
    sensitivity rows are not used)."""
    # checked by simulate_sensitivities, the only caller
    assert sys.dPhi is not None and sys.dGamma0 is not None and sys.dGamma1 is not None
    assert sys.dC is not None and sys.dD is not None
    b, n = sys.Phi.shape[0], sys.Phi.shape[-1]
    m = u0.shape[-1]
    k = sys.n_parameters
    N = u0.shape[1]
    na = n * (1 + k)
    Pa = np.zeros((b, na, na))
    for i in range(1 + k):
        Pa[:, i * n:(i + 1) * n, i * n:(i + 1) * n] = sys.Phi
    if k:
        Pa[:, n:, :n] = sys.dPhi.reshape(b, k * n, n)
    da = np.zeros((b, N, na))
    da[:, :, :n] = d
    if k:
        dd = (u0[:, None] @ np.swapaxes(sys.dGamma0, 2, 3)
              + u1[:, None] @ np.swapaxes(sys.dGamma1, 2, 3))                  # (b, k, N, n)
        da[:, :, n:] = np.moveaxis(dd, 1, 2).reshape(b, N, k * n)
    cols = [da[:, None]]
    starts = [np.concatenate([x0b, np.zeros((b, k * n))], axis=1)[:, None]]
    if x0_sensitivity:
        cols.append(np.zeros((b, n, N, na)))
        st = np.zeros((b, n, na))
        st[:, :, :n] = np.eye(n)
        starts.append(st)
    if delay_sensitivity:
        assert sys.dGamma0_dtau is not None
        g = np.swapaxes(sys.dGamma0_dtau, 1, 2)                               # (b, m, n)
        dc = np.zeros((b, m, N, na))
        dc[..., :n] = np.swapaxes(u0 - u1, 1, 2)[..., None] * g[:, :, None, :]
        cols.append(dc)
        starts.append(np.zeros((b, m, na)))
    z = linear_recurrence(Pa, np.concatenate(cols, axis=1), np.concatenate(starts, axis=1))
    CT = np.swapaxes(sys.C, 1, 2)
    x = z[:, 0, :, :n]
    y = x @ CT + uf @ np.swapaxes(sys.D, 1, 2)
    dx = np.moveaxis(z[:, 0, :, n:].reshape(b, N, k, n), 2, 1)                # (b, k, N, n)
    dy_th = (dx @ CT[:, None] + x[:, None] @ np.swapaxes(sys.dC, 2, 3)
             + uf[:, None] @ np.swapaxes(sys.dD, 2, 3))
    out = Simulation(y=y, x=x, dy_dtheta=np.moveaxis(dy_th, 1, -1))
    pos = 1
    if x0_sensitivity:
        out.dy_dx0 = np.moveaxis(z[:, pos:pos + n, :, :n] @ CT[:, None], 1, -1)
        pos += n
    if delay_sensitivity:
        out.dy_ddelay = np.moveaxis(z[:, pos:pos + m, :, :n] @ CT[:, None], 1, -1)
    return out
