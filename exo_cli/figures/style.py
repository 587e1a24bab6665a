"""One publication style for every figure of the toolkit (trial and model figures alike).

IEEE column widths (single 3.5 in, double 7.16 in; IEEE author guide), 8 pt text, vector-friendly
output (TrueType fonts embedded in PDF, text kept as text in SVG), thin lines, no top/right
spines. Use :func:`publication_style` as a context manager around the drawing code, or
:func:`new_figure` which opens a figure of the right width inside the style::

    from exo_cli.figures.style import new_figure, SINGLE_COLUMN_IN

    with publication_style():
        fig, ax = new_figure("single", aspect=0.75)
        ax.plot(x, y, color=COLORS["force"])
        ax.set_xlabel(axis_label("force", "N"))

matplotlib is imported inside the functions so that importing this module stays cheap.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: IEEE single-column figure width (inches)
SINGLE_COLUMN_IN = 3.5
#: IEEE double-column (full text width) figure width (inches)
DOUBLE_COLUMN_IN = 7.16
#: base font size (pt) for labels, ticks and legends
FONT_PT = 8.0

Width = Literal["single", "double"]

#: colour-blind-safe palette (Okabe & Ito 2008), one colour per meaning across all figures
COLORS: dict[str, str] = {
    "force_ref": "#000000",  # the reference / desired spring: black
    "force": "#0072B2",  # measured force: blue
    "fit": "#D55E00",  # fitted line: vermillion
    "angle": "#009E73",  # trunk angle: green
    "loading": "#D55E00",  # loading branch: vermillion
    "unloading": "#0072B2",  # unloading branch: blue
    "closed-loop": "#0072B2",
    "open-loop": "#E69F00",
    "model": "#CC79A7",
    "grey": "#7F7F7F",
}

RC_PARAMS: dict[str, Any] = {
    "font.family": "sans-serif",
    "font.sans-serif": ["DejaVu Sans", "Arial", "Helvetica"],
    "font.size": FONT_PT,
    "axes.titlesize": FONT_PT,
    "axes.labelsize": FONT_PT,
    "xtick.labelsize": FONT_PT - 1,
    "ytick.labelsize": FONT_PT - 1,
    "legend.fontsize": FONT_PT - 1,
    "legend.frameon": False,
    "legend.handlelength": 1.6,
    "figure.titlesize": FONT_PT + 1,
    "axes.linewidth": 0.6,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.linewidth": 0.4,
    "grid.alpha": 0.35,
    "lines.linewidth": 1.0,
    "lines.markersize": 3.0,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.major.size": 2.5,
    "ytick.major.size": 2.5,
    "xtick.direction": "out",
    "ytick.direction": "out",
    "figure.dpi": 150,
    "savefig.dpi": 300,
    "savefig.bbox": "tight",
    "savefig.pad_inches": 0.02,
    "figure.constrained_layout.use": True,
    "pdf.fonttype": 42,  # TrueType: editable text, accepted by IEEE PDF eXpress
    "ps.fonttype": 42,
    "svg.fonttype": "none",  # keep text as text in SVG
    "mathtext.default": "regular",
    "axes.prop_cycle": None,  # filled in below
}


def _rc() -> Any:  # matplotlib types rcParams keys as literals
    from cycler import cycler

    rc = dict(RC_PARAMS)
    rc["axes.prop_cycle"] = cycler(color=["#0072B2", "#D55E00", "#009E73", "#E69F00", "#CC79A7", "#56B4E9", "#000000"])
    return rc


def width_in(width: Width | float) -> float:
    """Figure width in inches for ``"single"`` / ``"double"`` (IEEE) or a number of inches."""
    if isinstance(width, int | float):
        return float(width)
    if width == "single":
        return SINGLE_COLUMN_IN
    if width == "double":
        return DOUBLE_COLUMN_IN
    raise ValueError(f"width must be 'single', 'double' or inches, not {width!r}")


def apply_style() -> None:
    """Apply the publication style to matplotlib's global rcParams (for notebooks)."""
    import matplotlib as mpl

    mpl.rcParams.update(_rc())


@contextmanager
def publication_style() -> Iterator[None]:
    """Context manager: draw (and save) inside it with the publication style, restored after."""
    import matplotlib as mpl

    with mpl.rc_context(_rc()):
        yield


def new_figure(
    width: Width | float = "single",
    aspect: float = 0.75,
    nrows: int = 1,
    ncols: int = 1,
    **subplots_kw: Any,
) -> tuple[Figure, Any]:
    """A new figure ``width`` wide and ``aspect * width`` tall, with ``nrows x ncols`` axes.

    Uses :class:`matplotlib.figure.Figure` directly (no pyplot state machine), so figures are
    not kept alive by pyplot and nothing opens a window. Call it inside
    :func:`publication_style` (the rcParams are read when the figure is created and saved).
    Returns ``(fig, axes)`` as ``Figure.subplots`` does (``squeeze=False`` for a 2-D array).
    """
    from matplotlib.figure import Figure

    w = width_in(width)
    fig = Figure(figsize=(w, w * aspect), layout="constrained")
    subplots_kw.setdefault("squeeze", True)
    axes = fig.subplots(nrows, ncols, **subplots_kw)
    return fig, axes


def axis_label(quantity: str, unit: str | None) -> str:
    """An axis label with its unit in parentheses, e.g. ``Force (N)``; ``unit=None`` for a
    dimensionless quantity."""
    text = quantity[:1].upper() + quantity[1:]
    return f"{text} ({unit})" if unit else text


def annotate_box(ax: Axes, text: str, loc: str = "upper left") -> None:
    """Write ``text`` in a corner of ``ax`` in a small white box (for numbers like RMSE)."""
    from matplotlib.offsetbox import AnchoredText

    box = AnchoredText(text, loc=loc, prop={"size": FONT_PT - 1}, frameon=True, borderpad=0.4)
    box.patch.set_boxstyle("round,pad=0.25")
    box.patch.set_edgecolor("#BBBBBB")
    box.patch.set_linewidth(0.5)
    box.patch.set_alpha(0.9)
    ax.add_artist(box)


def save_figure(fig: Figure, path: str, fmt: str | None = None) -> None:
    """Save ``fig`` with the publication style's save settings (300 dpi raster, tight bbox)."""
    with publication_style():
        fig.savefig(path, format=fmt)
