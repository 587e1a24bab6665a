"""Virtual-spring linearity (design/metrics.md "Virtual-spring linearity"; paper Fig. 12).

Least squares of ``force`` on x = sin(``trunk_angle``): ``slope_n``, ``intercept_n``, ``r2``;
the same for ``force_ref`` (the desired spring); ``slope_ratio`` = force slope / force_ref slope;
``slope_deviation_pct`` = 100 (force slope - K) / K against the protocol's stiffness gain K (paper
eq. 14: K = 200 N).

The fit uses centred sums (:class:`Moments`), which pool exactly across files (Chan et al.'s
parallel update), so a pooled fit equals the fit over the concatenated samples.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from exo_cli.analysis._common import FloatArray, columns, num

#: the paper's stiffness gain (eq. 14, Sec. VI-B), used when a trial's config does not say
PAPER_STIFFNESS_N = 200.0
#: where a resolved config may hold the controller's impedance block (the runner nests the
#: protocol under "protocol"; the first one present wins)
IMPEDANCE_CONFIG_PATHS = (("protocol", "controller", "impedance"), ("controller", "impedance"))


def _dot(a: FloatArray, b: FloatArray) -> float:
    """sum(a * b) by numpy's own loop: a BLAS dot wakes OpenBLAS's threads, which cost up to
    15 ms per call on a 2-core machine."""
    return float(np.einsum("i,i->", a, b))


def _sum1(a: FloatArray) -> float:
    return float(np.einsum("i->", a))


@dataclass(frozen=True)
class LineFit:
    """y = slope_n x + intercept_n, with the coefficient of determination r2."""

    slope_n: float
    intercept_n: float
    r2: float
    n: int

    def to_dict(self) -> dict[str, float | None]:
        return {"slope_n": num(self.slope_n), "intercept_n": num(self.intercept_n), "r2": num(self.r2)}


@dataclass(frozen=True)
class Moments:
    """Count, means and centred second moments of (x, y): what a least-squares line needs."""

    n: int = 0
    mean_x: float = 0.0
    mean_y: float = 0.0
    sxx: float = 0.0
    syy: float = 0.0
    sxy: float = 0.0

    @classmethod
    def from_arrays(cls, x: FloatArray, y: FloatArray) -> Moments:
        if x.size == 0:
            return cls()
        mx = float(np.mean(x))
        my = float(np.mean(y))
        dx = x - mx
        dy = y - my
        return cls(int(x.size), mx, my, _dot(dx, dx), _dot(dy, dy), _dot(dx, dy))

    @classmethod
    def from_shared_x(cls, x: FloatArray, *ys: FloatArray) -> list[Moments]:
        """Moments of (x, y) for several y against one x, from raw sums without temporaries:
        Sxy = sum(x y) - n mean(x) mean(y). For trial signals (|mean| of the order of the SD)
        this loses under one digit against centring first; :meth:`from_arrays` centres."""
        n = int(x.size)
        if n == 0:
            return [cls() for _ in ys]
        mx = _sum1(x) / n
        sxx = _dot(x, x) - n * mx * mx
        out = []
        for y in ys:
            my = _sum1(y) / n
            syy = _dot(y, y) - n * my * my
            sxy = _dot(x, y) - n * mx * my
            out.append(cls(n, mx, my, max(sxx, 0.0), max(syy, 0.0), sxy))
        return out

    @classmethod
    def from_sums(
        cls, n: int, sx: float, sxx: float, sy: float, syy: float, sxy: float, x0: float = 0.0, y0: float = 0.0
    ) -> Moments:
        """Moments from raw sums (n, sum x, sum x^2, sum y, sum y^2, sum x y) of x - x0 and
        y - y0 (shifts near the means keep the centred sums accurate)."""
        if n == 0:
            return cls()
        mx, my = sx / n, sy / n
        return cls(n, mx + x0, my + y0, max(sxx - n * mx * mx, 0.0), max(syy - n * my * my, 0.0), sxy - n * mx * my)

    def __add__(self, other: Moments) -> Moments:
        if self.n == 0:
            return other
        if other.n == 0:
            return self
        n = self.n + other.n
        dx = other.mean_x - self.mean_x
        dy = other.mean_y - self.mean_y
        w = self.n * other.n / n
        return Moments(
            n=n,
            mean_x=self.mean_x + dx * other.n / n,
            mean_y=self.mean_y + dy * other.n / n,
            sxx=self.sxx + other.sxx + dx * dx * w,
            syy=self.syy + other.syy + dy * dy * w,
            sxy=self.sxy + other.sxy + dx * dy * w,
        )

    def fit(self) -> LineFit:
        """The least-squares line; r2 = Sxy^2 / (Sxx Syy) (= 1 - SS_res / SS_tot)."""
        if self.n < 2 or self.sxx == 0:
            return LineFit(float("nan"), float("nan"), float("nan"), self.n)
        slope = self.sxy / self.sxx
        intercept = self.mean_y - slope * self.mean_x
        r2 = self.sxy * self.sxy / (self.sxx * self.syy) if self.syy > 0 else float("nan")
        return LineFit(slope, intercept, r2, self.n)


def fit_line(x: ArrayLike, y: ArrayLike) -> LineFit:
    """Ordinary least squares of ``y`` on ``x`` (with intercept)."""
    xa, ya = columns(x, [y], ("x", "y"))
    return Moments.from_arrays(xa, ya).fit()


def spring_fit(trunk_angle: Any, force: ArrayLike | None = None, *, column: str = "force") -> LineFit:
    """Least squares of a force on sin(trunk_angle) (paper Fig. 12). With a DataFrame, fits
    ``column`` (``"force"`` or ``"force_ref"``) over the analysed rows."""
    theta, f = columns(trunk_angle, [force], ("trunk_angle", column))
    return Moments.from_arrays(np.sin(theta), f).fit()


def linearity_from_fits(force_fit: LineFit, ref_fit: LineFit, design_stiffness_n: float) -> dict[str, Any]:
    """The metrics.md linearity block from the two fits and the design stiffness K."""
    ratio = force_fit.slope_n / ref_fit.slope_n if ref_fit.slope_n else float("nan")
    dev = 100.0 * (force_fit.slope_n - design_stiffness_n) / design_stiffness_n
    return {
        "force": force_fit.to_dict(),
        "force_ref": ref_fit.to_dict(),
        "slope_ratio": num(ratio),
        "slope_deviation_pct": num(dev),
        "design_stiffness_n": num(design_stiffness_n),
    }


def linearity_metrics(
    trunk_angle: Any,
    force: ArrayLike | None = None,
    force_ref: ArrayLike | None = None,
    design_stiffness_n: float | None = None,
) -> dict[str, Any]:
    """Both fits, the slope ratio and the slope's deviation from the design stiffness (metrics.md).

    With a DataFrame, the design stiffness comes from ``df.attrs["design_stiffness_n"]`` (set by
    :func:`exo_cli.analysis.load_dataframe`) unless given; else the paper's 200 N."""
    theta, f, r = columns(trunk_angle, [force, force_ref], ("trunk_angle", "force", "force_ref"))
    if design_stiffness_n is None:
        attrs = getattr(trunk_angle, "attrs", {}) or {}
        design_stiffness_n = float(attrs.get("design_stiffness_n", PAPER_STIFFNESS_N))
    x = np.sin(theta)
    return linearity_from_fits(Moments.from_arrays(x, f).fit(), Moments.from_arrays(x, r).fit(), design_stiffness_n)


def _impedance_block(text: str) -> dict[str, Any] | None:
    """The one ``"impedance"`` object of a config JSON, parsed alone (a resolved config runs to
    several kB and parsing all of it cost 0.36 ms per file); None when it is not unambiguous."""
    key = '"impedance"'
    at = text.find(key)
    if at < 0 or text.find(key, at + 1) >= 0:
        return None
    brace = text.find("{", at + len(key))
    if brace < 0 or text[at + len(key) : brace].strip() != ":":
        return None
    try:
        obj, _ = json.JSONDecoder().raw_decode(text, brace)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) else None


def design_stiffness(config_json: str | dict[str, Any] | None) -> tuple[float, str | None]:
    """The protocol's force-domain stiffness gain K (N) from a trial's resolved config, and a
    note when it had to fall back to the paper's 200 N (eq. 14).

    Looks for ``stiffness_n`` in the impedance block (:data:`IMPEDANCE_CONFIG_PATHS`), else the
    torque form ``stiffness_nm / r1_m`` (eq. 13: F = T / r1)."""
    if isinstance(config_json, str):
        quick = _impedance_block(config_json)
        if quick is not None:
            config_json = {"controller": {"impedance": quick}}
    try:
        config = json.loads(config_json) if isinstance(config_json, str) else config_json
    except (TypeError, ValueError):
        config = None
    for path in IMPEDANCE_CONFIG_PATHS:
        node: Any = config
        for key in path:
            node = node.get(key) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        value = node.get("stiffness_n")
        if value is None and node.get("stiffness_nm") is not None and node.get("r1_m"):
            value = float(node["stiffness_nm"]) / float(node["r1_m"])
        try:
            k = float(value) if value is not None else float("nan")
        except (TypeError, ValueError):
            k = float("nan")
        if np.isfinite(k) and k != 0:
            return k, None
    return PAPER_STIFFNESS_N, (
        "the config holds no usable impedance stiffness_n; slope deviation is against the "
        f"paper's {PAPER_STIFFNESS_N:g} N (eq. 14)."
    )
