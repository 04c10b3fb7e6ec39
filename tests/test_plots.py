"""Posterior plots, the ``aeframe plot`` command and the uncertainty-comparison example."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import aeframe  # noqa: E402
from aeframe import inference
from aeframe.aero.equations import equivalent_derivatives  # noqa: E402
from aeframe.cli import main as cli_main  # noqa: E402
from aeframe.core.errors import EstimationWarning, InputError, ParameterError  # noqa: E402
from aeframe.inference import plotting
from conftest import load_example

REPO = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def fits():
    """fd-mle (Laplace) of the full and rigid models on C2 and C3, plus one short mcmc run."""
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        for ac in ("c2", "c3"):
            data = aeframe.get_datasource("simulated-frequency", aircraft=ac, noise_relative=0.05,
                                          seed=3, n_freq=40).load()
            for name in ("full", "rigid"):
                m = aeframe.get_model(name, ac)
                fd = aeframe.get_estimator("fd-mle", noise="known").fit(m, data)
                out[f"{name} / fd-mle / {ac}"] = fd.to_inference_data(model=m, data=data, n_draws=100)
        m = aeframe.get_model("full", "c3")
        out["full / mcmc / c3"] = aeframe.get_estimator(
            "mcmc", nwalkers=16, max_steps=120, n_tau=1e6, max_draws=320, seed=1).fit(m, data).idata
    return out


def _close(fig):
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_forest_marks_truth_and_eq4_and_shows_the_rigid_model_confidently_wrong(fits):
    fig, axes = plotting.plot_forest(fits)
    names = list(aeframe.RIGID_DERIVATIVES)
    assert axes.shape == (2, 3)
    assert [a.get_title() for a in axes.ravel()] == [plotting.symbol(n) for n in names]
    rows = plotting.forest_rows(fits)
    assert len(rows) == len(fits) * 6
    for a, n in zip(axes.ravel(), names, strict=True):
        # the true value: one vertical black line at the simulated truth
        truth = inference.get_attrs(fits["full / fd-mle / c2"])["true_values"][n]
        xs = [ln.get_xdata() for ln in a.get_lines() if ln.get_color() == "k"]
        assert any(np.allclose(x, truth) for x in xs)
        # the Eq. (4) prediction of each aircraft: dashed segments at the closed-form values
        segs = np.concatenate([c.get_segments() for c in a.collections]) if a.collections else []
        seg_x = sorted({round(float(s[0, 0]), 12) for s in segs})
        for ac in ("c2", "c3"):
            want = equivalent_derivatives(aeframe.load_aircraft(ac))[n]
            assert any(abs(x - want) < 1e-9 for x in seg_x), (n, ac)
    _close(fig)
    for r in rows:          # z = (mean - true) / sd of the plotted draws
        d = inference.posterior_draws(fits[r["label"]], [r["parameter"]])[r["parameter"]]
        assert r["z"] == pytest.approx((d.mean() - r["true"]) / d.std(ddof=1))
    z = {(r["label"], r["parameter"]): abs(r["z"]) for r in rows}
    # the note's point, in uncertainty terms: the rigid model on the flexible C3 is off by many
    # standard deviations in some derivative; the correctly specified full model is not
    assert max(z[("rigid / fd-mle / c3", n)] for n in names) > 10
    assert max(z[("full / fd-mle / c3", n)] for n in names) < 4
    assert max(z[("full / mcmc / c3", n)] for n in names) < 4


def test_ppc_bands_follow_the_model_and_overlay_the_data(fits):
    sel = {k: fits[k] for k in ("full / mcmc / c3", "rigid / fd-mle / c3")}
    fig, ax = plotting.plot_ppc(sel, prob=0.9)
    assert ax.shape == (2, 3)
    obs = inference.observed_data(sel["full / mcmc / c3"])
    pred = inference.predictive(sel["full / mcmc / c3"], "model")
    med = np.median(20 * np.log10(np.abs(pred[..., 0, 0].reshape(-1, obs.n_freq))), axis=0)
    line = [ln for ln in ax[0, 0].get_lines() if ln.get_label() == "full / mcmc / c3"][0]
    np.testing.assert_allclose(line.get_ydata(), med, rtol=1e-6)
    dots = [ln for ln in ax[0, 0].get_lines() if ln.get_label() == "data"][0]
    np.testing.assert_allclose(dots.get_ydata(), 20 * np.log10(np.abs(obs.response[:, 0, 0])))
    _close(fig)
    bare = aeframe.get_estimator("fd-mle").fit(aeframe.get_model("rigid", "c2"),
                                               obs).to_inference_data()
    with pytest.raises(InputError, match="posterior-predictive"):
        plotting.plot_ppc([bare])
    with pytest.raises(InputError, match="unknown output"):
        plotting.plot_ppc(sel, outputs=["beta"])


def test_trace_pair_rank_shapes_and_truth(fits):
    idata = fits["full / mcmc / c3"]
    fig, ax = plotting.plot_trace(idata, var_names=["Cm_alpha", "Cm_q"])
    assert ax.shape == (2, 2)
    truth = inference.get_attrs(idata)["true_values"]["Cm_alpha"]
    assert any(np.allclose(ln.get_ydata(), truth) for ln in ax[0, 0].get_lines())
    _close(fig)
    fig, ax = plotting.plot_pair(idata)
    assert ax.shape == (6, 6) and not ax[0, 1].get_visible()
    _close(fig)
    fig, ax = plotting.plot_rank(idata, var_names=["Cz_alpha"])
    assert len(ax) == 1
    _close(fig)
    with pytest.raises(ParameterError, match="unknown parameter"):
        plotting.plot_trace(idata, var_names=["omega_9"])
    with pytest.raises(InputError, match="labels"):
        plotting.plot_forest([idata], labels=["a", "b"])


@pytest.mark.slow
def test_cli_plot_writes_images_and_names_errors(fits, tmp_path, capsys):
    files = []
    for k in ("full / mcmc / c3", "rigid / fd-mle / c3"):
        files.append(str(inference.save_netcdf(fits[k], tmp_path / (k.replace(" / ", "_") + ".nc"))))
    for kind, args in [("forest", files), ("ppc", files), ("trace", files[:1]),
                       ("pair", files[:1]), ("rank", files[:1])]:
        out = tmp_path / f"{kind}.png"
        sel = ["--output", "a_z"] if kind == "ppc" else ["--var", "Cm_alpha"]
        assert cli_main(["plot", kind, *args, "--out", str(out), "--dpi", "40", *sel]) == 0
        assert out.read_bytes()[:8] == PNG
    capsys.readouterr()
    assert cli_main(["plot", "trace", *files, "--out", str(tmp_path / "x.png")]) == 1
    assert "shows one result" in capsys.readouterr().err
    assert cli_main(["plot", "forest", str(tmp_path / "none.nc"), "--out",
                     str(tmp_path / "x.png")]) == 1
    assert "file not found" in capsys.readouterr().err
    assert cli_main(["plot", "forest", *files, "--out", str(tmp_path / "x.bmp")]) == 1
    assert "unsupported image type" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.slow
def test_uncertainty_comparison_example_runs_quick(tmp_path, capsys):
    mod = load_example("uncertainty_comparison")
    assert mod.main(["--quick", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert (tmp_path / "forest.png").read_bytes()[:8] == PNG
    assert (tmp_path / "ppc_c3.png").read_bytes()[:8] == PNG
    for word in ("CRB std", "post std", "|err|/std", "PSIS-LOO", "residualized", "truncated"):
        assert word in text
    lines = [ln for ln in text.splitlines() if ln.startswith(("C2 ", "C3 "))]
    assert len(lines) == 2 * 4 * 6
