r"""Built-in nonlinear model ``nonlinear-flexible``: the nonlinear longitudinal rigid body of
``nonlinear-longitudinal`` with the aircraft file's linear elastic modes in mean axes.

Rigid body (wind axes, as the textbook model; :math:`\bar q = \tfrac12\rho V^2`,
:math:`\hat V = V/V_0`, :math:`\hat q = q\bar c/2V_0`, one term per control effector
:math:`\delta_j` of the aircraft file):

.. math::

    C_D &= C_{D_0} + C_{D_V}\hat V + C_{D_\alpha}\alpha + \textstyle\sum_j C_{D_{\delta_j}}\delta_j \\
    C_L &= C_{L_0} + C_{L_V}\hat V + C_{L_\alpha}\alpha + C_{L_q}\hat q
           + \textstyle\sum_j C_{L_{\delta_j}}\delta_j - \Gamma_{z,\eta}\,\eta
           - \Gamma_{z,\dot\eta}\,\dot\eta\bar c/2V_0 \\
    C_m &= C_{m_0} + C_{m_V}\hat V + C_{m_\alpha}\alpha + C_{m_q}\hat q
           + \textstyle\sum_j C_{m_{\delta_j}}\delta_j + \Gamma_{m,\eta}\,\eta
           + \Gamma_{m,\dot\eta}\,\dot\eta\bar c/2V_0

and the equations of ``nonlinear-longitudinal`` for :math:`\dot V, \dot\alpha, \dot\theta,
\dot q` (gravity, thrust :math:`F` along the thrust line, nonlinear kinematics). Elastic modes
(mean axes: coupled to the rigid body through the aerodynamics only):

.. math::

    \ddot\eta_i + 2\zeta_i\omega_i\dot\eta_i + \omega_i^2\eta_i
        = k_{\eta_i}\frac{\bar q}{\bar q_0}\,\Gamma_{\eta_i}
          [\alpha - \alpha_0,\ \hat q,\ \delta_1..\delta_m,\ \eta,\ \dot\eta\bar c/2V_0]

with :math:`\Gamma`, :math:`\omega_i, \zeta_i, k_{\eta_i}` the linear models' own coefficient
matrix (:func:`aeframe.aero.equations.modal_system`, not re-derived here): its elastic rows
give the generalized forces, its ``z`` and ``m`` rows' elastic columns the rigid-body coupling
(``Cz_eta_i`` acts on the lift as :math:`-C_{z_{\eta_i}}`: the file's stability-axis sign).
The generalized forces act on the deviation from the trim (:math:`\alpha_0`, controls at zero:
the static deflection at trim is the reference shape, as in the linear models) and scale with
the dynamic pressure. Outputs: those of ``nonlinear-longitudinal`` and one per sensor of the
aircraft file (accelerometer :math:`a_z - x\dot q/g + \phi\ddot\eta/g`, vane
:math:`\alpha - xq/V - \phi'\eta + \phi\dot\eta/V`, gyro :math:`q - \phi'\dot\eta`).

Quasi-static modes (``residualized=``): no states; :math:`\eta_R` solves Eq. (3) at every
point, :math:`(K_R - s\Gamma_{R,\eta_R})\eta_R = s\Gamma_{R,\bar R}v` with
:math:`s = \bar q/\bar q_0` (:mod:`aeframe.aero.quasi_static`), and enters the rigid body,
the dynamic modes and the vanes (slope only; accelerometers and gyros see no quasi-static
rate or acceleration).

Linearized about the trim it is the linear ``full`` model with ``rigid_body="longitudinal"``
(``truncated`` with ``modes=``, ``residualized`` with ``residualized=``; tested to rounding):
the starting values map the file's derivatives exactly,
``CL_alpha = -Cz_alpha - C_D,trim``, ``CD_alpha = C_L,trim - Cx_alpha``, ``CL_x = -Cz_x``,
``CD_x = -Cx_x``, ``Cm_x = Cm_x``; ``CL0, CD0, Cm0`` balance the steady flight.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from aeframe.aero import quasi_static as quasi
from aeframe.aero.aircraft import Aircraft, load_aircraft
from aeframe.aero.equations import ModalSystem, modal_system
from aeframe.core.errors import ParameterError
from aeframe.core.nonlinear import NonlinearModel, ParameterBatch
from aeframe.core.parameters import Parameter, ParameterSet

_SENSOR_UNITS = {"accelerometer": "g", "vane": "rad", "gyro": "rad/s"}


def rigid_coefficients(controls: Iterable[str]) -> tuple[str, ...]:
    """The rigid-body coefficients for effectors ``controls``: drag, lift, pitching moment."""
    u = list(controls)
    return ("CD0", "CD_V", "CD_alpha", *[f"CD_{c}" for c in u],
            "CL0", "CL_V", "CL_alpha", "CL_q", *[f"CL_{c}" for c in u],
            "Cm0", "Cm_V", "Cm_alpha", "Cm_q", *[f"Cm_{c}" for c in u])


class NonlinearFlexible(NonlinearModel):
    """Nonlinear longitudinal rigid body plus the aircraft's linear elastic modes (see the module).

    Parameters
    ----------
    aircraft
        Aircraft file with elastic modes (path, built-in name or
        :class:`~aeframe.aero.aircraft.Aircraft`); one without modes gives the rigid body alone.
    modes
        1-based numbers of the modes kept with their dynamics (default: all not
        ``residualized``); modes in neither list are dropped, as the linear ``truncated``
        model drops them.
    residualized
        1-based numbers of quasi-static modes (Eq. 3, the linear ``residualized`` model's
        option name): no states, their coordinates solved at every point from the rigid-body
        state, the controls and the dynamic modes
        (:func:`~aeframe.aero.quasi_static.quasi_static_deflection`).
    thrust
        ``"measured"`` (default: an input ``thrust``, N, from the channel map, as
        ``nonlinear-longitudinal``) or ``"constant"`` (the aircraft file's trim thrust, as the
        linear models assume).
    free, fixed, values, bounds, priors
        As every model. Default free: ``CD0, CD_V, CD_alpha, CL0, CL_V, CL_alpha, Cm0, Cm_V,
        Cm_alpha, Cm_q`` and each effector's ``CL_<u>, Cm_<u>``; ``CL_q``, ``CD_<u>`` and the
        elastic quantities (the linear models' names: ``omega_1``, ``zeta_1``, ``Cz_eta_1``,
        ``Ceta_1_alpha``, ...) fixed at the file's values unless freed.
    """

    def __init__(self, aircraft: Aircraft | str, *, modes: Iterable[int] | None = None,
                 residualized: Iterable[int] | None = None, thrust: str = "measured",
                 free: Any = None, fixed: Any = None,
                 values: Mapping[str, float] | None = None,
                 bounds: Mapping[str, Any] | None = None,
                 priors: Mapping[str, Any] | None = None) -> None:
        self.aircraft = ac = load_aircraft(aircraft)
        if thrust not in ("measured", "constant"):
            raise ParameterError(f"unknown thrust option {thrust!r}", field="thrust",
                                 fix='use "measured" (an input channel) or "constant" (the '
                                     "aircraft file's trim thrust)")
        self.thrust = thrust
        self.controls = list(ac.control_names)
        if thrust == "measured" and "thrust" in self.controls:    # two inputs of one name
            raise ParameterError(f"{ac.name} has an effector named 'thrust', the measured thrust "
                                 "input's name", field="thrust", fix="rename the effector in "
                                 "its [controls] table, or thrust='constant'")
        self.modes, self.residualized = quasi.mode_partition(modes, residualized, ac.n_modes)
        self._retained = sorted(self.modes + self.residualized)
        # positions of the dynamic and the residualized modes among the retained ones
        self._dyn = np.array([self._retained.index(k) for k in self.modes], dtype=int)
        self._res = np.array([self._retained.index(k) for k in self.residualized], dtype=int)
        base = self._subset(modal_system(ac))
        labels = [base.mode_labels[i] for i in self._dyn]
        self.state_names = (["V", "alpha", "theta", "q"] + [f"eta_{k}" for k in labels]
                            + [f"etadot_{k}" for k in labels])
        self.state_units = ["m/s", "rad", "rad", "rad/s"] + ["1"] * len(labels) \
            + ["1/s"] * len(labels)
        self.input_names = self.controls + (["thrust"] if thrust == "measured" else [])
        self.input_units = ["rad"] * len(self.controls) + (["N"] if thrust == "measured" else [])
        self.output_names = ["V", "alpha", "theta", "q", "q_dot", "a_x", "a_z"] + [
            s.output_name for s in ac.sensors]
        self.output_units = ["m/s", "rad", "rad", "rad/s", "rad/s^2", "g", "g"] + [
            _SENSOR_UNITS[s.kind] for s in ac.sensors]
        start = self.starting_values()
        ps = ParameterSet(Parameter(n, v, "1", free=not (n == "CL_q" or n.startswith("CD_")
                                                         and n[3:] in self.controls),
                                    description=f"nonlinear-flexible {n}")
                          for n, v in start.items())
        rigid = set(ac.rigid_derivative_names())
        self._mode_names = []
        for n, (v, unit, desc) in ac.quantities().items():
            if n in rigid or not quasi.relevant_quantity(n, self._retained, self.residualized):
                continue
            lo, hi = ((0.1 * v, 10.0 * v) if n.startswith("omega_") and v > 0 else
                      (0.0, 1.0) if n.startswith("zeta_") else
                      (0.0, math.inf) if n.startswith(("omega_", "M_")) else (-math.inf, math.inf))
            ps.add(Parameter(n, v, unit, free=False, lower=lo, upper=hi, description=desc))
            self._mode_names.append(n)
        self.parameters = ps
        self.configure(free=free, fixed=fixed, values=values, bounds=bounds, priors=priors)
        accel = any(sn.kind == "accelerometer" for sn in ac.sensors)
        # a residualized mode's row and stiffness reach h through its quasi-static coordinate
        res = {str(k + 1) for k in self.residualized}
        self._h_parameters = [i for i, n in enumerate(ps.names) if accel or n not in self._mode_names
                              or n.startswith(("Cz_eta", "Cm_eta"))
                              or n.startswith(("omega_", "M_", "Ceta_")) and n.split("_")[1] in res]
        # constants of f and h, computed once
        self._n, self._nr, self._nc = len(labels), len(self._retained), len(self.controls)
        self._s_m = ac.wing_area / ac.mass
        self._sc_iy = ac.wing_area * ac.chord / ac.pitch_inertia
        self._lt_iy = ac.thrust_moment_arm / ac.pitch_inertia
        self._half_rho = 0.5 * ac.density
        self._inv_v0 = 1.0 / ac.airspeed
        self._inv_m = 1.0 / ac.mass
        self._sigma, self._g, self._alpha0 = ac.thrust_incidence, ac.gravity, ac.angle_of_attack
        self._tau = base.tau
        self._sensors = quasi.sensor_rows(ac.sensors, self.modes, self.residualized)
        self._cache: OrderedDict[bytes, ModalSystem] = OrderedDict()
        self._last: tuple[Any, Any] | None = None

    # -- set-up -----------------------------------------------------------------------------------
    def starting_values(self) -> dict[str, float]:
        """The rigid-body coefficients from the aircraft file's linear (stability-axis)
        derivatives, mapped so that the linearization about the trim is the linear model's:
        ``CL_alpha = -Cz_alpha - C_D,trim``, ``CD_alpha = C_L,trim - Cx_alpha``, ``CL_x = -Cz_x``
        and ``CD_x = -Cx_x`` for ``x`` in ``V, q`` and the controls, ``Cm_x = Cm_x``; the constants
        from the steady flight at the file's trim (thrust, angle of attack, flight-path angle,
        controls at zero)."""
        ac = self.aircraft
        d = ac.derivatives
        a, gam, F = ac.angle_of_attack, ac.flight_path_angle, ac.thrust
        qs = ac.dynamic_pressure * ac.wing_area
        w = ac.mass * ac.gravity
        cl = (w * math.cos(gam) - F * math.sin(a + ac.thrust_incidence)) / qs
        cd = (F * math.cos(a + ac.thrust_incidence) - w * math.sin(gam)) / qs
        cm = -ac.thrust_moment_arm * F / (qs * ac.chord)
        out = {"CD_V": -d.get("Cx_V", 0.0), "CD_alpha": cl - d.get("Cx_alpha", 0.0),
               "CL_V": -d.get("Cz_V", 0.0), "CL_alpha": -d["Cz_alpha"] - cd,
               "CL_q": -d.get("Cz_q", 0.0), "Cm_V": d.get("Cm_V", 0.0),
               "Cm_alpha": d["Cm_alpha"], "Cm_q": d.get("Cm_q", 0.0)}
        for u in self.controls:
            out |= {f"CD_{u}": -d.get(f"Cx_{u}", 0.0), f"CL_{u}": -d.get(f"Cz_{u}", 0.0),
                    f"Cm_{u}": d.get(f"Cm_{u}", 0.0)}
        # trim: V = V0 (V/V0 = 1), the controls at zero
        out["CD0"] = cd - out["CD_alpha"] * a - out["CD_V"]
        out["CL0"] = cl - out["CL_alpha"] * a - out["CL_V"]
        out["Cm0"] = cm - out["Cm_alpha"] * a - out["Cm_V"]
        return {n: float(out[n]) for n in rigid_coefficients(self.controls)}

    def default_state(self) -> np.ndarray:
        """The aircraft file's trim: airspeed, angle of attack, pitch attitude, no rate, the
        modes at their reference (trim) shape."""
        ac = self.aircraft
        return np.r_[ac.airspeed, ac.angle_of_attack, ac.angle_of_attack + ac.flight_path_angle,
                     0.0, np.zeros(2 * self._n)]

    def state_bounds(self) -> dict[str, tuple[float, float]]:
        return {"V": (1.0, 1000.0), "alpha": (-0.5 * math.pi, 0.5 * math.pi),
                "theta": (-2.0 * math.pi, 2.0 * math.pi), "q": (-10.0, 10.0)}

    def context(self) -> dict[str, Any]:
        return {"aircraft": self.aircraft.name, "modes": [k + 1 for k in self.modes],
                "residualized": [k + 1 for k in self.residualized], "thrust": self.thrust}

    def _subset(self, sys: ModalSystem) -> ModalSystem:
        # the retained (dynamic and residualized) modes' system
        r = self._retained
        return sys if r == list(range(sys.n_modes)) else sys.subset(r)

    # -- the linear models' coefficient matrix, for a batch of parameter sets ----------------------
    def _assemble(self, values: Mapping[str, Any]) -> ModalSystem:
        return self._subset(modal_system(self.aircraft, values))

    def _system(self, p: ParameterBatch) -> tuple[Any, np.ndarray | None]:
        """:func:`~aeframe.aero.equations.modal_system` at the batch's elastic quantities and the
        batch row of each (``None``: one system for every row). A batch holds few distinct sets
        of them (the integration: one; a complex-step Jacobian: one per perturbed quantity), so
        each distinct set is assembled once (cached when it is the only one)."""
        if self._last is not None and self._last[0] is p:
            return self._last[1]
        names = self._mode_names
        # (each parameter's column is contiguous in the batch: cheap to compare)
        varying = [i for i, n in enumerate(names) if not np.all(p[n] == p[n][0])]
        first_row = [p[n][0].item() for n in names]
        if not varying:
            out: tuple[Any, np.ndarray | None] = (self._uniform(first_row), None)
        else:
            part = np.stack([p[names[i]] for i in varying], axis=1)
            keys = part.view(np.dtype((np.void, part.itemsize * part.shape[1]))).ravel()
            _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
            vals = dict(zip(names, first_row, strict=True))
            vals.update((names[i], part[first, k]) for k, i in enumerate(varying))
            out = (self._assemble(vals), inv.ravel())
        self._last = (p, out)
        return out

    def _uniform(self, row: list[Any]) -> ModalSystem:
        """The (cached) system of one set of elastic quantities, in ``_mode_names`` order."""
        key = np.array(row).tobytes()
        sys = self._cache.get(key)
        if sys is None:
            sys = self._cache[key] = self._assemble(dict(zip(self._mode_names, row, strict=True)))
            if len(self._cache) > 512:
                self._cache.popitem(last=False)
        return sys

    def _elastic(self, p: ParameterBatch, v: np.ndarray, s: np.ndarray):
        """Rigid-body coupling (``z`` and ``m`` rows on the elastic columns, ``(B, 2)``), the
        dynamic modes' generalized forces ``(B, n)``, their ``omega, zeta, k_eta`` of every
        row, and the residualized modes' coordinates ``(B, r)`` (``None`` without any); ``v``
        holds zeros at the residualized modes, ``s`` is qbar / qbar_0."""
        sys, inv = self._system(p)
        G, e = sys.gamma, 2 + self._nc
        coupling, gen = quasi.generalized_forces(G, v, self._nc, inv)
        w, z, k = (a if inv is None else a[inv] for a in (sys.omega, sys.zeta, sys.k_eta))
        if not self._res.size:
            return coupling, gen, w, z, k, None
        r, d = self._res, self._dyn
        col = G[..., :, e + r]                       # every row's coefficient of eta_R
        K, grr = sys.stiffness[..., r], G[..., 2 + r[:, None], e + r]
        if inv is not None:
            col, K, grr = col[inv], K[inv], grr[inv]
        eta_r = quasi.quasi_static_deflection(K, grr, gen[:, r], s)
        extra = eta_r @ col.T if inv is None else np.einsum("bkr,br->bk", col, eta_r)
        return (coupling + extra[:, :2], gen[:, d] + extra[:, 2 + d], w[..., d], z[..., d],
                k[..., d], eta_r)

    # -- the equations ----------------------------------------------------------------------------
    def _terms(self, x: np.ndarray, u: np.ndarray, p: ParameterBatch):
        """Dynamic pressure, C_D, C_L, C_m, the thrust, the dynamic modes' accelerations and
        the residualized modes' coordinates (``None`` without any)."""
        n, nc = self._n, self._nc
        V, alpha, q = x[:, 0], x[:, 1], x[:, 3]
        eta, etad = x[:, 4:4 + n], x[:, 4 + n:]
        d = u[:, :nc]
        F = u[:, nc] if self.thrust == "measured" else self.aircraft.thrust
        vh, qh = V * self._inv_v0, q * self._tau
        cd = p["CD0"] + p["CD_V"] * vh + p["CD_alpha"] * alpha
        cl = p["CL0"] + p["CL_V"] * vh + p["CL_alpha"] * alpha + p["CL_q"] * qh
        cm = p["Cm0"] + p["Cm_V"] * vh + p["Cm_alpha"] * alpha + p["Cm_q"] * qh
        for j, c in enumerate(self.controls):
            cd = cd + p[f"CD_{c}"] * d[:, j]
            cl = cl + p[f"CL_{c}"] * d[:, j]
            cm = cm + p[f"Cm_{c}"] * d[:, j]
        qbar = self._half_rho * V * V
        if not self._nr:
            return qbar, cd, cl, cm, F, etad, None
        if self._res.size:      # the retained modes' columns, zero at the residualized ones
            eta_all = np.zeros((x.shape[0], self._nr), dtype=x.dtype)
            etad_all = np.zeros_like(eta_all)
            eta_all[:, self._dyn], etad_all[:, self._dyn] = eta, etad
        else:
            eta_all, etad_all = eta, etad
        # v of the linear models: [alpha - alpha0, q_hat, controls, eta, etadot_hat]
        el = np.concatenate([eta_all, etad_all * self._tau], axis=1)
        v = np.concatenate([(alpha - self._alpha0)[:, None], qh[:, None], d, el], axis=1)
        s = vh * vh         # qbar / qbar_0: the generalized forces scale with the dynamic pressure
        coupling, gen, w, z, k_eta, eta_r = self._elastic(p, v, s)
        cl = cl - coupling[:, 0]
        cm = cm + coupling[:, 1]
        eta_dd = -w * w * eta - 2.0 * z * w * etad + k_eta * s[:, None] * gen
        return qbar, cd, cl, cm, F, eta_dd, eta_r

    def f(self, x: np.ndarray, u: np.ndarray, p: ParameterBatch, t: Any) -> np.ndarray:
        V, alpha, theta, q = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        qbar, cd, cl, cm, F, eta_dd, _ = self._terms(x, u, p)
        qs_m, f_m, g = qbar * self._s_m, F * self._inv_m, self._g
        a_t, a_th = alpha + self._sigma, alpha - theta
        rigid = np.array([-qs_m * cd + f_m * np.cos(a_t) + g * np.sin(a_th),
                          (g * np.cos(a_th) - qs_m * cl - f_m * np.sin(a_t)) / V + q,
                          q,
                          qbar * self._sc_iy * cm + self._lt_iy * F]).T
        return np.concatenate([rigid, x[:, 4 + self._n:], eta_dd], axis=1) if self._n else rigid

    def h(self, x: np.ndarray, u: np.ndarray, p: ParameterBatch, t: Any) -> np.ndarray:
        n = self._n
        V, alpha, theta, q = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        qbar, cd, cl, cm, F, eta_dd, eta_r = self._terms(x, u, p)
        qs_mg, f_mg = qbar * self._s_m / self._g, F * self._inv_m / self._g
        sa, ca = np.sin(alpha), np.cos(alpha)
        q_dot = qbar * self._sc_iy * cm + self._lt_iy * F
        a_z = -qs_mg * (cl * ca + cd * sa) - f_mg * math.sin(self._sigma)
        out = [V, alpha, theta, q, q_dot,
               qs_mg * (cl * sa - cd * ca) + f_mg * math.cos(self._sigma), a_z]
        out += quasi.sensor_outputs(self._sensors, alpha, q, V, a_z, q_dot, x[:, 4:4 + n],
                                    x[:, 4 + n:], eta_dd, self._g, eta_r)
        return np.array(out).T

    def jacobian(self, which: str, x: np.ndarray, u: np.ndarray, p: ParameterBatch,
                 t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Complex step, one state or parameter at a time over the whole batch (the default's
        one call of ``(n + P) B`` rows would hold ``P`` distinct sets of elastic quantities;
        here each call's system is known before it is made: the batch's own, or that set with
        the one quantity perturbed). ``h`` reads the elastic rows only through
        accelerometers: without one, its derivatives with respect to those quantities are
        exactly zero and are not evaluated."""
        x = np.asarray(x, dtype=float)
        b, nx = x.shape
        names = p.names
        base = ParameterBatch(names, p.array.astype(complex))
        own = self._system(base)
        modes = {n: k for k, n in enumerate(self._mode_names)}
        row = [base[n][0].item() for n in self._mode_names]
        cols = range(len(names)) if which == "f" else self._h_parameters
        out = np.zeros((b, len(self.state_names if which == "f" else self.output_names),
                        nx + len(names)))
        xc = x.astype(complex)
        for j in [*range(nx), *(nx + c for c in cols)]:
            xs, pj, known = xc, base, own
            if j < nx:
                xs = xc.copy()
                xs[:, j] += 1e-30j
            else:
                name = names[j - nx]
                pj = copy.copy(base)          # the other columns shared, this one perturbed
                pj[name] = base[name] + 1e-30j
                if name in modes:
                    if own[1] is None:
                        r = list(row)
                        r[modes[name]] += 1e-30j
                        known = (self._uniform(r), None)
                    else:
                        known = self._system(pj)
            self._last = (pj, known)
            out[:, :, j] = np.imag(self.evaluate(which, xs, u, pj, t))
        out /= 1e-30
        return out[:, :, :nx], out[:, :, nx:]

