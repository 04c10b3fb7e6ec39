"""InferenceData for every estimator: the one module of aeframe that imports arviz.

Everything else in aeframe (diagnostics, plots, the estimators) asks this module for plain numpy
arrays and dicts. Both arviz lines are supported here and only here:

* arviz 0.x (Python 3.11): ``arviz.InferenceData``, ``from_dict(posterior=..., ...)``,
  ``hdi(hdi_prob=)``, ``loo`` giving ``elpd_loo``/``p_loo``, ``compare(ic=)``;
* arviz 1.x (Python >= 3.12): an xarray ``DataTree`` whose children are the groups,
  ``from_dict({group: {...}})``, ``hdi(prob=)``, ``loo`` giving ``elpd``/``p``, ``compare`` without
  ``ic`` and with the columns renamed.

The objects this module returns are whatever the installed arviz makes (so an arviz user gets the
native type), and every reader below accepts both. "InferenceData" in aeframe's docstrings means
either.

Layout of aeframe's InferenceData
---------------------------------
``posterior``
    One variable per free parameter, dims ``(chain, draw)``; for MCMC the chains are emcee's
    walkers. Noise parameters ``sigma_<output>`` (std of the complex noise) when the noise was
    sampled or marginalized (then drawn from its conditional posterior).
``sample_stats``
    ``lp`` (log posterior), ``log_lik`` (total log-likelihood), ``acceptance_rate`` (MCMC: fraction of
    accepted moves of that walker over the thinning window ending at the draw).
``log_likelihood``
    ``response``: pointwise log-likelihood, dims ``(chain, draw, omega, output, input)``, one term per
    complex frequency-response point, so PSIS-LOO treats each point as an observation.
``posterior_predictive``
    netCDF cannot store complex numbers, so every complex array is split into real variables
    ``<name>_re`` and ``<name>_im``: ``response_*`` are replicated data (model response plus a noise
    draw), ``model_*`` the noise-free model response (for Bode credible bands). Stored as float32.
``observed_data``
    ``response_re``, ``response_im``, dims ``(omega, output, input)``; ``constant_data`` holds
    ``noise_std`` when the data carry it.
``attrs``
    ``model``, ``estimator``, ``aircraft``, ``posterior_kind`` (``"mcmc"`` or ``"laplace"``),
    ``approximation``, ``noise_mode``, ``aeframe_version``, and JSON-encoded ``settings``,
    ``parameter_names``, ``units``, ``true_values``, ``eq4_prediction`` (Eq. 4 equivalent rigid
    derivatives of the aircraft, the note's prediction of a rigid model's estimates). Decode with
    :func:`get_attrs`.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import threading
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.data import FrequencyResponseData
from ..core.errors import DataError, InputError, ParameterError

#: attrs stored as JSON text (netCDF attributes hold only strings and numbers)
JSON_ATTRS = ("settings", "parameter_names", "units", "true_values", "eq4_prediction", "tau",
              "acceptance_fraction", "output_names", "noise_variance", "warnings", "fdmle")
_DIMS = ["omega", "output", "input"]


def _az() -> Any:
    """arviz, imported on first use with its 'undergoing a major refactor' notice silenced."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=FutureWarning)
        import arviz
    return arviz


def arviz_major() -> int:
    """The major version of the installed arviz (0 or 1)."""
    return int(str(_az().__version__).split(".")[0])


def _is_datatree(obj: Any) -> bool:
    return type(obj).__name__ == "DataTree"


def is_inference_data(obj: Any) -> bool:
    """Whether ``obj`` is an arviz InferenceData (0.x) or an xarray DataTree (arviz 1.x)."""
    return _is_datatree(obj) or (type(obj).__name__ == "InferenceData" and hasattr(obj, "groups"))


# -- attrs --------------------------------------------------------------------------------------
def _attr_value(v: Any) -> Any:
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, str | int | float):
        return v
    from ..core.io import _jsonable
    return json.dumps(_jsonable(v))


def encode_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """netCDF-safe attrs: containers become JSON strings, ``None`` values are dropped."""
    return {k: _attr_value(v) for k, v in attrs.items() if v is not None}


def get_attrs(idata: Any) -> dict[str, Any]:
    """The attrs of aeframe's InferenceData, JSON fields decoded."""
    raw = dict(getattr(idata, "attrs", None) or {})
    if not raw and has_group(idata, "posterior"):
        raw = dict(idata.posterior.attrs)
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if isinstance(v, np.generic):
            v = v.item()
        if k in JSON_ATTRS and isinstance(v, str):
            try:
                v = json.loads(v)
            except ValueError:
                pass
        out[k] = v
    return out


# -- building -----------------------------------------------------------------------------------
def _split(name: str, arr: np.ndarray, dtype=None) -> dict[str, np.ndarray]:
    arr = np.asarray(arr)
    re, im = arr.real, arr.imag
    if dtype is not None:
        re, im = re.astype(dtype), im.astype(dtype)
    return {f"{name}_re": re, f"{name}_im": im}


def build_inference_data(posterior: Mapping[str, np.ndarray], *,
                         sample_stats: Mapping[str, np.ndarray] | None = None,
                         pointwise_loglik: np.ndarray | None = None,
                         model_response: np.ndarray | None = None,
                         replicate: np.ndarray | None = None,
                         observed: FrequencyResponseData | None = None,
                         attrs: Mapping[str, Any] | None = None) -> Any:
    """Assemble aeframe's InferenceData (layout in the module docstring).

    Parameters
    ----------
    posterior
        ``{name: array (chain, draw)}``.
    sample_stats
        ``{name: array (chain, draw)}``.
    pointwise_loglik
        ``(chain, draw, n_freq, n_out, n_in)``.
    model_response, replicate
        Complex ``(chain, draw, n_freq, n_out, n_in)``.
    observed
        The data the posterior conditions on (gives the ``omega``/``output``/``input`` coords).
    attrs
        Metadata; containers are JSON-encoded.
    """
    az = _az()
    coords: dict[str, Any] = {}
    dims: dict[str, list[str]] = {}
    obs = const = ppc = None
    if observed is not None:
        coords = {"omega": np.asarray(observed.omega), "output": list(observed.output_names),
                  "input": list(observed.input_names)}
        obs = _split("response", observed.response)
        if observed.noise_std is not None:
            const = {"noise_std": np.asarray(observed.noise_std, dtype=float)}
    elif any(x is not None for x in (pointwise_loglik, model_response, replicate)):
        raise InputError("pointwise or predictive arrays need the observed data for their coords",
                         field="observed", fix="pass observed=FrequencyResponseData")
    ll = None if pointwise_loglik is None else {"response": np.asarray(pointwise_loglik, float)}
    if model_response is not None or replicate is not None:
        ppc = {}
        if replicate is not None:
            ppc.update(_split("response", replicate, np.float32))
        if model_response is not None:
            ppc.update(_split("model", model_response, np.float32))
    for group in (obs, const, ppc, ll):
        for k in group or {}:
            dims[k] = list(_DIMS)
    data = {"posterior": {k: np.asarray(v, dtype=float) for k, v in posterior.items()},
            "sample_stats": None if sample_stats is None else
            {k: np.asarray(v) for k, v in sample_stats.items()},
            "log_likelihood": ll, "posterior_predictive": ppc, "observed_data": obs,
            "constant_data": const}
    data = {k: v for k, v in data.items() if v is not None}
    enc = encode_attrs(attrs or {})
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=FutureWarning)
        warnings.filterwarnings("ignore", message=".*More chains.*than draws.*")
        warnings.filterwarnings("ignore", message=".*chain dimension to be longer than draw.*")
        if arviz_major() >= 1:
            idata = az.from_dict(data, coords=coords or None, dims=dims or None)
            # arviz 1.x keeps creation metadata per group; aeframe's attrs live on the root node
            # (where get_attrs reads them and netCDF keeps them) and on the posterior, as in 0.x
            idata.attrs.update(enc)
            idata["posterior"].attrs.update(enc)
        else:
            idata = az.from_dict(**data, coords=coords or None, dims=dims or None, attrs=enc)
    return idata


def as_inference_data(obj: Any, **kwargs: Any) -> Any:
    """InferenceData from an InferenceData, a result, or a netCDF path."""
    if is_inference_data(obj):
        return obj
    if isinstance(obj, str | Path):
        return load_netcdf(obj)
    if hasattr(obj, "parameter_names") and hasattr(obj, "covariance"):
        return obj.to_inference_data(**kwargs)
    raise InputError(f"cannot make InferenceData from {type(obj).__name__}", field="idata",
                     fix="pass an EstimationResult, an InferenceData or a .nc path")


# -- persistence --------------------------------------------------------------------------------
def save_netcdf(obj: Any, path: str | Path) -> Path:
    """Write a result's (or an InferenceData's) InferenceData to netCDF (h5netcdf), atomically."""
    from ..core.io import atomic_write
    idata = as_inference_data(obj)
    path = Path(path)

    def write(tmp: Path) -> None:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=FutureWarning)
            idata.to_netcdf(str(tmp), engine="h5netcdf")
    return atomic_write(path, write)


def _group_dataset(idata: Any, group: str) -> Any:
    """The ``xarray.Dataset`` of one group, for either arviz line."""
    node = idata[group]
    return node.to_dataset() if _is_datatree(node) else node


def _layout(idata: Any) -> tuple:
    """What fixes an InferenceData's HDF5 layout: per group the variables (name, dims, shape,
    dtype) and attr names, and the root attr names. Values are not part of it."""
    def attr_key(attrs: Mapping[str, Any]) -> tuple:
        return tuple(sorted((k, type(v).__name__) for k, v in attrs.items()))
    out = []
    for g in groups(idata):
        ds = _group_dataset(idata, g)
        out.append((g, tuple((str(k), v.dims, v.shape, v.dtype.str)
                             for k, v in sorted(ds.variables.items())), attr_key(ds.attrs)))
    return tuple(out), attr_key(dict(getattr(idata, "attrs", None) or {}))


def _contents(idata: Any) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
    """The values by HDF5 path (``posterior/Cm_q``) and the attrs by group path (``""`` = root)."""
    values: dict[str, np.ndarray] = {}
    attrs: dict[str, dict[str, Any]] = {"": dict(getattr(idata, "attrs", None) or {})}
    for g in groups(idata):
        ds = _group_dataset(idata, g)
        for name, var in ds.variables.items():
            vals = var.values
            # xarray stores str coords as variable-length strings
            values[f"{g}/{name}"] = vals.astype(object) if vals.dtype.kind == "U" else vals
        attrs[g] = dict(ds.attrs)
    return values, attrs


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape \
            and bool(np.all(a == b))
    return type(a) is type(b) and a == b


@dataclass
class _Template:
    """An h5netcdf-written file image and the values and attrs it holds."""

    image: bytes
    values: dict[str, np.ndarray]
    attrs: dict[str, dict[str, Any]]


#: templates by layout, per process (a study has a few layouts: one per model x estimator);
#: bounded so a long-lived process does not grow without limit
_TEMPLATES: dict[tuple, _Template] = {}
_MAX_TEMPLATES = 32
_IMAGE_IDS = itertools.count()
_TEMPLATES_LOCK = threading.Lock()


def _fill_template(t: _Template, values: Mapping[str, np.ndarray],
                   attrs: Mapping[str, Mapping[str, Any]]) -> bytes:
    """The template's file with ``values`` and ``attrs`` where they differ from its own.

    Datasets are overwritten in place (same shape and dtype: the layout says so) and attrs are
    set through h5netcdf's own attribute encoder, so the file reads back as what h5netcdf writes;
    only where HDF5 places the bytes differs."""
    import h5py
    from h5netcdf.attrs import Attributes
    # an in-memory (core driver) copy of the image: no file, no Python file-object callbacks
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fapl_core(backing_store=False)
    fapl.set_file_image(t.image)
    # a name of its own: HDF5 identifies open files by name, and threads may fill at once
    name = f"aeframe-{os.getpid()}-{next(_IMAGE_IDS)}.nc".encode()
    fid = h5py.h5f.open(name, h5py.h5f.ACC_RDWR, fapl=fapl)
    with h5py.File(fid) as f:
        for path, vals in values.items():
            if not _same(vals, t.values[path]):
                f[path][...] = vals
        for g, new in attrs.items():
            old = t.attrs[g]
            changed = [k for k, v in new.items() if not _same(v, old[k])]
            if changed:
                enc = Attributes((f[g] if g else f).attrs, lambda dtype: None, h5py)
                for k in changed:
                    enc[k] = new[k]
        f.flush()
        return fid.get_file_image()


def netcdf_bytes(obj: Any) -> bytes:
    """The InferenceData of ``obj`` as the bytes of a netCDF (HDF5) file, what
    :func:`save_netcdf` writes, readable by ``arviz.from_netcdf``.

    h5netcdf's cost is per variable and group (dimension scales, attribute bookkeeping: ~100 ms
    for a 6-parameter posterior), not per byte. The first InferenceData of a layout
    (:func:`_layout`: groups, variables, shapes, dtypes, attr names and types) is written with
    h5netcdf and kept as a template; later ones of the same layout copy it and overwrite, with
    h5py, the values and attrs that differ. Studies write hundreds of files of a few layouts.
    """
    import tempfile
    idata = as_inference_data(obj)
    key = _layout(idata)
    values, attrs = _contents(idata)
    t = _TEMPLATES.get(key)
    if t is not None:
        try:
            return _fill_template(t, values, attrs)
        except (KeyError, TypeError, ValueError, OSError):
            # a layout this does not cover (a container it cannot fill in place): write it whole
            _TEMPLATES.pop(key, None)
    with tempfile.TemporaryDirectory() as tmp:
        image = save_netcdf(idata, Path(tmp) / "result.nc").read_bytes()
    with _TEMPLATES_LOCK:                # threaded executors share the module
        if len(_TEMPLATES) >= _MAX_TEMPLATES:
            _TEMPLATES.pop(next(iter(_TEMPLATES)))
        _TEMPLATES[key] = _Template(image, values, attrs)
    return image


def load_netcdf(path: str | Path) -> Any:
    """Read an InferenceData written by :func:`save_netcdf` (fully into memory)."""
    path = Path(path)
    if not path.exists():
        raise DataError("file not found", source=str(path), fix="check the path")
    az = _az()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=FutureWarning)
            if arviz_major() >= 1:
                idata = az.from_netcdf(str(path), engine="h5netcdf")
                idata.load()
            else:
                idata = az.from_netcdf(str(path))
                for g in idata.groups():
                    getattr(idata, g).load()
    except Exception as exc:
        raise DataError(f"not a readable InferenceData netCDF file ({type(exc).__name__}: {exc})",
                        source=str(path), fix="write it with aeframe.inference.save_netcdf") from None
    if not has_group(idata, "posterior"):
        raise DataError("the file has no posterior group", source=str(path), field="posterior",
                        fix="save the InferenceData of an estimation result")
    return idata


# -- access as numpy ----------------------------------------------------------------------------
def groups(idata: Any) -> list[str]:
    """The group names (``posterior``, ``sample_stats``, ...) of either arviz line's container."""
    if _is_datatree(idata):
        return [str(k) for k in idata.children]
    return list(idata.groups())


def has_group(idata: Any, name: str) -> bool:
    """Whether the container has the group ``name``."""
    return name in groups(idata)


def parameter_names(idata: Any) -> list[str]:
    """Estimated parameters in result order (noise parameters excluded)."""
    names = get_attrs(idata).get("parameter_names")
    if isinstance(names, list):
        return [str(n) for n in names]
    return [str(n) for n in idata.posterior.data_vars if not str(n).startswith("sigma_")]


def posterior_draws(idata: Any, var_names: Sequence[str] | None = None,
                    group: str = "posterior") -> dict[str, np.ndarray]:
    """``{name: array (chain, draw)}`` of the named scalar variables."""
    if not has_group(idata, group):
        raise InputError(f"the InferenceData has no {group} group", field=group,
                         fix=f"groups present: {groups(idata)}")
    ds = getattr(idata, group)
    names = list(var_names) if var_names is not None else (
        parameter_names(idata) if group == "posterior" else [str(n) for n in ds.data_vars])
    missing = [n for n in names if n not in ds.data_vars]
    if missing:
        raise ParameterError(f"not in the {group} group: {missing}", field="var_names",
                             fix=f"use some of {[str(n) for n in ds.data_vars]}")
    return {n: np.asarray(ds[n].transpose("chain", "draw", ...).values) for n in names}


def observed_data(idata: Any) -> FrequencyResponseData | None:
    """The observed frequency responses, or ``None`` when the group is absent."""
    if not has_group(idata, "observed_data"):
        return None
    ds = idata.observed_data
    H = ds["response_re"].transpose(*_DIMS).values + 1j * ds["response_im"].transpose(*_DIMS).values
    std = None
    if has_group(idata, "constant_data") and "noise_std" in idata.constant_data:
        std = idata.constant_data["noise_std"].transpose(*_DIMS).values
    at = get_attrs(idata)
    meta = {"source": f"observed data of {at.get('model', '?')}/{at.get('estimator', '?')}"}
    if "aircraft" in at:
        meta["aircraft"] = at["aircraft"]
    return FrequencyResponseData(ds["omega"].values, H, [str(x) for x in ds["output"].values],
                                 [str(x) for x in ds["input"].values], noise_std=std, metadata=meta)


def predictive(idata: Any, kind: str = "model") -> np.ndarray | None:
    """Complex posterior-predictive array ``(chain, draw, n_freq, n_out, n_in)``: ``kind="model"``
    (noise-free model response) or ``"replicate"`` (replicated data); ``None`` if absent."""
    if kind not in ("model", "replicate"):
        raise InputError(f"unknown predictive kind {kind!r}", field="kind",
                         fix="use 'model' or 'replicate'")
    if not has_group(idata, "posterior_predictive"):
        return None
    name = "model" if kind == "model" else "response"
    ds = idata.posterior_predictive
    if f"{name}_re" not in ds:
        return None
    order = ("chain", "draw", *_DIMS)
    return (ds[f"{name}_re"].transpose(*order).values.astype(float)
            + 1j * ds[f"{name}_im"].transpose(*order).values.astype(float))


def pointwise_log_likelihood(idata: Any) -> np.ndarray | None:
    """``(chain, draw, n_freq, n_out, n_in)`` pointwise log-likelihood, or ``None``."""
    if not has_group(idata, "log_likelihood"):
        return None
    return idata.log_likelihood["response"].transpose("chain", "draw", *_DIMS).values


# -- statistics (arviz wrappers returning plain dicts) ------------------------------------------
def _per_var(ds: Any) -> dict[str, float]:
    return {str(k): float(v.values) for k, v in ds.data_vars.items()}


def rhat(idata: Any, var_names: Sequence[str] | None = None) -> dict[str, float]:
    """Rank-normalized split R-hat per parameter."""
    return _per_var(_az().rhat(idata, var_names=_vars(idata, var_names)))


def ess(idata: Any, var_names: Sequence[str] | None = None, method: str = "bulk") -> dict[str, float]:
    """Effective sample size per parameter (``method`` ``"bulk"`` or ``"tail"``)."""
    return _per_var(_az().ess(idata, var_names=_vars(idata, var_names), method=method,
                              **_tail_prob(method)))


def _tail_prob(method: str) -> dict[str, Any]:
    """arviz 1.x's tail ESS needs its quantiles spelled out; 0.x's default is (0.05, 0.95)."""
    return {"prob": (0.05, 0.95)} if method == "tail" and arviz_major() >= 1 else {}


def mcse(idata: Any, var_names: Sequence[str] | None = None, method: str = "mean") -> dict[str, float]:
    """Monte-Carlo standard error per parameter (``method`` ``"mean"``, ``"sd"``, ...)."""
    return _per_var(_az().mcse(idata, var_names=_vars(idata, var_names), method=method))


def hdi_table(idata: Any, var_names: Sequence[str] | None = None, prob: float = 0.94
        ) -> dict[str, tuple[float, float]]:
    """Highest-density interval per parameter."""
    key = "prob" if arviz_major() >= 1 else "hdi_prob"
    ds = _az().hdi(idata, var_names=_vars(idata, var_names), **{key: prob})
    return {str(k): (float(v.values[0]), float(v.values[1])) for k, v in ds.data_vars.items()}


def sample_hdi(samples: np.ndarray, prob: float = 0.94) -> tuple[float, float]:
    """Highest-density interval of a plain 1-D sample (the shortest interval holding ``prob`` of
    the sorted draws; arviz's algorithm for unimodal samples)."""
    x = np.sort(np.ravel(np.asarray(samples, dtype=float)))
    n = x.size
    if n < 2:
        return (float(x[0]), float(x[0])) if n else (math.nan, math.nan)
    m = max(1, int(math.floor(prob * n)))
    widths = x[m:] - x[: n - m]
    i = int(np.argmin(widths))
    return float(x[i]), float(x[i + m])


def chain_diagnostics(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R-hat, bulk ESS and tail ESS of plain draws ``(chain, draw, k)``, each ``(k,)``."""
    az = _az()
    x = np.asarray(x, dtype=float)
    out = np.empty((3, x.shape[-1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i in range(x.shape[-1]):
            xi = x[..., i]
            out[0, i] = az.rhat(xi)
            out[1, i] = az.ess(xi, method="bulk")
            out[2, i] = az.ess(xi, method="tail", **_tail_prob("tail"))
    return out[0], out[1], out[2]


def _vars(idata: Any, var_names: Sequence[str] | None) -> list[str]:
    return list(var_names) if var_names is not None else parameter_names(idata)


def summary(idata: Any, var_names: Sequence[str] | None = None, hdi_prob: float = 0.94
            ) -> dict[str, dict[str, float]]:
    """Per parameter: mean, median, sd, hdi_low, hdi_high, mcse_mean, mcse_sd, ess_bulk, ess_tail,
    r_hat (arviz's estimators, applied to plain arrays: much faster than on the Dataset)."""
    az = _az()
    names = _vars(idata, var_names)
    d = posterior_draws(idata, names)
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for n in names:
            x = np.asarray(d[n], dtype=float)
            flat = x.ravel()
            lo, hi = sample_hdi(flat, hdi_prob)
            out[n] = {"mean": float(flat.mean()), "median": float(np.median(flat)),
                      "sd": float(flat.std(ddof=1)) if flat.size > 1 else math.nan,
                      "hdi_low": lo, "hdi_high": hi,
                      "mcse_mean": float(az.mcse(x, method="mean")),
                      "mcse_sd": float(az.mcse(x, method="sd")),
                      "ess_bulk": float(az.ess(x, method="bulk")),
                      "ess_tail": float(az.ess(x, method="tail", **_tail_prob("tail"))),
                      "r_hat": float(az.rhat(x))}
    return out


@dataclass
class LooResult:
    """PSIS-LOO of one InferenceData."""

    elpd: float
    se: float
    p_loo: float
    pareto_k: np.ndarray
    good_k: float
    n_bad: int
    warnings: list[str] = field(default_factory=list)


def _captured(fn, *args, **kwargs):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        out = fn(*args, **kwargs)
    msgs = [str(w.message) for w in rec
            if not issubclass(w.category, FutureWarning | DeprecationWarning)]
    return out, list(dict.fromkeys(msgs))


def _need_loglik(idata: Any, label: str) -> None:
    if not has_group(idata, "log_likelihood"):
        raise InputError(f"{label} has no log_likelihood group, so PSIS-LOO is undefined",
                         field="log_likelihood",
                         fix="for a point estimator, convert with to_inference_data(model=..., data=...)")


def loo(idata: Any, label: str = "InferenceData") -> LooResult:
    """PSIS-LOO (``az.loo``) with arviz's warnings captured, not printed."""
    _need_loglik(idata, label)
    res, msgs = _captured(_az().loo, idata, pointwise=True)
    k = np.asarray(res.pareto_k).ravel()
    good = float(getattr(res, "good_k", 0.7))
    if arviz_major() >= 1:
        elpd, p_loo = res.elpd, res.p
    else:
        elpd, p_loo = res.elpd_loo, res.p_loo
    return LooResult(float(elpd), float(res.se), float(p_loo), k, good, int(np.sum(k > good)), msgs)


def compare(idatas: Mapping[str, Any]) -> tuple[Any, list[str]]:
    """``az.compare`` (PSIS-LOO, stacking weights) of several InferenceData.

    Returns
    -------
    table : pandas.DataFrame
        arviz's comparison table with arviz 0.x's column names on either line (rank, elpd_loo,
        p_loo, elpd_diff, weight, se, dse, warning).
    warnings : list of str
        arviz's warnings, captured.
    """
    for k, v in idatas.items():
        _need_loglik(v, repr(k))
    if arviz_major() >= 1:
        table, msgs = _captured(_az().compare, dict(idatas))
        table = table.rename(columns={"elpd": "elpd_loo", "p": "p_loo"})
    else:
        table, msgs = _captured(_az().compare, dict(idatas), ic="loo")
    return table, msgs


__all__ = [
    "JSON_ATTRS",
    "arviz_major",
    "is_inference_data",
    "encode_attrs",
    "get_attrs",
    "build_inference_data",
    "as_inference_data",
    "save_netcdf",
    "netcdf_bytes",
    "load_netcdf",
    "groups",
    "has_group",
    "parameter_names",
    "posterior_draws",
    "observed_data",
    "predictive",
    "pointwise_log_likelihood",
    "rhat",
    "ess",
    "mcse",
    "hdi_table",
    "sample_hdi",
    "chain_diagnostics",
    "summary",
    "LooResult",
    "loo",
    "compare",
]
