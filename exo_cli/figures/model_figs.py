"""Figures of the paper's models: Fig. 2(d), Fig. 10, the disc forces, Fig. 6, and the L5/S1
relief predicted from recorded trials.

Every curve is computed from :mod:`exo_cli.models`; the paper's published points are read from
``data/paper_values_models.toml`` through :func:`exo_cli.models.report.paper_values`. Angles are
shown in degrees (the edge), lengths in mm or cm as the paper prints them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import (
    COLORS,
    annotate_box,
    axis_label,
    new_figure,
    publication_style,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

WITHOUT = COLORS["grey"]
WITH = COLORS["closed-loop"]
PAPER = COLORS["fit"]


@register(
    "fig2d",
    description="Fig. 2(d): range of motion beta over disc radius r and gap d (eq. 3), with the design point",
    needs_trials=False,
)
def fig2d(ctx: FigureContext) -> Figure:
    """beta(r, d) of eq. 3 over the paper's ranges, r in (0, 0.1] m, d in (0, 0.02] m."""
    import numpy as np

    from exo_cli.models.kinematics import beta_eq3
    from exo_cli.models.params import DiscDesign

    design = DiscDesign()
    r = np.linspace(0.001, 0.1, 200)
    d = np.linspace(0.0002, 0.02, 200)
    rr, dd = np.meshgrid(r, d)
    beta_deg = np.degrees(beta_eq3(rr, dd))
    beta_design = math.degrees(float(beta_eq3(design.radius_m, design.gap_m)))
    with publication_style():
        fig, ax = new_figure("single", aspect=0.78)
        filled = ax.contourf(1e3 * rr, 1e3 * dd, beta_deg, levels=np.arange(0, 181, 10), cmap="viridis")
        lines = ax.contour(
            1e3 * rr,
            1e3 * dd,
            beta_deg,
            levels=[10, 20, 40, 60, 90, 120],
            colors="white",
            linewidths=0.5,
        )
        ax.clabel(lines, fmt="%d°", fontsize=6, inline_spacing=2)
        ax.plot(
            1e3 * design.radius_m,
            1e3 * design.gap_m,
            marker="*",
            color=PAPER,
            markersize=8,
            markeredgecolor="white",
            markeredgewidth=0.5,
            linestyle="none",
        )
        ax.annotate(
            f"design (Sec. III-A)\nr = {1e3 * design.radius_m:g} mm, d = {1e3 * design.gap_m:g} mm"
            f"\nβ = {beta_design:.1f}°",
            xy=(1e3 * design.radius_m, 1e3 * design.gap_m),
            xytext=(52, 6.5),
            color="white",
            fontsize=6,
            ha="left",
            arrowprops={"arrowstyle": "->", "color": "white", "linewidth": 0.6},
        )
        ax.set_xlabel(axis_label("disc radius r", "mm"))
        ax.set_ylabel(axis_label("gap between discs d", "mm"))
        ax.set_xlim(0, 100)
        ax.set_ylim(0, 20)
        ax.grid(False)
        cbar = fig.colorbar(filled, ax=ax, pad=0.02)
        cbar.set_label(axis_label("range of motion β", "deg"))
        cbar.set_ticks(list(range(0, 181, 30)))
    return fig


@register(
    "fig10",
    description="Fig. 10: cable displacement vs bending, chord model and calibrated map, with the paper's points",
    needs_trials=False,
)
def fig10(ctx: FigureContext) -> Figure:
    """Both steerability models side by side and the published points (Sec. VI-A, Fig. 10)."""
    import numpy as np

    from exo_cli.models.kinematics import CalibratedSteerMap, cable_displacement_chord
    from exo_cli.models.params import DiscDesign, SteerCalibration

    design = DiscDesign()
    cal = SteerCalibration()
    cmap = CalibratedSteerMap.fit(cal)
    bend = np.linspace(0.0, cmap.max_bending_rad, 201)
    chord = cable_displacement_chord(bend, design.n_discs, design.cable_offset_m)
    r_as_offset = float(cable_displacement_chord(cmap.max_bending_rad, design.n_discs, design.radius_m))
    with publication_style():
        fig, ax = new_figure("single", aspect=0.72)
        ax.plot(
            np.degrees(bend),
            100 * chord,
            color=COLORS["model"],
            label=f"chord model, {design.n_discs} discs, offset {1e3 * design.cable_offset_m:g} mm",
        )
        ax.plot(
            np.degrees(bend),
            100 * cmap.cable_m(bend),
            color=WITH,
            linestyle="--",
            label="calibrated map (quadratic through the points)",
        )
        pb = [0.0, *(math.degrees(b) for b in cal.bending_rad)]
        pc = [0.0, *(100 * c for c in cal.cable_m)]
        ax.plot(
            pb,
            pc,
            marker="o",
            linestyle="none",
            color=PAPER,
            markersize=4,
            clip_on=False,
            zorder=5,
            label="paper (Sec. VI-A, Fig. 10)",
        )
        for b, c in zip(pb[1:], pc[1:], strict=True):
            ax.annotate(
                f"{c:.2f} cm",
                (b, c),
                textcoords="offset points",
                xytext=(4, -9),
                fontsize=6,
                color=PAPER,
            )
        ax.set_xlabel(axis_label("bending angle", "deg"))
        ax.set_ylabel(axis_label("cable displacement", "cm"))
        ax.set_xlim(0, 105)
        ax.set_ylim(0, 6.0)
        ax.legend(loc="upper left")
        annotate_box(
            ax,
            f"offset = r = {1e3 * design.radius_m:g} mm would need\n{100 * r_as_offset:.1f} cm at 100°",
            loc="lower right",
        )
    return fig


@register(
    "disc_forces",
    description="Per-disc backbone and joint reactions of eq. 4-8 for 200 N of cable",
    needs_trials=False,
)
def disc_forces(ctx: FigureContext) -> Figure:
    """Eq. 4-8 for the prototype (20 discs, even) as published; r2 is an estimate."""
    import numpy as np

    from exo_cli.models.kinetics import disc_forces_eq4_8
    from exo_cli.models.params import DiscDesign

    design = DiscDesign()
    cable_n = float(ctx.extra.get("cable_force_n", 200.0))
    res = disc_forces_eq4_8(design.n_discs, cable_n, design.cable_offset_m, design.backbone_arm_m)
    rows = sorted(res.rows, key=lambda r: r.disc)
    idx = np.array([r.disc for r in rows])
    with publication_style():
        fig, ax = new_figure("single", aspect=0.62)
        ax.bar(
            idx - 0.2,
            [r.backbone_n for r in rows],
            width=0.4,
            color=WITH,
            label="backbone reaction $F_a$",
        )
        ax.bar(
            idx + 0.2,
            [r.joint_n for r in rows],
            width=0.4,
            color=COLORS["model"],
            label="joint reaction $F_r$",
        )
        ax.axhline(
            cable_n,
            color="black",
            linewidth=0.6,
            linestyle=":",
            label=f"cable force $F_c$ = {cable_n:g} N",
        )
        ax.set_xticks([0, 5, 10, 15, 20])
        ax.set_xticklabels(["base", "5", "10", "15", "20"])
        ax.set_xlabel(axis_label("disc index (base = 0, distal = 20)", None))
        ax.set_ylabel(axis_label("force", "N"))
        ax.set_ylim(0, 1.75 * max(r.backbone_n for r in rows))
        ax.legend(loc="upper left", fontsize=6)
        annotate_box(
            ax,
            f"r1 = {1e3 * res.r1_m:g} mm, r2 = {1e3 * res.r2_m:g} mm (est.)\n"
            f"base moment M = {res.base.moment_nm:.1f} N m\n"
            f"({res.parity} n, eq. 8); bending, hole\nfriction, sheath ignored",
            loc="upper right",
        )
        ax.set_xlim(-0.8, design.n_discs + 0.8)
        ax.grid(axis="x", visible=False)
    return fig


@register(
    "fig6",
    description="Fig. 6: L5/S1 compression, shear and erector force over the lift, with and "
    "without 250 N assistance (eq. 9-11), NIOSH action limit",
    needs_trials=False,
)
def fig6(ctx: FigureContext) -> Figure:
    """Quasi-static replay of the paper's lift; the paper's CoBi-Dyn peaks as dotted lines."""
    import numpy as np

    from exo_cli.models.biomechanics import replay_paper_lift
    from exo_cli.models.params import NIOSH_ACTION_LIMIT_N, BodyParams
    from exo_cli.models.report import paper_values

    body = ctx.extra.get("body", BodyParams())
    rep = replay_paper_lift(body)
    pv = paper_values()
    panels: list[tuple[str, str, str | None, str | None]] = [
        ("compression_n", "L5/S1 compression", "compression_without", "compression_with"),
        ("shear_n", "L5/S1 shear", "shear_without", "shear_with"),
        ("erector_n", "erector force $F_e$ (lumped)", None, None),
    ]
    t = rep.time_s
    with publication_style():
        fig, axes = new_figure("double", aspect=0.30, ncols=3)
        for ax, (attr, label, p0, p1), letter in zip(axes, panels, "abc", strict=True):
            y0 = getattr(rep.without, attr)
            y1 = getattr(rep.with_, attr)
            ax.plot(t, y0, color=WITHOUT, label="without exo")
            ax.plot(t, y1, color=WITH, label="with 250 N assistance")
            for key, colour in ((p0, WITHOUT), (p1, WITH)):
                if key is not None:
                    ax.axhline(pv[key]["value"], color=colour, linestyle=":", linewidth=0.8)
            if attr == "compression_n":
                ax.axhline(
                    NIOSH_ACTION_LIMIT_N,
                    color=PAPER,
                    linestyle="--",
                    linewidth=0.8,
                    label="NIOSH action limit 3400 N",
                )
            ax.set_xlabel(axis_label("time", "s"))
            ax.set_ylabel(axis_label(label, "N"))
            ax.set_xlim(0, float(t[-1]))
            ax.set_ylim(0, 1.18 * float(max(np.max(y0), pv[p0]["value"] if p0 else 0.0)))
            ax.set_title(f"({letter})", loc="left")
        axes[0].legend(loc="lower left", fontsize=6)
        axes[1].plot([], [], color="black", linestyle=":", linewidth=0.8, label="paper peaks (CoBi-Dyn)")
        axes[1].legend(handles=axes[1].get_lines()[-1:], loc="upper right", fontsize=6)
        axes[2].text(
            0.97,
            0.95,
            "not comparable with the paper's\n33.5 N per-fascicle mean",
            transform=axes[2].transAxes,
            ha="right",
            va="top",
            fontsize=6,
        )
    return fig


def _resample(x: Any, y: Any, n: int = 101) -> Any:
    import numpy as np

    s = (x - x[0]) / (x[-1] - x[0]) if x[-1] > x[0] else np.linspace(0.0, 1.0, x.size)
    return np.interp(np.linspace(0.0, 1.0, n), s, y)


@register(
    "spine_relief",
    description="Predicted L5/S1 relief over a recorded trial's cycles (eq. 9-11 with the "
    "recorded trunk angle and cable force)",
    needs_trials=True,
)
def spine_relief(ctx: FigureContext) -> Figure:
    """Compression over the cycle (mean +- SD) without and with the recorded force, and the
    per-cycle reductions (peak to peak and same instant)."""
    import numpy as np

    from exo_cli.errors import ConfigError
    from exo_cli.models.biomechanics import replay_recorded, spine_loads
    from exo_cli.models.params import NIOSH_ACTION_LIMIT_N, BodyParams, Transmission

    if not ctx.trials:
        raise ConfigError("the spine_relief figure needs at least one trial file.")
    transmission = ctx.extra.get("transmission", Transmission())
    # the relief the controller delivered: closed-loop trials when there are any
    trials = [t for t in ctx.trials if t.attrs.get("control_mode") == "closed-loop"] or list(ctx.trials)
    curves0, curves1, p2p, same, labels = [], [], [], [], []
    for trial in trials:
        body = ctx.extra.get("body") or BodyParams(load_mass_kg=float(trial.attrs.get("load_kg", 15.0)))
        sig = trial.signals
        rel = replay_recorded(sig["time"], sig["trunk_angle"], sig["force"], sig["cycle"], body, transmission)
        cyc = np.asarray(sig["cycle"])
        t = np.asarray(sig["time"], dtype=float)
        for c in rel.cycles:
            m = cyc == c.cycle
            tm = t[m]
            theta = np.asarray(sig["trunk_angle"], dtype=float)[m]
            f_exo = transmission.exo_force_per_tension * np.maximum(np.asarray(sig["force"], dtype=float)[m], 0.0)
            curves0.append(_resample(tm, spine_loads(theta, 0.0, body).compression_n))
            curves1.append(_resample(tm, spine_loads(theta, f_exo, body).compression_n))
            p2p.append(c.reductions["compression"].peak_to_peak_pct)
            same.append(c.reductions["compression"].same_instant_pct)
            labels.append((str(trial.attrs.get("subject", "")), int(c.cycle)))
    c0, c1 = np.array(curves0), np.array(curves1)
    pct = np.linspace(0, 100, c0.shape[1])
    with publication_style():
        fig, (ax0, ax1) = new_figure("double", aspect=0.30, ncols=2, gridspec_kw={"width_ratios": [1.2, 1.0]})
        for arr, colour, name in (
            (c0, WITHOUT, "without exo"),
            (c1, WITH, "with the recorded force"),
        ):
            mean, sd = arr.mean(axis=0), arr.std(axis=0)
            ax0.plot(pct, mean, color=colour, label=f"{name} (mean ± SD)")
            ax0.fill_between(pct, mean - sd, mean + sd, color=colour, alpha=0.25, linewidth=0)
        ax0.axhline(
            NIOSH_ACTION_LIMIT_N,
            color=PAPER,
            linestyle="--",
            linewidth=0.8,
            label="NIOSH action limit 3400 N",
        )
        ax0.set_xlabel(axis_label("stoop cycle", "%"))
        ax0.set_ylabel(axis_label("L5/S1 compression", "N"))
        ax0.set_xlim(0, 100)
        ax0.set_ylim(0, 1.6 * max(float(c0.max()), NIOSH_ACTION_LIMIT_N))
        ax0.legend(loc="upper left", fontsize=6, ncols=1)
        ax0.set_title("(a)", loc="left")
        x = np.arange(len(p2p))
        ax1.bar(x - 0.2, p2p, width=0.4, color=WITH, label="peak to peak")
        ax1.bar(x + 0.2, same, width=0.4, color=COLORS["model"], label="same instant")
        if len(labels) <= 12:
            ax1.set_xticks(x)
            ax1.set_xticklabels([str(c) for _, c in labels], fontsize=6)
            ax1.set_xlabel(axis_label("cycle", None))
        else:
            # many cycles: one labelled tick per subject, a minor tick per cycle
            firsts = [i for i, (sub, _) in enumerate(labels) if i == 0 or labels[i - 1][0] != sub]
            ax1.set_xticks(x, minor=True)
            ax1.set_xticks(firsts)
            ax1.set_xticklabels([labels[i][0] or str(i) for i in firsts], fontsize=6, ha="left")
            ax1.set_xlabel(axis_label("cycle, by subject", None))
        ax1.set_ylabel(axis_label("peak compression reduction", "%"))
        top = max(max(p2p, default=0.0), max(same, default=0.0), 1.0)
        ax1.set_ylim(0, 1.35 * top)
        ax1.legend(loc="upper left", ncols=2, fontsize=6)
        ax1.set_title(
            f"(b)  $F_{{exo}}$ = {transmission.exo_force_per_tension:.3g} × cable tension "
            f"({transmission.reading} reading)",
            loc="left",
        )
        ax1.grid(axis="x", visible=False)
    return fig
