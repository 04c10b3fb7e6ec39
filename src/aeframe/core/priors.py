"""Prior distributions for parameters. Vectorized ``logpdf`` so a whole walker ensemble is one call."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ParameterError


class Prior(ABC):
    """A proper univariate prior. Subclasses are plain dataclasses (round-trip via :meth:`to_dict`)."""

    kind: str = ""

    @abstractmethod
    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Log density at ``x`` (any shape); ``-inf`` outside the support."""

    @abstractmethod
    def sample(self, rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
        """Draw from the prior."""

    @property
    @abstractmethod
    def support(self) -> tuple[float, float]:
        """Interval of positive density."""

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.__dict__}


@dataclass
class Uniform(Prior):
    """Flat density on ``[lower, upper]`` (both finite)."""

    lower: float
    upper: float
    kind = "uniform"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lower) and math.isfinite(self.upper) and self.lower < self.upper):
            raise ParameterError(f"uniform prior needs finite lower < upper, got "
                                 f"[{self.lower}, {self.upper}]", field="prior",
                                 fix="give finite bounds")

    def logpdf(self, x):
        x = np.asarray(x, dtype=float)
        inside = (x >= self.lower) & (x <= self.upper)
        return np.where(inside, -math.log(self.upper - self.lower), -np.inf)

    def sample(self, rng, size):
        return rng.uniform(self.lower, self.upper, size)

    @property
    def support(self):
        return (self.lower, self.upper)


@dataclass
class Normal(Prior):
    """Gaussian ``N(mean, std²)``, e.g. a wind-tunnel value with its uncertainty."""

    mean: float
    std: float
    kind = "normal"

    def __post_init__(self) -> None:
        if not self.std > 0:
            raise ParameterError(f"normal prior std must be > 0, got {self.std}", field="prior.std",
                                 fix="give a positive standard deviation")

    def logpdf(self, x):
        z = (np.asarray(x, dtype=float) - self.mean) / self.std
        return -0.5 * z * z - math.log(self.std * math.sqrt(2 * math.pi))

    def sample(self, rng, size):
        return rng.normal(self.mean, self.std, size)

    @property
    def support(self):
        return (-math.inf, math.inf)


@dataclass
class LogNormal(Prior):
    """Log-normal for positive quantities: ``log x ~ N(log(median), sigma²)``."""

    median: float
    sigma: float
    kind = "lognormal"

    def __post_init__(self) -> None:
        if not (self.median > 0 and self.sigma > 0):
            raise ParameterError("log-normal prior needs median > 0 and sigma > 0", field="prior",
                                 fix="use it only for positive quantities")

    def logpdf(self, x):
        x = np.asarray(x, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            lx = np.log(np.where(x > 0, x, np.nan))
            z = (lx - math.log(self.median)) / self.sigma
            out = -0.5 * z * z - lx - math.log(self.sigma * math.sqrt(2 * math.pi))
        return np.where(x > 0, out, -np.inf)

    def sample(self, rng, size):
        return self.median * np.exp(rng.normal(0.0, self.sigma, size))

    @property
    def support(self):
        return (0.0, math.inf)


PRIOR_KINDS: dict[str, type[Prior]] = {"uniform": Uniform, "normal": Normal, "lognormal": LogNormal}


def prior_from_dict(spec: Mapping[str, Any], *, where: str = "prior") -> Prior:
    """Build a prior from a TOML/JSON table such as ``{kind = "normal", mean = -2.9, std = 0.3}``."""
    spec = dict(spec)
    kind = spec.pop("kind", None)
    if kind not in PRIOR_KINDS:
        raise ParameterError(f"unknown prior kind {kind!r}", field=f"{where}.kind",
                             fix=f"use one of {sorted(PRIOR_KINDS)}")
    try:
        return PRIOR_KINDS[kind](**spec)
    except TypeError as exc:
        raise ParameterError(f"bad arguments for a {kind} prior: {exc}", field=where,
                             fix=f"give exactly the fields of {PRIOR_KINDS[kind].__name__}") from None
