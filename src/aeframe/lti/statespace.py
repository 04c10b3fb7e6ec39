"""The :class:`StateSpace` container and the plain (unbatched-engine) frequency response.

Generic LTI numerics: no aircraft knowledge, no imports from the rest of aeframe."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class StateSpace:
    """Continuous-time LTI system ``x' = A x + B u, y = C x + D u`` (arrays may carry batch axes).

    Shapes are checked on construction (``A`` square ``(..., n, n)``, ``B`` ``(..., n, m)``,
    ``C`` ``(..., p, n)``, ``D`` ``(..., p, m)``). Names default to generic ``x1.., u1.., y1..``
    and units to ``""``: channel names belong to whoever builds the system (an aircraft model
    passes its own).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)
    output_units: list[str] = field(default_factory=list)
    input_units: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        A, B, C, D = (np.asarray(getattr(self, m)) for m in "ABCD")
        if A.ndim < 2 or B.ndim < 2 or C.ndim < 2 or D.ndim < 2:
            raise ValueError("StateSpace: A, B, C, D must be at least 2-D arrays "
                             f"(got ndim {A.ndim}, {B.ndim}, {C.ndim}, {D.ndim})")
        n, m, p = A.shape[-1], B.shape[-1], C.shape[-2]
        if A.shape[-2] != n or B.shape[-2] != n or C.shape[-1] != n or D.shape[-2:] != (p, m):
            raise ValueError(f"StateSpace: inconsistent shapes A{A.shape} B{B.shape} C{C.shape} "
                             f"D{D.shape}; need A (n,n), B (n,m), C (p,n), D (p,m)")
        for attr, k, stem in (("state_names", n, "x"), ("input_names", m, "u"),
                              ("output_names", p, "y")):
            names = list(getattr(self, attr))
            if not names:
                names = [f"{stem}{i + 1}" for i in range(k)]
            elif len(names) != k:
                raise ValueError(f"StateSpace: {attr} has {len(names)} names for {k} channels")
            setattr(self, attr, names)
        for attr, k in (("output_units", p), ("input_units", m)):
            units = list(getattr(self, attr)) or [""] * k
            if len(units) != k:
                raise ValueError(f"StateSpace: {attr} has {len(units)} entries for {k} channels")
            setattr(self, attr, units)

    @property
    def n_states(self) -> int:
        return self.A.shape[-1]

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A`` (rad/s)."""
        return np.linalg.eigvals(self.A)

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """``H(j omega)``, shape ``(..., n_freq, n_out, n_in)``."""
        return freqresp(self.A, self.B, self.C, self.D, omega)


def _check_omega(omega) -> np.ndarray:
    w = np.asarray(omega, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"omega must be a non-empty 1-D array of frequencies in rad/s, got shape "
                         f"{w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("omega contains NaN or inf; pass finite frequencies in rad/s")
    return w


def freqresp(A, B, C, D, omega) -> np.ndarray:
    """General frequency response ``C (j omega I - A)^{-1} B + D`` for all frequencies at once.

    ``A`` may carry leading batch axes; the result has shape ``(..., n_freq, n_out, n_in)``.
    """
    w = _check_omega(omega)
    A, B, C, D = (np.asarray(x) for x in (A, B, C, D))
    n = A.shape[-1]
    M = 1j * w[:, None, None] * np.eye(n) - A[..., None, :, :]
    X = np.linalg.solve(M, np.broadcast_to(B[..., None, :, :], M.shape[:-1] + B.shape[-1:]))
    return C[..., None, :, :] @ X + D[..., None, :, :]

