"""The levels of the swept parameters: grids, and seeded random draws.

Random draws go through the inverse cumulative distribution of each parameter from uniform
numbers in [0, 1): independent ones from ``numpy.random.default_rng(seed)`` (PCG64, the same
numbers on every platform and numpy version that keeps the PCG64 stream), or a Latin hypercube
(:class:`scipy.stats.qmc.LatinHypercube`, stratified: every one of the ``samples`` equal-
probability slices of each parameter holds exactly one draw). A normal distribution is truncated
to ``[low, high]`` exactly (inverse CDF between the bounds' probabilities), not by rejection, so
the draws never depend on how many were rejected.

``method = "sobol"``: Saltelli's design for first-order and total Sobol' indices
(:func:`SALib.sample.sobol.sample`, scrambled Sobol' sequence, ``calc_second_order = False``):
``samples`` base points give ``samples x (d + 2)`` points in SALib's order (A, the d A_B^i, B),
which :mod:`exo_cli.analysis.sensitivity` hands back to :func:`SALib.analyze.sobol.analyze`.
SALib draws on [0, 1); each parameter's distribution is applied afterwards, as for the other methods.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from exo_cli.errors import ConfigError, ExoError
from exo_cli.sweep.spec import ResolvedParameter, SamplingSpec


def grid_levels(p: ResolvedParameter, source: str = "") -> list[Any]:
    """The levels of a grid parameter, in order (converted as the protocol holds them)."""
    s = p.spec
    if s.values is not None:
        return [p.convert(v) for v in s.values]
    assert s.start is not None and s.stop is not None and s.num is not None
    spread = np.geomspace if s.spacing == "log" else np.linspace
    raw = spread(s.start, s.stop, s.num)
    levels = [p.convert(float(v)) for v in raw]
    if len(set(levels)) != len(levels):
        where = f"{source}: " if source else ""
        raise ConfigError(
            f"{where}{p.where}: start/stop/num gives repeated integer values for '{p.column}'; "
            "list them (values = [...])."
        )
    return levels


def uniform_draws(n: int, d: int, sampling: SamplingSpec) -> np.ndarray:
    """``(n, d)`` numbers in [0, 1) from ``sampling.seed`` by ``sampling.method`` (Sobol': ``n``
    base samples, ``n x (d + 2)`` rows)."""
    if sampling.method == "sobol":
        return sobol_unit_design(n, d, sampling.seed)
    if sampling.method == "latin-hypercube":
        from scipy.stats import qmc

        try:
            engine = qmc.LatinHypercube(d=d, rng=np.random.default_rng(sampling.seed))
        except TypeError:  # scipy < 1.15 names the generator ``seed``
            engine = qmc.LatinHypercube(d=d, seed=np.random.default_rng(sampling.seed))
        return np.asarray(engine.random(n), dtype=np.float64)
    return np.random.default_rng(sampling.seed).random((n, d))


def sobol_unit_design(n: int, d: int, seed: int) -> np.ndarray:
    """Saltelli's design on the unit cube: ``n x (d + 2)`` rows (SALib.sample.sobol)."""
    import warnings

    try:
        from SALib.sample import sobol
    except ModuleNotFoundError:
        raise ExoError(
            "a Sobol' sweep ([sampling] method = \"sobol\") needs SALib: pip install 'exo-cli[sweep]'."
        ) from None

    problem = {"num_vars": d, "names": [f"x{i}" for i in range(d)], "bounds": [[0.0, 1.0]] * d}
    with warnings.catch_warnings():  # SALib warns when n is not a power of 2 (the balance of the sequence)
        warnings.simplefilter("ignore")
        x = sobol.sample(problem, n, calc_second_order=False, scramble=True, seed=seed)
    out: np.ndarray = np.clip(np.asarray(x, dtype=np.float64), 0.0, np.nextafter(1.0, 0.0))
    return out


def transform(p: ResolvedParameter, u: np.ndarray) -> np.ndarray:
    """Uniform numbers ``u`` in [0, 1) mapped through ``p``'s distribution (inverse CDF)."""
    s = p.spec
    lo, hi = float(s.low), float(s.high)  # type: ignore[arg-type]
    if s.distribution == "uniform":
        x = lo + u * (hi - lo)
    elif s.distribution == "log-uniform":
        x = np.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    else:
        from scipy.special import ndtr, ndtri

        mean, sd = float(s.mean), float(s.sd)  # type: ignore[arg-type]
        a, b = ndtr((lo - mean) / sd), ndtr((hi - mean) / sd)
        q = np.clip(a + u * (b - a), np.finfo(float).tiny, 1.0 - np.finfo(float).epsneg)
        x = mean + sd * ndtri(q)
    out: np.ndarray = np.clip(np.asarray(x, dtype=np.float64), lo, hi)
    return out


def random_levels(params: Sequence[ResolvedParameter], sampling: SamplingSpec) -> list[tuple[Any, ...]]:
    """``sampling.samples`` joint draws of the random parameters (one tuple per draw, in the
    parameters' order), converted as the protocol holds them."""
    if not params:
        return [()]
    n = int(sampling.samples or 0)
    u = uniform_draws(n, len(params), sampling)
    cols = [transform(p, u[:, j]) for j, p in enumerate(params)]
    return [tuple(p.convert(float(c[i])) for p, c in zip(params, cols, strict=True)) for i in range(u.shape[0])]


def level_bounds(p: ResolvedParameter) -> list[Any]:
    """The extreme levels of a random parameter (to validate before drawing)."""
    return [p.convert(float(p.spec.low)), p.convert(float(p.spec.high))]  # type: ignore[arg-type]


def point_values(
    params: Sequence[ResolvedParameter], sampling: SamplingSpec | None, source: str = ""
) -> Iterator[dict[str, Any]]:
    """Every point of the sweep as ``{column: level}``: the grid parameters' combinations (the
    first parameter varying slowest) times the random draws (innermost)."""
    grids = [p for p in params if p.kind == "grid"]
    randoms = [p for p in params if p.kind == "random"]
    levels = [grid_levels(p, source) for p in grids]
    draws = random_levels(randoms, sampling) if randoms and sampling else [()]
    for combo in itertools.product(*levels):
        for draw in draws:
            values = {p.column: v for p, v in zip(grids, combo, strict=True)}
            values.update({p.column: v for p, v in zip(randoms, draw, strict=True)})
            yield {p.column: values[p.column] for p in params}


def count_points(params: Sequence[ResolvedParameter], sampling: SamplingSpec | None) -> int:
    """How many points :func:`point_values` yields (without drawing them)."""
    n = 1
    for p in params:
        if p.kind == "grid":
            n *= len(p.spec.values) if p.spec.values is not None else int(p.spec.num or 1)
    randoms = sum(p.kind == "random" for p in params)
    if randoms and sampling is not None:
        n *= int(sampling.samples or 0) * (randoms + 2 if sampling.method == "sobol" else 1)
    return n
