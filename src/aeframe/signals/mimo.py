r"""Frequency responses of several inputs at once, each point with its uncertainty.

Two estimators, one result type (:class:`MimoResponse`: frequencies, ``H`` of shape
``(n_freq, n_out, n_in)``, the standard deviation of every point, coherences, and the complex
covariance of the errors of all outputs at each frequency and input -- turbulence drives every
output at once -- from the same noise bins or residual spectra: :mod:`.mimo_noise`).

Orthogonal multisines (:func:`oms_response`)
--------------------------------------------
When each input excites its own harmonics of the record (orthogonal multisines,
:mod:`aeframe.signals.oms`), the output at input :math:`j`'s harmonic :math:`\omega_k` comes from
input :math:`j` alone, so

.. math::

    \hat H_{\cdot j}(\omega_k) = Y(\omega_k) / U_j(\omega_k),\qquad \omega_k \in \Omega_j ,

from the record's discrete Fourier transform (exact bins: the record must hold whole periods of
the design, in periodic steady state -- a transient leaks into every bin and shows up as noise).
At the harmonics *no* input excites the output is noise alone; its power averaged over the
``n_noise`` such bins nearest to :math:`\omega_k`, :math:`\hat\sigma_Y^2(\omega_k)`, gives the
standard deviation :math:`\hat\sigma_Y/|U_j|` of the point (complex noise,
:math:`E|\hat H - H|^2 = \sigma^2`) and the coherence
:math:`\hat\gamma^2 = 1 - \hat\sigma_Y^2/|Y|^2` (clipped to [0, 1]), the plug-in estimate of
the closed form :math:`|HU|^2/(|HU|^2 + \sigma_Y^2)`: from one record, without averaging, it
scatters point to point and is biased low at low signal-to-noise ratios (its mean is about 0.62
where the closed form is 0.75, 0.89 where it is 0.91). With Gaussian
noise :math:`|\hat H - H|^2/\mathrm{std}^2` follows an :math:`F(2, 2 n_{noise})` distribution:
:meth:`MimoResponse.confidence_radius` uses it.

Each input's response is known only at its own harmonics; the common grid (by default the union
of every input's harmonics over the range all of them cover) is reached by **linear
interpolation** of the real and imaginary parts between neighbouring harmonics of the same input,
with the variance :math:`(1-a)^2\sigma_i^2 + a^2\sigma_{i+1}^2` of independent bins. The
interpolation error is *not* in the uncertainty: it is small only where the response changes
little over one input's harmonic spacing (``m`` times the record's fundamental) -- smooth
responses, or lightly damped modes resolved by many harmonics. Fit the models to the responses at
each input's own harmonics (:attr:`MimoResponse.own`) where that matters.

Correlated inputs: conditioned spectra (:func:`spectral_response`)
-------------------------------------------------------------------
For inputs that overlap in frequency (simultaneous doublets, surfaces moved by a feedback loop),
Welch-averaged spectral matrices :math:`G_{xx}` (``m x m``), :math:`G_{xy}` (``m x p``),
:math:`G_{yy}` give the multiple-input solution (Bendat & Piersol, *Random Data*, 4th ed., Ch. 7)

.. math::

    H^T = G_{xx}^{-1} G_{xy},

solved for every frequency at once (``numpy.linalg.solve`` on the stacked matrices), the
**multiple coherence** :math:`\gamma^2_{y:x} = G_{yx}G_{xx}^{-1}G_{xy}/G_{yy}` and the
**partial coherence** of input :math:`i` with output :math:`y` given the other inputs,
:math:`|P_{iy}|^2/(P_{ii}P_{yy})` with :math:`P` the inverse of the spectral matrix of
:math:`(x_1..x_m, y)` -- the coherence of the conditioned spectra
:math:`G_{iy\cdot}, G_{ii\cdot}, G_{yy\cdot}` (the residual spectra after removing the other inputs
by least squares). The random error of each element is the least-squares one over the averages,

.. math::

    \mathrm{std}^2(\hat H_{yi}) = \frac{\hat G_{nn}\,(G_{xx}^{-1})_{ii}}{n - m},\qquad
    \hat G_{nn} = (1 - \gamma^2_{y:x})\,G_{yy},

which is Bendat & Piersol's random-error formula for multiple-input gain factors written for a
complex standard deviation: relative to :math:`|\hat H_{yi}|` it equals
:math:`\sqrt{(1-\gamma^2_{y:x}) / (\gamma^2_{i y\cdot}\,(n - m))}`, where
:math:`\gamma^2_{iy\cdot} = |G_{iy\cdot}|^2/(G_{ii\cdot}G_{yy})` is the coherence between the
conditioned input and the output (twice the variance of the gain estimate :math:`\epsilon^2
|H|^2`, because half of the complex error is in phase). :math:`n` is the equivalent number of
independent averages of the overlapped, windowed segments (Welch 1967: the segments' periodogram
correlation :math:`\rho(l) = |\sum w_t w_{t+lS}|^2/(\sum w^2)^2` at lags :math:`l` of the step
:math:`S`); with one input and no overlap the formula is the familiar
:math:`|H|\sqrt{(1-\gamma^2)/(\gamma^2 n_d)}` of :func:`aeframe.signals.fourier.h1_estimate`
(with :math:`n_d - 1`). :math:`|\hat H - H|^2/\mathrm{std}^2` is approximately :math:`F(2, 2(n - m))`
distributed (Goodman 1965). Leakage bias of the windowed segments near lightly damped modes is not
in the uncertainty: segments must resolve the modes (``nperseg * dt`` several times the modes'
decay time :math:`1/(\zeta\omega)`).

Inputs held between samples (``input_hold="zoh-mid"`` / ``"zoh"``, aeframe's simulations) are
transformed by their hold's exact rule, the outputs by the plain sum, as in
:func:`aeframe.signals.fourier.time_to_frequency`; ``"none"`` transforms both by the plain sum
(the sampled-data response :math:`H_d(e^{j\omega\Delta t})` of a discrete-time system, and a
close approximation of :math:`H(j\omega)` for finely sampled measured signals).

Frequencies in rad/s, times in s.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import DataError, DataWarning, EstimationWarning, InputError
from .fourier import fourier_transform
from .mimo_noise import NoNoiseBinsError, _interp, equivalent_averages, shrink_to_diagonal

HOLDS = ("none", "zoh", "zoh-mid")


@dataclass
class MimoResponse:
    """Multi-input frequency responses with an uncertainty for every point (plain data).

    Attributes
    ----------
    omega
        Frequencies, rad/s, ``(n_freq,)``.
    response
        ``H``, ``(n_freq, n_out, n_in)``: output per unit input.
    std
        Standard deviation of each point as complex noise (:math:`E|\\hat H - H|^2 =
        \\mathrm{std}^2`), same shape.
    coherence
        ``(n_freq, n_out, n_in)``: for orthogonal multisines the coherence at each input's
        harmonics; for conditioned spectra the partial coherence of each input with each output
        given the other inputs.
    output_names, input_names
        Channel names.
    method
        ``"oms"`` or ``"spectral"``.
    dof
        Half the denominator degrees of freedom of :math:`|\\hat H - H|^2/\\mathrm{std}^2
        \\sim F(2, 2\\,\\mathrm{dof})`: noise bins per point (OMS), :math:`n - m` (spectral).
    multiple_coherence
        ``(n_freq, n_out)`` (spectral; ``None`` for OMS, where one input excites each harmonic
        and the coherence is that input's).
    ordinary_coherence
        ``(n_freq, n_out, n_in)`` pairwise coherence ignoring the other inputs (spectral; it is
        misleading for correlated inputs, kept for comparison).
    own
        OMS: per input, ``{"omega", "response" (n_j, n_out), "std", "coherence", "covariance"
        (n_j, n_out, n_out)}`` at its own harmonics (no interpolation).
    covariance
        ``(n_freq, n_in, n_out, n_out)``: per frequency and input column the complex covariance
        :math:`E[e e^H]` of the errors :math:`e = \\hat H_{\\cdot j} - H_{\\cdot j}` of all
        outputs (from the same noise bins or residual spectra as ``std``; its diagonal is
        ``std**2``). Sample covariances of ``dof`` vectors: see
        :func:`aeframe.signals.mimo_noise.shrink_to_diagonal` before inverting them.
    metadata
        Provenance: method details, record length, dropped frequencies.
    """

    omega: np.ndarray
    response: np.ndarray
    std: np.ndarray
    coherence: np.ndarray
    output_names: list[str]
    input_names: list[str]
    method: str
    dof: float
    multiple_coherence: np.ndarray | None = None
    ordinary_coherence: np.ndarray | None = None
    own: list[dict[str, np.ndarray]] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    covariance: np.ndarray | None = None

    def confidence_radius(self, level: float = 0.95) -> np.ndarray:
        r"""Radius of the ``level`` confidence disc around every point:
        :math:`\mathrm{std}\sqrt{F^{-1}_{2,\,2\,\mathrm{dof}}(\mathrm{level})}`."""
        from scipy.stats import f as f_dist

        if not 0 < level < 1:
            raise InputError(f"level must be in (0, 1), got {level}", field="level",
                             fix="e.g. level=0.95")
        return self.std * np.sqrt(f_dist.ppf(level, 2, 2 * float(self.dof)))

    def to_frequency_data(self, output_units: Sequence[str] | None = None,
                          input_units: Sequence[str] | None = None) -> Any:
        """The responses as :class:`~aeframe.core.data.FrequencyResponseData` (``noise_std`` the
        per-point std, floored at 1e-12 of the largest response so that noise-free points stay
        valid; coherences and the method in ``metadata``)."""
        from ..core.data import FrequencyResponseData

        floor = 1e-12 * max(float(np.max(np.abs(self.response))), 1e-300)
        meta = dict(self.metadata)
        meta.update({"transform": f"MIMO frequency response ({self.method})",
                     "coherence": self.coherence, "dof": self.dof})
        if self.multiple_coherence is not None:
            meta["multiple_coherence"] = self.multiple_coherence
        return FrequencyResponseData(self.omega, self.response, list(self.output_names),
                                     list(self.input_names),
                                     None if output_units is None else list(output_units),
                                     None if input_units is None else list(input_units),
                                     noise_std=np.maximum(self.std, floor), metadata=meta)


# ---------------------------------------------------------------------------------------------
# checks shared by both estimators
# ---------------------------------------------------------------------------------------------


def _record(u: Any, y: Any, dt: float, input_names: Sequence[str] | None,
            output_names: Sequence[str] | None, input_hold: str
            ) -> tuple[np.ndarray, np.ndarray, float, list[str], list[str]]:
    try:
        uu = np.asarray(u, dtype=float)
        yy = np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        raise InputError("inputs and outputs must be numeric arrays", field="u",
                         fix="pass u (N, m) and y (N, p) samples") from None
    uu = uu[:, None] if uu.ndim == 1 else uu
    yy = yy[:, None] if yy.ndim == 1 else yy
    if uu.ndim != 2 or yy.ndim != 2 or uu.shape[0] != yy.shape[0] or uu.shape[0] < 8:
        raise InputError(f"need u (N, m) and y (N, p) with the same N >= 8 samples, got shapes "
                         f"{uu.shape} and {yy.shape}", field="u",
                         fix="pass the samples of every channel along the first axis")
    if not (np.all(np.isfinite(uu)) and np.all(np.isfinite(yy))):
        raise DataError("the record contains NaN or inf", field="u",
                        fix="remove or repair the non-finite samples")
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be > 0 s, got {dt!r}", field="dt", fix="give the sample interval")
    if input_hold not in HOLDS:
        raise InputError(f"unknown input_hold {input_hold!r}", field="input_hold",
                         fix=f"use one of {HOLDS}")
    ins = [f"u{j + 1}" for j in range(uu.shape[1])] if input_names is None else list(input_names)
    outs = [f"y{k + 1}" for k in range(yy.shape[1])] if output_names is None else \
        list(output_names)
    if len(ins) != uu.shape[1] or len(outs) != yy.shape[1]:
        raise InputError(f"{len(ins)} input and {len(outs)} output names for {uu.shape[1]} "
                         f"input and {yy.shape[1]} output columns", field="input_names",
                         fix="name every column")
    return uu, yy, dt, ins, outs


def _hold_factor(w: np.ndarray, dt: float, input_hold: str) -> np.ndarray:
    """The input's transform per unit plain sum at ``w``: the hold's exact rule relative to
    ``dt * sum`` (1 for ``"none"``). A unit impulse has sum 1 at every frequency, so its
    transform by :func:`fourier_transform` is that rule (one place for the formulas)."""
    if input_hold == "none":
        return np.ones(w.size, complex)
    impulse = np.zeros(8)
    impulse[0] = 1.0
    return fourier_transform(impulse, dt, w, input_hold, "direct") / dt


# ---------------------------------------------------------------------------------------------
# (a) orthogonal multisines
# ---------------------------------------------------------------------------------------------


def oms_response(u: Any, y: Any, dt: float, frequencies: Any = None, *,
                 input_names: Sequence[str] | None = None,
                 output_names: Sequence[str] | None = None, input_hold: str = "none",
                 omega: Any = None, n_noise: int = 8, threshold: float = 1e-2,
                 leakage: float = 1e-2) -> MimoResponse:
    r"""Frequency responses from a record of orthogonal multisines (see the module docstring).

    Parameters
    ----------
    u, y
        Input ``(N, m)`` and output ``(N, p)`` samples: whole periods of the design, in steady
        state (drop the first period of a repeated design).
    dt
        Sample interval, s.
    frequencies
        Each input's excited frequencies, rad/s (one array per input), or the
        :class:`~aeframe.signals.oms.MultisineDesign` (its names then name the inputs). Default:
        detected, every bin where an input's transform exceeds ``threshold`` times its peak.
    input_names, output_names
        Channel names (default ``u1..``, ``y1..``).
    input_hold
        ``"none"``, ``"zoh"`` or ``"zoh-mid"`` (how the inputs were held; see the module).
    omega
        The common grid, rad/s; default the union of every input's harmonics inside the range
        all inputs cover (no extrapolation).
    n_noise
        Noise-only bins averaged for each point's noise level.
    threshold
        Relative magnitude above which a bin counts as excited (detection only).
    leakage
        Largest other-input magnitude, relative to the exciting input's, allowed at a harmonic;
        more means the inputs are not orthogonal on this record (feedback, records that are not
        whole periods).

    Returns
    -------
    MimoResponse

    Raises
    ------
    DataError
        Frequencies off the record's Fourier grid, inputs sharing harmonics or leaking into each
        other's, no noise-only bins, an input with fewer than 2 harmonics.
    """
    uu, yy, dt, ins, outs = _record(u, y, dt, input_names, output_names, input_hold)
    if frequencies is not None and hasattr(frequencies, "frequencies"):
        if input_names is None:
            ins = list(frequencies.names)
        frequencies = frequencies.frequencies
    n, m = uu.shape
    T = n * dt
    U = np.fft.rfft(uu, axis=0) * dt
    Y = np.fft.rfft(yy, axis=0) * dt
    nb = U.shape[0]
    usable = np.arange(1, nb - (1 if n % 2 == 0 else 0))          # no DC, no Nyquist bin
    bins = _excited_bins(U, usable, frequencies, ins, T, threshold)
    owner = np.full(nb, -1)
    for j in range(m):
        clash = bins[j][owner[bins[j]] >= 0]
        if clash.size:
            i = int(owner[clash[0]])
            raise DataError(
                f"inputs '{ins[i]}' and '{ins[j]}' both excite {clash.size} frequency(ies) "
                f"(first {2 * np.pi * clash[0] / T:.4g} rad/s): not orthogonal multisines",
                field="u", fix="use spectral_response (conditioned spectra) for correlated "
                                "inputs, or design disjoint harmonics")
        owner[bins[j]] = j
    excited = np.flatnonzero(owner >= 0)
    # orthogonality on this record: at input j's harmonics every other input must be ~0
    for j in range(m):
        others = np.abs(np.delete(U[bins[j]], j, axis=1))
        if others.size and np.max(others / np.abs(U[bins[j], j])[:, None]) > leakage:
            raise DataError(
                f"other inputs carry up to {np.max(others / np.abs(U[bins[j], j])[:, None]):.2g}"
                f" of '{ins[j]}''s amplitude at its harmonics: the inputs are not orthogonal on "
                "this record", field="u",
                fix="analyse whole periods in steady state, or use spectral_response for "
                    "inputs coupled by feedback")
    # noise-only bins near the band (any transient or nonlinearity shows up in them too)
    lo, hi = excited[0], excited[-1]
    noise = usable[(owner[usable] < 0) & (usable >= lo - n_noise) & (usable <= hi + n_noise)]
    if noise.size < 2:
        raise NoNoiseBinsError(
            "no noise-only frequencies near the band: every bin is excited, so the noise "
            "cannot be measured", field="u",
            fix="record two or more periods of the design, or design it with noise_every "
                "(harmonics left to no input)")
    L = int(min(max(2, n_noise), noise.size))
    # the L noise bins nearest to every excited bin: a window of 2L candidates, the L closest
    pos = np.searchsorted(noise, excited)
    cand = np.clip(pos[:, None] + np.arange(-L, L)[None, :], 0, noise.size - 1)
    dist = np.abs(noise[cand] - excited[:, None]) + 1e-3 * np.arange(2 * L)   # ties: stable
    dist = np.where(np.diff(cand, axis=1, prepend=-1) == 0, np.inf, dist)      # clipped repeats
    near = np.take_along_axis(cand, np.argsort(dist, axis=1)[:, :L], axis=1)
    Yn = Y[noise[near]]                                                           # (E, L, p)
    s2 = np.mean(np.abs(Yn) ** 2, axis=1)                                       # (E, p)
    s2_of = np.zeros((nb, yy.shape[1]))
    s2_of[excited] = s2
    c2_of = np.zeros((nb, yy.shape[1], yy.shape[1]), complex)    # cross-spectra E[N N^H]
    c2 = np.einsum("elp,elq->epq", Yn, Yn.conj()) / L
    c2[:, np.arange(s2.shape[1]), np.arange(s2.shape[1])] = s2                  # = s2 exactly
    c2_of[excited] = c2
    w_bins = 2 * np.pi * np.arange(nb) / T
    own = []
    for j in range(m):
        k = bins[j]
        Uj = U[k, j] * _hold_factor(w_bins[k], dt, input_hold)
        Hj = Y[k] / Uj[:, None]
        var = s2_of[k] / np.abs(Uj)[:, None] ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            coh = np.clip(1 - s2_of[k] / np.abs(Y[k]) ** 2, 0.0, 1.0)
        coh = np.where(np.isfinite(coh), coh, 0.0)
        own.append({"omega": w_bins[k], "response": Hj, "std": np.sqrt(var), "coherence": coh,
                    "covariance": c2_of[k] / np.abs(Uj)[:, None, None] ** 2})
    grid = _common_grid(omega, w_bins[excited], own)
    p = yy.shape[1]
    H = np.empty((grid.size, p, m), complex)
    var_g = np.empty((grid.size, p, m))
    coh_g = np.empty((grid.size, p, m))
    cov_g = np.empty((grid.size, m, p, p), complex)
    for j, o in enumerate(own):
        H[:, :, j], var_g[:, :, j], coh_g[:, :, j] = _interp(o["omega"], grid, o["response"],
                                                             o["std"] ** 2, o["coherence"])
        cov_g[:, j] = _interp(o["omega"], grid, o["response"], o["covariance"],
                              o["coherence"])[1]
    cov_g[:, :, np.arange(p), np.arange(p)] = np.transpose(var_g, (0, 2, 1))
    return MimoResponse(grid, H, np.sqrt(var_g), coh_g, outs, ins, "oms", float(L),
                        own=own, covariance=cov_g, metadata={"record_length": T, "n_samples": n,
                                           "sample_time": dt, "input_hold": input_hold,
                                           "n_noise_bins": int(noise.size),
                                           "interpolation": "linear in re/im between each "
                                           "input's own harmonics"})


def _excited_bins(U: np.ndarray, usable: np.ndarray, frequencies: Any, ins: Sequence[str],
                  T: float, threshold: float) -> list[np.ndarray]:
    """Each input's excited Fourier bins: detected above ``threshold`` of its peak, or the given
    frequencies (checked to lie on the record's grid); at least two per input."""
    m = U.shape[1]
    if frequencies is None:
        mag = np.abs(U[usable])
        bins = [usable[mag[:, j] > threshold * mag[:, j].max()] if mag[:, j].max() > 0 else
                usable[:0] for j in range(m)]
    else:
        fl = list(frequencies)
        if len(fl) != m:
            raise InputError(f"{len(fl)} frequency sets for {m} inputs", field="frequencies",
                             fix="give one array of excited frequencies per input")
        bins = []
        for j, wj in enumerate(fl):
            kf = np.atleast_1d(np.asarray(wj, dtype=float)) * T / (2 * np.pi)
            k = np.round(kf).astype(int)
            if np.any(np.abs(kf - k) > 1e-6 * np.maximum(1, kf)) or np.any(k < 1) or \
                    np.any(k > usable[-1]):
                raise DataError(
                    f"excited frequencies of '{ins[j]}' are not on the record's Fourier grid "
                    f"2*pi*k/T (T = {T:g} s) below Nyquist", field="frequencies",
                    fix="analyse whole periods of the design (N * dt a multiple of its period)")
            bins.append(np.unique(k))
    for j in range(m):
        if bins[j].size < 2:
            raise DataError(f"input '{ins[j]}' excites {bins[j].size} frequency(ies) of this "
                            "record", field="u", fix="record an input with several harmonics "
                            "per effector (orthogonal multisines)")
    return bins


def _common_grid(omega: Any, w_excited: np.ndarray, own: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """The grid the inputs' responses are interpolated to: the excited frequencies inside the
    range every input covers (default), or ``omega`` checked to lie inside it."""
    lo_w = max(o["omega"][0] for o in own)
    hi_w = min(o["omega"][-1] for o in own)
    if omega is None:
        grid = w_excited
        grid = grid[(grid >= lo_w * (1 - 1e-12)) & (grid <= hi_w * (1 + 1e-12))]
    else:
        grid = np.atleast_1d(np.asarray(omega, dtype=float))
        if grid.ndim != 1 or grid.size < 1 or np.any(np.diff(grid) <= 0):
            raise InputError("omega must be a strictly increasing 1-D grid", field="omega",
                             fix="e.g. numpy.linspace(1, 20, 50)")
        if grid[0] < lo_w * (1 - 1e-12) or grid[-1] > hi_w * (1 + 1e-12):
            raise InputError(f"omega reaches outside {lo_w:.4g}-{hi_w:.4g} rad/s, the range "
                             "every input's harmonics cover (no extrapolation)", field="omega",
                             fix=f"keep the grid inside [{lo_w:.4g}, {hi_w:.4g}] rad/s")
    if grid.size < 2:
        raise DataError("the inputs' harmonics share less than two frequencies of range",
                        field="frequencies", fix="give the inputs overlapping bands")
    return grid


# ---------------------------------------------------------------------------------------------
# (b) conditioned spectra
# ---------------------------------------------------------------------------------------------


def spectral_response(u: Any, y: Any, dt: float, *, input_names: Sequence[str] | None = None,
                      output_names: Sequence[str] | None = None, nperseg: int | None = None,
                      noverlap: int | None = None, window: str = "hann",
                      input_hold: str = "none", band: tuple[float, float] | None = None,
                      max_condition: float = 1e10) -> MimoResponse:
    r"""Multiple-input frequency responses by conditioned spectra (see the module docstring).

    Parameters
    ----------
    u, y
        Input ``(N, m)`` and output ``(N, p)`` samples.
    dt
        Sample interval, s.
    input_names, output_names
        Channel names.
    nperseg, noverlap, window
        Welch segments: length (default ``N // 8``), overlap (default half), window name
        (``scipy.signal.get_window``); each segment's mean is removed.
    input_hold
        ``"none"``, ``"zoh"`` or ``"zoh-mid"``.
    band
        Keep frequencies in ``(low, high)`` rad/s (default every one above 0).
    max_condition
        Frequencies where the input spectral matrix's condition number exceeds this are dropped
        (warned): there the inputs are collinear and their responses cannot be separated.

    Returns
    -------
    MimoResponse
        With ``multiple_coherence`` (n_freq, n_out), ``coherence`` the partial coherences and
        ``ordinary_coherence``; ``metadata["spectra"]`` holds ``Gxx``, ``Gxy``, ``Gyy``
        (one-sided densities, ``scipy.signal.csd``'s convention ``Gxy = E[conj(X) Y]``).

    Raises
    ------
    DataError
        Fewer averages than inputs + 1, or inputs collinear at every frequency (named).
    """
    from scipy.signal import get_window

    uu, yy, dt, ins, outs = _record(u, y, dt, input_names, output_names, input_hold)
    n, m = uu.shape
    p = yy.shape[1]
    L = int(nperseg or max(16, n // 8))
    if not 8 <= L <= n:
        raise InputError(f"nperseg must be between 8 and the record length {n}, got {L}",
                         field="nperseg", fix="choose a shorter segment")
    ov = L // 2 if noverlap is None else int(noverlap)
    if not 0 <= ov < L:
        raise InputError(f"noverlap must be in [0, nperseg), got {ov}", field="noverlap",
                         fix="e.g. half the segment")
    step = L - ov
    n_d = 1 + (n - L) // step
    win = get_window(window, L)
    n_eff = equivalent_averages(win, n_d, step)
    if n_eff - m < 1:
        raise DataError(f"{n_d} segments ({n_eff:.1f} independent averages) for {m} inputs: "
                        "the spectral matrices cannot be inverted reliably", field="nperseg",
                        fix=f"use shorter segments (nperseg < {n // (m + 2)}) or a longer record")
    idx = np.arange(n_d)[:, None] * step + np.arange(L)[None, :]                # (n_d, L)
    seg = np.concatenate([uu, yy], axis=1)[idx]                                   # (n_d, L, c)
    seg = (seg - seg.mean(axis=1, keepdims=True)) * win[None, :, None]
    F = np.fft.rfft(seg, axis=1)                                                  # (n_d, nf, c)
    f = np.fft.rfftfreq(L, dt)
    w = 2 * np.pi * f
    scale = np.full(f.size, 2.0 * dt / np.dot(win, win))          # one-sided density, as scipy
    scale[0] /= 2
    if L % 2 == 0:
        scale[-1] /= 2
    X, Yf = F[:, :, :m], F[:, :, m:]
    lo, hi = band if band is not None else (0.0, np.inf)
    keep = (w > 0) & (w >= lo) & (w <= hi)
    if input_hold == "none":
        Xh = X
    else:
        Xh = X * _hold_factor(np.where(w > 0, w, 1.0), dt, input_hold)[None, :, None]
    Gxx = np.einsum("dfi,dfj->fij", Xh.conj(), Xh) / n_d * scale[:, None, None]
    Gxy = np.einsum("dfi,dfk->fik", Xh.conj(), Yf) / n_d * scale[:, None, None]
    Gyy_full = np.einsum("dfk,dfl->fkl", Yf.conj(), Yf) / n_d * scale[:, None, None]
    Gyy = np.real(np.diagonal(Gyy_full, axis1=1, axis2=2))
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.linalg.cond(Gxx)
    singular = ~np.isfinite(cond) | (cond > max_condition)
    if np.all(singular[keep]):
        c = np.corrcoef(uu.T) if m > 1 else np.ones((1, 1))
        np.fill_diagonal(c, 0)
        i, j = np.unravel_index(np.argmax(np.abs(c)), c.shape)
        pair = f"'{ins[i]}' and '{ins[j]}' (correlation {c[i, j]:+.4f})" if m > 1 else \
            f"'{ins[0]}'"
        raise DataError(f"the inputs are collinear at every frequency (most: {pair}): their "
                        "responses cannot be separated on this record", field="u",
                        fix="excite the effectors independently (orthogonal multisines, or "
                            "uncorrelated doublets), or estimate the combination as one input")
    n_bad = int(np.sum(singular & keep))
    if n_bad:
        warnings.warn(f"{n_bad} frequency(ies) dropped: the input spectral matrix is singular "
                      f"there (condition > {max_condition:g}; the inputs are collinear)",
                      EstimationWarning, stacklevel=2)
    keep &= ~singular
    if keep.sum() < 2:
        raise DataError("fewer than 2 usable frequencies", field="band",
                        fix="widen the band or lengthen the segments")
    w, Gxx, Gxy, Gyy, Gyy_full = w[keep], Gxx[keep], Gxy[keep], Gyy[keep], Gyy_full[keep]
    B = np.linalg.solve(Gxx, Gxy)                                                 # (nf, m, p)
    H = np.transpose(B, (0, 2, 1))
    coherent = np.einsum("fik,fik->fk", Gxy.conj(), B).real                      # Gyx Gxx^-1 Gxy
    with np.errstate(divide="ignore", invalid="ignore"):
        multiple = np.where(Gyy > 0, coherent / Gyy, 0.0)
    multiple = np.clip(multiple, 0.0, 1.0)
    Gnn = np.maximum(Gyy - coherent, 0.0)
    inv_diag = np.real(np.diagonal(np.linalg.inv(Gxx), axis1=1, axis2=2))        # (nf, m)
    dof = n_eff - m
    std = np.sqrt(np.maximum(Gnn[:, :, None] * inv_diag[:, None, :] / dof, 0.0))
    # residual cross-spectra Gyy - Gyx Gxx^-1 Gxy; E[e e^H] is their conjugate (Gkl = E[Yk* Yl])
    Gnn_full = Gyy_full - np.einsum("fik,fil->fkl", Gxy.conj(), B)
    cov = np.conj(Gnn_full)[:, None] * inv_diag[:, :, None, None] / dof         # (nf, m, p, p)
    cov[:, :, np.arange(p), np.arange(p)] = np.transpose(std, (0, 2, 1)) ** 2
    # partial coherence: the inverse of each (x_1..x_m, y_k) spectral matrix
    nf = w.size
    S = np.empty((nf, p, m + 1, m + 1), complex)
    S[:, :, :m, :m] = Gxx[:, None]
    S[:, :, :m, m] = np.transpose(Gxy, (0, 2, 1))
    S[:, :, m, :m] = np.transpose(Gxy, (0, 2, 1)).conj()
    S[:, :, m, m] = Gyy
    with np.errstate(divide="ignore", invalid="ignore"):
        P = np.linalg.pinv(S, hermitian=True)
        d = np.real(np.diagonal(P, axis1=2, axis2=3))                            # (nf, p, m+1)
        partial = np.abs(P[:, :, :m, m]) ** 2 / (d[:, :, :m] * d[:, :, m:])
        ordinary = np.abs(Gxy) ** 2 / (np.real(np.diagonal(Gxx, axis1=1, axis2=2))[:, :, None]
                                       * Gyy[:, None, :])
    partial = np.clip(np.where(np.isfinite(partial), partial, 1.0), 0.0, 1.0)
    ordinary = np.clip(np.transpose(np.where(np.isfinite(ordinary), ordinary, 0.0), (0, 2, 1)),
                       0.0, 1.0)
    return MimoResponse(
        w, H, std, partial, outs, ins, "spectral", float(dof), multiple_coherence=multiple,
        ordinary_coherence=ordinary, covariance=cov,
        metadata={"n_segments": n_d, "equivalent_averages": n_eff, "nperseg": L,
                  "noverlap": ov, "window": window, "input_hold": input_hold,
                  "sample_time": dt, "n_dropped_singular": n_bad,
                  "spectra": {"Gxx": Gxx, "Gxy": Gxy, "Gyy": Gyy}})


# ---------------------------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------------------------


def mimo_response(data: Any, method: str = "auto", *, inputs: Sequence[str] | None = None,
                  outputs: Sequence[str] | None = None, **options: Any) -> MimoResponse:
    """MIMO frequency responses of a :class:`~aeframe.core.data.TimeSeriesData` record.

    Parameters
    ----------
    data
        The record; its ``metadata["input_hold"]`` (default ``"none"``) sets ``input_hold``.
    method
        ``"oms"`` (:func:`oms_response`), ``"spectral"`` (:func:`spectral_response`) or
        ``"auto"``: ``"oms"`` when the inputs excite disjoint sets of the record's frequencies,
        otherwise ``"spectral"``.
    inputs, outputs
        Channels to use (default all).
    options
        Passed to the estimator.
    """
    src = str(data.metadata.get("source", "time-series data"))
    ins = list(inputs) if inputs is not None else list(data.input_names)
    outs = list(outputs) if outputs is not None else list(data.output_names)
    for names, have, what in ((ins, data.input_names, "inputs"),
                              (outs, data.output_names, "outputs")):
        bad = [c for c in names if c not in have]
        if bad:
            raise DataError(f"the record has no channel(s) {bad}", source=src, field=what,
                            fix=f"choose from {list(have)}")
    u = data.inputs[:, [data.input_names.index(c) for c in ins]]
    y = data.outputs[:, [data.output_names.index(c) for c in outs]]
    hold = options.pop("input_hold", str(data.metadata.get("input_hold", "none")))
    hold = "none" if hold not in HOLDS else hold
    if method not in ("auto", "oms", "spectral"):
        raise InputError(f"unknown method {method!r}", field="method",
                         fix="use 'auto', 'oms' or 'spectral'")
    import inspect

    def opts_for(fn: Any) -> dict[str, Any]:     # "auto" passes each estimator its own options
        names = inspect.signature(fn).parameters
        return {k: v for k, v in options.items() if k in names} if method == "auto" else options

    if method == "auto":
        try:
            res = oms_response(u, y, data.dt, input_names=ins, output_names=outs,
                               input_hold=hold, **opts_for(oms_response))
        except NoNoiseBinsError as exc:
            # an orthogonal multisine whose noise cannot be measured: not the analysis asked for
            warnings.warn(f"{src}: OMS responses need noise-only frequencies ({exc}); "
                          f"conditioned spectra used instead. {exc.fix}", DataWarning, 2)
            method_used = "spectral"
        except DataError:          # not an OMS record: conditioned spectra are the analysis
            method_used = "spectral"
        else:
            res.metadata["source"] = f"MIMO response of {src}"
            return res
    else:
        method_used = method
    fn = oms_response if method_used == "oms" else spectral_response
    res = fn(u, y, data.dt, input_names=ins, output_names=outs, input_hold=hold, **opts_for(fn))
    res.metadata["source"] = f"MIMO response of {src}"
    return res


__all__ = ["MimoResponse", "oms_response", "spectral_response", "equivalent_averages",
           "mimo_response", "shrink_to_diagonal"]
