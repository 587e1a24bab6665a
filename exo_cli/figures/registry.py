"""Figure registry: each figure is one function registered by name, drawn by ``exo plot-figures``.

A figure function takes a :class:`FigureContext` and returns a matplotlib ``Figure``. Figures that
need trial files say so (``needs_trials=True``) and are skipped when none are given; model figures
need none. Modules that define figures are listed in ``FIGURE_MODULES`` and imported on demand.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from exo_cli.trial.reader import Trial


@dataclass
class FigureContext:
    """What a figure function may draw from."""

    trials: list[Trial] = field(default_factory=list)
    #: the ``exo-analysis/1`` document for ``trials`` (numbers printed on figures come from here)
    analysis: dict[str, Any] | None = None
    #: extra, figure-specific inputs (for instance a sweep table)
    extra: dict[str, Any] = field(default_factory=dict)


FigureFunc = Callable[[FigureContext], "Figure"]


@dataclass(frozen=True)
class FigureSpec:
    name: str
    func: FigureFunc
    description: str
    needs_trials: bool
    needs: tuple[str, ...] = ()


_FIGURES: dict[str, FigureSpec] = {}

#: modules whose import registers figures
FIGURE_MODULES = (
    "exo_cli.figures.trial_figs",
    "exo_cli.figures.model_figs",
    "exo_cli.figures.sweep_figs",
    "exo_cli.figures.loop_figs",
    "exo_cli.figures.twin_figs",
    "exo_cli.figures.bench_figs",
    "exo_cli.figures.emg_figs",
)


def register(
    name: str, *, description: str, needs_trials: bool, needs: tuple[str, ...] = ()
) -> Callable[[FigureFunc], FigureFunc]:
    """Register a figure function under ``name`` (used by ``exo plot-figures --only NAME``)."""

    def deco(func: FigureFunc) -> FigureFunc:
        if name in _FIGURES and _FIGURES[name].func is not func:
            raise ValueError(f"figure '{name}' registered twice")
        _FIGURES[name] = FigureSpec(name, func, description, needs_trials, needs)
        return func

    return deco


def all_figures() -> dict[str, FigureSpec]:
    """Every registered figure, importing the figure modules first."""
    for module in FIGURE_MODULES:
        try:
            import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
    return dict(_FIGURES)
