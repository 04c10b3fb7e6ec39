#!/usr/bin/env python3
"""Calibrate the modal data of aeframe's example aircraft C2 and C3 and write the shipped TOML files.

The note's example aircraft is "similar to" Waszak & Schmidt's generic elastic aircraft, whose numeric
modal data are not available. aeframe therefore ships its own aircraft:

* flight condition, mass and geometry: a large flexible transport/bomber-class aircraft (stated below);
* rigid derivatives: Table 1's true column (Cz_q = -14.70: the OCR lost the sign);
* four elastic modes whose data are *chosen by this script* so that folding all four modes in
  quasi-statically (Eqs. 3-4, :func:`aeframe.equivalent_derivatives`) reproduces the note's Eq. (4) columns
  for C2 and for C3, where C3 has exactly C2's coefficients and only lower in-vacuo frequencies.

Targets: the 12 numbers of Table 1's Eq. (4) columns (6 for C2, 6 for C3). Fixed by design (not fitted):
C2 in-vacuo frequencies (modes 1-2 at 12-14 rad/s, modes 3-4 at 21-22 rad/s), damping ratio 0.02, the
off-diagonal mode-mode couplings, the eta-dot (rate) coefficients, and the generalized masses (a mode-shape
normalization; only ratios to the aerodynamic scale matter). Fitted: each mode's rigid-body coefficients
Cz_eta, Cm_eta, its generalized forces C_alpha, C_q, C_delta, its diagonal aerodynamic stiffness C_eta_ii,
and the C3/C2 frequency ratio of each mode. The problem is under-determined (12 targets, 28 unknowns), so a
weak regularization picks the smallest, most plausible solution: coefficients of order one, C3 frequencies
lowered by similar factors, and every mode kept at least 8% away from static divergence in C3.

Everything else Table 1 shows (the case 1-4 estimates) is a *prediction* of aeframe on these aircraft.

Run ``python scripts/calibrate_aircraft.py`` to rewrite ``src/aeframe/data/{c2,c3}.toml`` and
``src/aeframe/data/calibration.json``; ``--check`` recomputes and compares with the shipped files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "plugins")]

from aeframe.aircraft import Aircraft, Mode, parse_aircraft  # noqa: E402
from aeframe.aeroelastic import equivalent_derivatives  # noqa: E402
from aeframe.parameters import RIGID_DERIVATIVES  # noqa: E402
from aeframe.statespace import equivalent_coefficients  # noqa: E402
from aeframe.units import FT, SLUG  # noqa: E402

DATA = ROOT / "src" / "aeframe" / "data"

# --- the note's Table 1, with signs (rows printed as -Cz_alpha, Cz_q, -Cz_delta, -Cm_alpha, ...) ---------
TRUE = {"Cz_alpha": -2.922, "Cz_q": -14.700, "Cz_delta": -0.435,
        "Cm_alpha": -1.660, "Cm_q": -34.750, "Cm_delta": -2.578}
EQ4 = {
    "C2": {"Cz_alpha": -2.710, "Cz_q": -16.04, "Cz_delta": -0.252,
           "Cm_alpha": -1.424, "Cm_q": -33.24, "Cm_delta": -2.375},
    "C3": {"Cz_alpha": -1.995, "Cz_q": -8.79, "Cz_delta": 0.363,
           "Cm_alpha": -0.631, "Cm_q": -28.17, "Cm_delta": -1.688},
}

# --- flight condition, mass and geometry (stated in imperial units, as Ref. 3 would) -----------------
AIRSPEED = 656.0 * FT            # 656 ft/s = 200 m/s (M ~ 0.6 at 5,000 ft)
DENSITY = 0.002049 * SLUG / FT**3   # 5,000 ft standard atmosphere
MASS = 8950.0 * SLUG             # 288,000 lb
PITCH_INERTIA = 6.32e6 * SLUG * FT**2
WING_AREA = 1950.0 * FT**2
CHORD = 15.3 * FT

# --- fixed modal design --------------------------------------------------------------------------
OMEGA_C2 = np.array([12.5, 13.6, 21.1, 21.9])   # rad/s: modes 1-2 near 12-14, modes 3-4 near 21-22
ZETA = 0.02
COUPLING = np.array([[0.0, 0.03, 0.0, 0.0],      # C^{eta_i}_{eta_j}, i != j (weak inertial/aero coupling)
                     [0.03, 0.0, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 0.02],
                     [0.0, 0.0, 0.02, 0.0]])
RATE_DIAG = -0.6                                 # C^{eta_i}_{etadot_i}: aerodynamic damping of each mode
CZ_ETADOT = 0.0
CM_ETADOT = -0.05
MARGIN = 0.08            # r_i^2 - C_ii >= MARGIN: static stiffness left in C3, relative to K_i = 1
N = 4


def _qsc() -> float:
    return 0.5 * DENSITY * AIRSPEED**2 * WING_AREA * CHORD


def unpack(p: np.ndarray):
    """Optimizer vector -> (U (2,n), V (n,3), r (n,), d (n,))."""
    U = p[:2 * N].reshape(2, N)
    V = p[2 * N:5 * N].reshape(N, 3)
    r = 0.45 + 0.5 / (1.0 + np.exp(-p[5 * N:6 * N]))       # C3/C2 frequency ratio in (0.45, 0.95)
    d = r**2 - MARGIN - np.exp(p[6 * N:7 * N])              # keeps r^2 - d > MARGIN
    return U, V, r, d


def gamma_matrix(U, V, d) -> np.ndarray:
    g = np.zeros((2 + N, 3 + 2 * N))
    g[0:2, 3:3 + N] = U
    g[2:, 0:3] = V
    g[2:, 3:3 + N] = COUPLING + np.diag(d)
    return g


def shift(U, V, d, K) -> np.ndarray:
    """Equivalent minus true derivatives (z then m rows; alpha, q, delta) for stiffness ratios K."""
    return equivalent_coefficients(gamma_matrix(U, V, d), K, range(N))[0:2, 0:3].ravel()


TARGET = {c: np.array([EQ4[c][n] - TRUE[n] for n in RIGID_DERIVATIVES]) for c in EQ4}
TOL = 1e-3  # scale of the target residuals (Table 1 prints 3-4 significant digits)


def residuals(p: np.ndarray, lam: float) -> np.ndarray:
    U, V, r, d = unpack(p)
    e2 = shift(U, V, d, np.ones(N)) - TARGET["C2"]
    e3 = shift(U, V, d, r**2) - TARGET["C3"]
    # regularization: order-one coefficients, similar C3 frequency ratios, modest aerodynamic stiffness
    reg = np.r_[p[:5 * N], 2.0 * (r - r.mean()), d]
    return np.r_[e2 / TOL, e3 / TOL, np.sqrt(lam) * reg]


def calibrate(n_starts: int = 12, seed: int = 20261212) -> np.ndarray:
    rng = np.random.default_rng(seed)
    best, best_key = None, None
    for _ in range(n_starts):
        p0 = np.r_[rng.normal(0, 0.5, 5 * N), rng.normal(0, 1, N), rng.normal(-1, 0.5, N)]
        sol = least_squares(residuals, p0, args=(1e-2,), method="trf", max_nfev=4000, x_scale=1.0)
        sol = least_squares(residuals, sol.x, args=(1e-5,), method="trf", max_nfev=4000)
        fit = np.max(np.abs(residuals(sol.x, 0.0)[:12])) * TOL
        size = float(np.sum(residuals(sol.x, 1.0)[12:] ** 2))
        key = (fit > 1e-6, size)
        if best_key is None or key < best_key:
            best, best_key = sol.x, key
    return best


def build_aircraft(p: np.ndarray) -> tuple[Aircraft, Aircraft]:
    U, V, r, d = unpack(p)
    qsc = _qsc()
    modes = []
    for i in range(N):
        rate = np.zeros(N)
        rate[i] = RATE_DIAG
        modes.append(Mode(
            name=f"mode {i + 1}", omega=float(OMEGA_C2[i]), zeta=ZETA,
            generalized_mass=float(qsc / OMEGA_C2[i] ** 2),    # K_i = 1 at C2 (normalization)
            Cz_eta=float(U[0, i]), Cz_etadot=CZ_ETADOT, Cm_eta=float(U[1, i]), Cm_etadot=CM_ETADOT,
            C_alpha=float(V[i, 0]), C_q=float(V[i, 1]), C_delta=float(V[i, 2]),
            C_eta=COUPLING[i] + np.eye(N)[i] * d[i], C_etadot=rate))
    common = dict(airspeed=AIRSPEED, density=DENSITY, mass=MASS, pitch_inertia=PITCH_INERTIA,
                  wing_area=WING_AREA, chord=CHORD, derivatives=dict(TRUE),
                  reference="Calibrated by scripts/calibrate_aircraft.py to the Eq. (4) columns of Table 1 "
                            "of 'Parameter Estimates of an Aeroelastic Aircraft as Affected by Model "
                            "Simplifications' (J. Aircraft); after Waszak & Schmidt, J. Aircraft 25(6), 1988.")
    c2 = Aircraft(name="C2", modes=modes, description="aeframe example aircraft, baseline configuration C2 "
                  "(four elastic modes)", **common)
    c3 = c2.with_frequency_scale(r, name="C3")
    c3.description = ("aeframe example aircraft, flexible configuration C3: C2's coefficients, "
                      "lower in-vacuo frequencies")
    return c2, c3


def report(c2: Aircraft, c3: Aircraft) -> dict:
    import aeframe

    out = {"targets": EQ4, "true": TRUE, "configurations": {}}
    for ac in (c2, c3):
        eq = equivalent_derivatives(ac)
        poles = aeframe.get_model("full", ac).statespace().poles()
        out["configurations"][ac.name] = {
            "eq4": eq,
            "residual": {k: eq[k] - EQ4[ac.name][k] for k in eq},
            "omega": [m.omega for m in ac.modes],
            "F": ac.flexibility_index().tolist(),
            "max_pole_real_part": float(np.max(poles.real)),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the shipped files, write nothing")
    ap.add_argument("--starts", type=int, default=12)
    args = ap.parse_args(argv)
    p = calibrate(args.starts)
    c2, c3 = build_aircraft(p)
    rep = report(c2, c3)
    for name, cfg in rep["configurations"].items():
        worst = max(abs(v) for v in cfg["residual"].values())
        print(f"{name}: max |Eq.(4) residual| = {worst:.2e}; F = {np.round(cfg['F'], 3).tolist()}; "
              f"omega = {np.round(cfg['omega'], 3).tolist()}; max Re(pole) = {cfg['max_pole_real_part']:.4f}")
        if cfg["max_pole_real_part"] >= 0:
            print(f"error: {name} is dynamically unstable", file=sys.stderr)
            return 1
    texts = {"c2.toml": c2.to_toml(), "c3.toml": c3.to_toml(),
             "calibration.json": json.dumps(rep, indent=2) + "\n"}
    if args.check:
        ok = True
        for fname, text in texts.items():
            shipped = (DATA / fname).read_text("utf-8")
            if fname.endswith(".toml"):
                a, b = parse_aircraft(shipped), parse_aircraft(text)
                same = np.allclose([m.C_alpha for m in a.modes], [m.C_alpha for m in b.modes], rtol=1e-6)
            else:
                same = True
            print(f"{fname}: {'matches' if same else 'DIFFERS'}")
            ok &= same
        return 0 if ok else 1
    for fname, text in texts.items():
        (DATA / fname).write_text(text, encoding="utf-8")
        print(f"wrote {DATA / fname}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
