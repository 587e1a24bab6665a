"""The Bode plot of the designed force loop: open loop L and closed loop (reference -> measured
force), with the crossover, the phase margin and the gain margin marked.

The loops come from :mod:`exo_cli.control.loop_model` (exact delays). ``exo tune --figures DIR``
passes the tuned loop (and the protocol's gains on the same plant) as ``extra["loops"]``, a list
of ``(label, LoopModel)``; without it (``exo plot-figures --only loop-bode``) the figure shows
the design rule's gains on the rule's own model and on the nominal simulated plant at 200 N.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import COLORS, annotate_box, axis_label, new_figure, publication_style

if TYPE_CHECKING:
    from matplotlib.figure import Figure

BODE_FIGURE = "loop-bode"
_LINE_COLORS = (COLORS["closed-loop"], COLORS["fit"], COLORS["angle"], COLORS["open-loop"])


def default_loops() -> list[tuple[str, Any]]:
    """The design rule's gains on its own model and on the nominal plant at 200 N."""
    from exo_cli.control.loop_model import loop_from_design_inputs, loop_from_plant
    from exo_cli.control.tuning import PidDesignInputs, design_pid
    from exo_cli.plant.sim.params import SimParams
    from exo_cli.protocol.schema import PidConfig

    d = PidDesignInputs()
    r = design_pid(d)
    pid = PidConfig(kp_rad_s_per_n=r.kp_rad_s_per_n, ki_rad_s2_per_n=r.ki_rad_s2_per_n, kd_rad_per_n=r.kd_rad_per_n)
    return [
        ("rule's model (stiffest wearer, 200 N)", loop_from_design_inputs(d, r.kp_rad_s_per_n, r.ki_rad_s2_per_n)),
        ("nominal plant, 200 N", loop_from_plant(SimParams(), pid, d.rate_hz, 200.0)),
    ]


@register(
    BODE_FIGURE,
    description="Bode plot of the designed PID force loop (open and closed), crossover and margins marked",
    needs_trials=False,
)
def loop_bode(ctx: FigureContext) -> Figure:
    """Magnitude (dB) and phase (deg) against frequency (Hz) of each loop: open loop solid,
    closed loop dashed; a dot at the crossover with the phase margin drawn up from -180 deg,
    a bar at the phase crossover down to the gain margin."""
    import numpy as np

    from exo_cli.control.loop_model import frequency_response, open_loop_response

    loops = ctx.extra.get("loops") or default_loops()
    f_hz = np.logspace(-1, math.log10(300.0), 600)
    w = 2 * math.pi * f_hz
    with publication_style():
        fig, (ax_m, ax_p) = new_figure(ctx.extra.get("width", "single"), aspect=1.05, nrows=2, sharex=True)
        notes = []
        for i, (label, m) in enumerate(loops):
            color = _LINE_COLORS[i % len(_LINE_COLORS)]
            L = open_loop_response(m, w)
            T = frequency_response(m, f_hz)
            ax_m.semilogx(f_hz, 20 * np.log10(np.abs(L)), color=color, label=f"{i + 1}: {label}")
            ax_m.semilogx(f_hz, 20 * np.log10(np.abs(T)), color=color, ls="--")
            ph_l = np.degrees(np.unwrap(np.angle(L)))
            ph_l -= 360.0 * round((ph_l[0] + 180.0) / 360.0)  # start near -180 deg (two integrators)
            ph_t = np.degrees(np.unwrap(np.angle(T)))
            ax_p.semilogx(f_hz, ph_l, color=color)
            ax_p.semilogx(f_hz, ph_t, color=color, ls="--")
            fc = m.crossover_rad_s / (2 * math.pi)
            if math.isfinite(fc):
                ax_m.plot([fc], [0.0], "o", color=color, ms=3.5)
                ax_p.annotate(
                    "",
                    xy=(fc, -180.0 + m.phase_margin_deg),
                    xytext=(fc, -180.0),
                    arrowprops={"arrowstyle": "->", "color": color, "lw": 0.9},
                )
            f180 = m.phase_crossover_rad_s / (2 * math.pi) * 1.07**i  # side by side where they coincide
            if math.isfinite(f180) and math.isfinite(m.gain_margin_db):
                ax_m.annotate(
                    "",
                    xy=(f180, -m.gain_margin_db),
                    xytext=(f180, 0.0),
                    arrowprops={"arrowstyle": "->", "color": color, "lw": 0.9},
                )
                ax_p.plot([f180], [-180.0], "s", color=color, ms=3)
            gm = f"{m.gain_margin_db:.1f} dB" if math.isfinite(m.gain_margin_db) else "inf"
            notes.append(f"{i + 1}: f_c {fc:.2f} Hz, PM {m.phase_margin_deg:.0f} deg, GM {gm}")
        ax_m.axhline(0.0, color=COLORS["grey"], lw=0.6)
        ax_m.axhline(-3.0, color=COLORS["grey"], lw=0.5, ls=":")
        ax_p.axhline(-180.0, color=COLORS["grey"], lw=0.6)
        ax_m.set_ylim(-40, 40)
        ax_p.set_ylim(-300, 10)
        ax_p.set_yticks([-270, -180, -90, 0])
        ax_m.set_ylabel(axis_label("magnitude", "dB"))
        ax_p.set_ylabel(axis_label("phase", "deg"))
        ax_p.set_xlabel(axis_label("frequency", "Hz"))
        ax_m.legend(loc="upper right", fontsize=6)
        annotate_box(ax_p, "\n".join(notes), loc="lower left")
        ax_m.set_title("Force loop: open (solid), closed to measured force (dashed)")
    return fig
