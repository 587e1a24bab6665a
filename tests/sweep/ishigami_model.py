"""The Ishigami function as an analytic sweep model (``model = "ishigami_model:evaluate"``): a test
of the Sobol' sampling and analysis with known indices [Ishigami and Homma 1990; the indices in
closed form, Sobol' and Levitan 1999]."""

from __future__ import annotations

import math

A, B = 7.0, 0.1


def evaluate(subject: str, seed: int, x1: float, x2: float, x3: float) -> dict[str, float]:
    """f = sin x1 + a sin^2 x2 + b x3^4 sin x1, x_i uniform on [-pi, pi]."""
    return {"ishigami": math.sin(x1) + A * math.sin(x2) ** 2 + B * x3**4 * math.sin(x1)}


def exact_indices() -> dict[str, tuple[float, float]]:
    """(S1, ST) of each input, in closed form."""
    pi4, pi8 = math.pi**4, math.pi**8
    v1 = 0.5 * (1.0 + B * pi4 / 5.0) ** 2
    v2 = A**2 / 8.0
    v13 = B**2 * pi8 * (1.0 / 18.0 - 1.0 / 50.0)
    var = v1 + v2 + v13
    return {"x1": (v1 / var, (v1 + v13) / var), "x2": (v2 / var, v2 / var), "x3": (0.0, v13 / var)}
