"""Frequency data whose input columns are in another order than the model's inputs (or lack
the model's constant inputs) are fitted column by column against the right inputs, by every
frequency-domain caller (``as_frequency_data`` reorders them once); a mismatched input set and
unequal ``point_weights`` under ``whitening`` are named errors; the fit report's frequency check
of a held record compares with what fd-mle fitted (the exact sampled response plus the
record's transient).

References: the flexwing aircraft file's derivatives (the truth of noise-free exact data), the
complex Gaussian log-likelihood of a zero residual written out with numpy, the same quantities
on the data in the model's own column order (a permutation of the columns must not change any
number), and the fit percentage of a noise-free record (100 % for the right model).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import aeframe
from aeframe.core.data import FrequencyResponseData
from aeframe.core.errors import InputError
from aeframe.estimation.frequency import FrequencyProblem, as_frequency_data, frequency_view
from aeframe.estimation.likelihood import sampling_likelihood
from aeframe.estimation.relaxation import per_derivative_adequacy
from aeframe.studies.fitting import frequency_check

SHUFFLED = ["wf_in", "bf", "wf_out"]
W = np.linspace(0.5, 30.0, 60)
SIGMA = 0.01


def _data(order, model=None):
    """The rigid flexwing's exact response with its columns in ``order`` (known noise, a
    coherence-shaped metadata array and units that tell the columns apart)."""
    m = model or aeframe.get_model("rigid", "flexwing")
    H = m.frequency_response(W)
    cols = [m.input_names.index(u) for u in order]
    # each input's own noise level and coherence (the model's index of the input)
    level = np.asarray(cols, dtype=float)[None, None, :] * np.ones(H[:, :, cols].shape)
    return FrequencyResponseData(W, H[:, :, cols], list(m.output_names), list(order),
                                 input_units=[f"rad:{u}" for u in order],
                                 noise_std=SIGMA * (1.0 + level),
                                 metadata={"source": "exact", "coherence": 0.9 + 0.01 * level})


def _start(**kw):
    ac = aeframe.load_aircraft("flexwing")
    start = {k: 0.8 * ac.derivatives[k] for k in ac.rigid_derivative_names()}
    return aeframe.get_model("rigid", "flexwing", values=start, **kw)


def test_columns_are_reordered_with_their_noise_units_and_metadata():
    m = aeframe.get_model("rigid", "flexwing")
    fd = as_frequency_data(_data(SHUFFLED), m)
    assert fd.input_names == m.input_names
    for j, u in enumerate(fd.input_names):
        k = m.input_names.index(u)
        np.testing.assert_array_equal(fd.response[:, :, j],
                                      m.frequency_response(W)[:, :, m.input_names.index(u)])
        np.testing.assert_allclose(fd.noise_std[:, :, j], SIGMA * (1 + k), rtol=1e-15)
        np.testing.assert_allclose(fd.metadata["coherence"][:, :, j], 0.9 + 0.01 * k,
                                   rtol=1e-15)
        assert fd.input_units[j] == f"rad:{u}"
    view, held = frequency_view(m, fd)
    assert view is m and held == []


def test_mcmc_likelihood_is_the_same_in_any_column_order():
    """At the truth the residual is zero: log L = -sum log(pi sigma^2) over every point (the
    reproduction: [wf_in, bf, wf_out] was an InputProjection on 'wf_in', residual RMS 1.07)."""
    m = aeframe.get_model("rigid", "flexwing")
    vals = []
    for order in (list(m.input_names), SHUFFLED):
        lik = sampling_likelihood(m, _data(order), "known")
        assert list(lik.model.input_names) == list(m.input_names)
        np.testing.assert_allclose(lik.residuals(m.theta0[None]), 0.0, atol=1e-12)
        vals.append(float(lik(m.theta0[None])[0]))
    std = _data(SHUFFLED).noise_std
    ref = -float(np.sum(np.log(np.pi * std**2)))
    assert vals[0] == pytest.approx(ref, rel=1e-12)
    assert vals[1] == pytest.approx(vals[0], rel=1e-12)


@pytest.mark.parametrize("estimator", ["fd-mle", "fre"])
def test_estimators_recover_the_truth_in_any_column_order(estimator):
    truth = aeframe.load_aircraft("flexwing").derivatives
    res = []
    for order in (list(_start().input_names), SHUFFLED):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = aeframe.get_estimator(estimator, noise="known").fit(_start(), _data(order))
        assert r.converged
        for n in r.parameter_names:
            assert r.estimates[n] == pytest.approx(truth[n], rel=1e-7, abs=1e-9), n
        res.append(r)
    for n in res[0].parameter_names:
        assert res[1].estimates[n] == pytest.approx(res[0].estimates[n], rel=1e-9, abs=1e-12)
        assert res[1].std[n] == pytest.approx(res[0].std[n], rel=1e-9)


def test_constant_inputs_on_multi_input_data():
    """biases=True adds a constant input the data have no column for: every column is fitted
    against its own input, the offsets and biases held (before: every column against 'bf',
    then "response has 5 outputs x 1 inputs")."""
    truth = aeframe.load_aircraft("flexwing").derivatives
    exact = aeframe.get_model("rigid", "flexwing")
    m = _start(biases=True)
    fd = as_frequency_data(_data(SHUFFLED, exact), m)
    view, held = frequency_view(m, fd)
    assert view.input_names == ["bf", "wf_in", "wf_out"]
    assert set(held) == {p for p in m.bias_parameters if p in m.free_names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = aeframe.get_estimator("fd-mle", noise="known").fit(m, _data(SHUFFLED, exact))
    assert r.converged
    for n in exact.free_names:
        assert r.estimates[n] == pytest.approx(truth[n], rel=1e-7, abs=1e-9), n


def test_relaxation_report_is_the_same_in_any_column_order():
    reports = []
    for order in (list(_start().input_names), SHUFFLED):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reports.append(per_derivative_adequacy(_start(), _data(order),
                                                   settings={"noise": "known"}))
    assert reports[0] is not None and reports[1] is not None
    a, b = reports[0]["parameters"], reports[1]["parameters"]
    assert set(a) == set(b) and a
    for n in a:
        for k, v in a[n].items():
            if isinstance(v, float):
                assert b[n][k] == pytest.approx(v, rel=1e-9, abs=1e-12), (n, k)
            else:
                assert b[n][k] == v, (n, k)


def test_mismatched_inputs_are_named_errors():
    m = aeframe.get_model("rigid", "flexwing")
    with pytest.raises(aeframe.core.errors.DataError, match="input"):
        as_frequency_data(_data(["bf", "wf_in"], None).select_outputs(["alpha"]), m)
    # a problem built on columns the model does not have in that order: named, not silent
    with pytest.raises(InputError) as err:
        FrequencyProblem(m, _data(SHUFFLED), "known")
    assert err.value.field == "input_names"
    one = aeframe.get_model("rigid", "c2")
    with pytest.raises(InputError) as err:
        FrequencyProblem(one, _data(["bf"]).select_outputs(["alpha", "q", "a_z"]), "known")
    assert err.value.field == "input_names"


def test_whitening_needs_point_weights_equal_across_a_blocks_outputs():
    m = aeframe.get_model("rigid", "flexwing")
    fd = _data(list(m.input_names))
    f, p, k = fd.response.shape
    L = np.broadcast_to(np.eye(p), (f, k, p, p)).copy()
    ok = np.ones((f, 1, k))
    FrequencyProblem(m, fd, "known", point_weights=ok, whitening=L)
    bad = np.ones((f, p, k))
    bad[3, 1, 0] = 0.5
    with pytest.raises(InputError) as err:
        FrequencyProblem(m, fd, "known", point_weights=bad, whitening=L)
    assert err.value.field == "point_weights"


def test_report_check_of_a_held_record_is_what_fdmle_fitted():
    """C2, noise-free, inputs held 'zoh' at 25 Hz, fitted by fd-mle on the record's bins (its
    transient estimated): the check's fit is > 99.9 % on every output (measured 100.0 %; with
    the continuous response and no transient, before: alpha 99.92, q 99.88, a_z 99.07 %; the
    sampled response without the transient 99.92 / 99.95 / 99.93 %)."""
    rec = aeframe.get_datasource("simulated-time", aircraft="c2", model="full",
                                 sample_rate=25.0, hold="zoh").load()
    fd = rec.to_frequency_data()
    m = aeframe.get_model("full", "c2")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = aeframe.get_estimator("fd-mle").fit(m, fd)
    assert r.info["transient"] == "estimated"
    m.parameters.set_values(r.estimates)
    check = frequency_check(m, fd, r.info)
    assert set(check.metrics) == {"alpha", "q", "a_z"}
    for name, met in check.metrics.items():
        assert met["fit_percent"] > 99.9, (name, met)
    # the predicted transform against the data's (noise-free: the same numbers)
    np.testing.assert_allclose(check.predicted, check.measured, rtol=1e-5,
                               atol=1e-6 * np.abs(check.measured).max())
