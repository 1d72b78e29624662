"""Draw N samples of an UncertaintySpec: plain random or Latin hypercube, from the spec's seed.

Every distribution is applied through its inverse CDF to a uniform u in [0, 1): one
column of u per parameter of the spec (in studies.montecarlo.spec.PARAMS order, so the file's
key order does not matter). Random: u i.i.d. from numpy's PCG64 seeded with the spec's
seed. Latin hypercube: per column, the N strata [i/N, (i+1)/N) in a random order, a
uniform point inside each. The whole N x P matrix is drawn once, before any chunking, so
the samples do not depend on how the run is split.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from numpy.typing import NDArray

from studies.montecarlo.spec import PARAMS, Dist, UncertaintySpec

F64 = NDArray[np.float64]
_P_EPS = 1e-15  # keeps a truncated normal's inverse CDF away from 0 and 1


@dataclass(frozen=True, kw_only=True)
class Samples:
    """values[param] is an array of N (trajectory.which: an index into the spec's choices)."""

    n: int
    values: dict[str, F64]

    def slice(self, lo: int, hi: int) -> Samples:
        return Samples(n=hi - lo, values={k: v[lo:hi].copy() for k, v in self.values.items()})

    def row(self, i: int) -> dict[str, float]:
        return {k: float(v[i]) for k, v in self.values.items()}


def uniforms(spec: UncertaintySpec, n: int, *, sampling: str | None = None, seed: int | None = None) -> F64:
    """The N x P matrix of u in [0, 1) (P = number of parameters in the spec)."""
    rng = np.random.default_rng(spec.seed if seed is None else seed)
    p = len(spec.dists)
    kind = spec.sampling if sampling is None else sampling
    if kind == "random":
        return rng.random((n, p))
    u = np.empty((n, p))
    for j in range(p):
        u[:, j] = (rng.permutation(n) + rng.random(n)) / n
    return u


def _transform(d: Dist, u: F64) -> F64:
    if d.dist == "fixed":
        return np.full(u.size, d.lo)
    if d.dist == "choice":
        k = len(d.values)
        idx = np.minimum(np.floor(u * k).astype(np.int64), k - 1)
        if PARAMS[d.param].kind == "name":
            return idx.astype(np.float64)
        return np.asarray(d.values, dtype=np.float64)[idx]
    if PARAMS[d.param].kind == "int":  # uniform over the integers lo..hi
        span = int(d.hi) - int(d.lo) + 1
        return (int(d.lo) + np.minimum(np.floor(u * span), span - 1)).astype(np.float64)
    if d.dist == "uniform":
        return np.clip(d.lo + u * (d.hi - d.lo), d.lo, d.hi)
    if d.dist == "loguniform":
        a, b = math.log(d.lo), math.log(d.hi)
        return np.clip(np.exp(a + u * (b - a)), d.lo, d.hi)
    nd = NormalDist(d.mean, d.std)
    c_lo, c_hi = nd.cdf(d.lo), nd.cdf(d.hi)
    ps = np.clip(c_lo + u * (c_hi - c_lo), _P_EPS, 1.0 - _P_EPS)
    inv = nd.inv_cdf
    return np.clip(np.fromiter((inv(float(q)) for q in ps), dtype=np.float64, count=ps.size), d.lo, d.hi)


def draw(spec: UncertaintySpec, n: int, *, sampling: str | None = None, seed: int | None = None) -> Samples:
    """N samples of every parameter the spec names (fixed ones included, as constants)."""
    u = uniforms(spec, n, sampling=sampling, seed=seed)
    return Samples(n=n, values={d.param: _transform(d, u[:, j]) for j, d in enumerate(spec.dists)})
