"""The study's figures (paper Figs. 6 and 7), written as PNG files.

matplotlib is an optional extra (``pip install 'modarm[plots]'``); it is imported only
when a figure is asked for, with the non-interactive Agg backend.
"""
from __future__ import annotations

import math
import os

from .errors import ConfigError

FIG6 = "fig6_torsion_vs_pressure.png"
FIG7 = "fig7_height_vs_torsion.png"

#: end-point marker per way a branch ends
_END_MARKERS = {"contact": ("X", "strut contact"), "snap": ("*", "snap (stability lost)"),
                "full": ("s", "p_max reached"), "failed": ("x", "solver failed")}


def _matplotlib():
    try:
        import matplotlib
        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("--plots needs matplotlib: pip install 'modarm[plots]'") from None
    return plt


def study_figures(res, directory) -> list[str]:
    """Write Fig. 6 (ψ vs pressure) and Fig. 7 (height change vs largest torsion).

    Parameters
    ----------
    res : StudyResult
        A finished study (``run_study``).
    directory : path
        Output folder (created if missing).

    Returns
    -------
    list of str
        The paths written, Fig. 6 first.

    Raises
    ------
    ConfigError
        When matplotlib is not installed.
    """
    plt = _matplotlib()
    os.makedirs(directory, exist_ok=True)
    rows = sorted(res.classes, key=lambda c: -c[0].end_psi_deg)
    optimum = res.optimum[0] if res.optimum else None
    paths = [os.path.join(os.fspath(directory), FIG6), os.path.join(os.fspath(directory), FIG7)]
    _fig6(plt, res, rows, optimum, paths[0])
    _fig7(plt, rows, optimum, paths[1])
    return paths


def _label(pos, neg) -> str:
    name = pos.arrangement.name
    return f"{name} (self-mirror)" if pos is neg else name


def _fig6(plt, res, rows, optimum, path):
    from matplotlib.lines import Line2D

    cmap = plt.get_cmap("tab20")
    styles = ("-", "--", "-.", ":")
    fig, ax = plt.subplots(figsize=(12.5, 6.4), dpi=110)
    k = 0
    for pos, neg in rows:
        name = pos.arrangement.name
        best = name == optimum
        label = _label(pos, neg) + ("  ★ optimum" if best else "")
        if pos.branch is None:  # degenerate: the muscles cannot change length, no motion
            ax.plot([0.0, res.config.pmax_mpa], [0.0, 0.0], color="0.6", ls=":", lw=1.2,
                    label=f"{name} (degenerate)")
            continue
        pts = list(pos.branch.points)
        ps = [p.pressure_mpa for p in pts]
        psi = [math.degrees(p.eq.x[7]) for p in pts]
        end = pos.branch.end
        pe, psie = end.pressure_mpa, math.degrees(end.eq.x[7])
        if best:
            color, lw, ls, z, ms = "crimson", 3.2, "-", 10, 6
        else:
            color, lw, ls, z, ms = cmap(k % 20), 1.4, styles[(k // 10) % len(styles)], 3, 4
            k += 1
        ax.plot(ps + [pe], psi + [psie], color=color, lw=lw, ls=ls, marker="o", ms=ms,
                markevery=list(range(len(ps))), zorder=z, label=label)
        marker = _END_MARKERS.get(pos.end_reason, ("D", pos.end_reason))[0]
        ax.plot([pe], [psie], marker=marker, ms=12 if best else 10, color=color,
                mec="black", mew=1.0, ls="none", zorder=z + 1)
    ax.axhline(30.0, color="0.35", ls="--", lw=1.0, zorder=1)
    ax.text(0.003, 30.8, "30° threshold", color="0.35", fontsize=8, va="bottom")
    ax.set_xlabel("pressure P (MPa)")
    ax.set_ylabel("torsion ψ (deg)")
    ax.set_title("Fig. 6 — torsion vs pressure, positive member of each of the "
                 f"{len(rows)} mirror classes")
    ax.set_xlim(-0.005, res.config.pmax_mpa * 1.03)
    ax.grid(True, alpha=0.3)
    leg1 = ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, frameon=False,
                     title="arrangement (positive member)", title_fontsize=8)
    for text in leg1.get_texts():
        if optimum and text.get_text().startswith(optimum):
            text.set_fontweight("bold")
            text.set_color("crimson")
    ax.add_artist(leg1)
    used = {r.end_reason for r, _ in rows if r.branch is not None}
    handles = [Line2D([], [], marker="o", color="0.3", ls="none", ms=4, label="grid point")]
    handles += [Line2D([], [], marker=m, color="0.7", mec="black", ls="none", ms=9, label=f"end: {t}")
                for reason, (m, t) in _END_MARKERS.items() if reason in used]
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(1.01, 0.0), fontsize=7.5,
              frameon=False)
    fig.subplots_adjust(left=0.065, right=0.76, bottom=0.09, top=0.93)  # legends to the right
    fig.savefig(path)
    plt.close(fig)


def _fig7(plt, rows, optimum, path):
    fig, ax = plt.subplots(figsize=(10, 6.5), dpi=110)
    xs = [pos.end_psi_deg for pos, _ in rows]
    ys = [100.0 * pos.height_change for pos, _ in rows]
    names = [pos.arrangement.name for pos, _ in rows]
    xmax = max(max(xs, default=0.0), 30.0) * 1.45 + 5.0
    ymax = max(max(ys, default=0.0), 1.0) * 1.1
    ax.set_xlim(min(-3.0, min(xs, default=0.0) - 3.0), xmax)
    ax.set_ylim(-0.04 * ymax, ymax)
    ax.axvspan(30.0, xmax, color="tab:green", alpha=0.06, zorder=0)
    ax.axvline(30.0, color="0.3", ls="--", lw=1.2, zorder=1)
    ax.text(30.6, ymax * 0.985, "|ψ| = 30° threshold\n(candidates to the right)", fontsize=8,
            color="0.3", va="top")
    for x, y, name, (pos, neg) in zip(xs, ys, names, rows):
        best = name == optimum
        if best:
            ax.plot([x], [y], marker="*", ms=20, color="crimson", mec="black", zorder=6, ls="none")
        else:
            deg = pos.branch is None
            ax.plot([x], [y], marker="o", ms=7, ls="none", zorder=5,
                    color="0.6" if deg else ("tab:blue" if x > 30.0 else "tab:gray"), mec="black")
    # labels to the right of their points, pushed apart vertically where they would overlap
    texts = []
    for x, y, name, (pos, neg) in zip(xs, ys, names, rows):
        best = name == optimum
        label = name + (" (self-mirror)" if pos is neg and pos.branch is not None else "")
        label += " (degenerate)" if pos.branch is None else ""
        label += "  ★ optimum" if best else ""
        t = ax.annotate(label, (x, y), xytext=(x, y), textcoords="data", fontsize=8, va="center",
                        ha="left", color="crimson" if best else "black",
                        fontweight="bold" if best else "normal", zorder=7)
        texts.append(t)
    _spread_labels(fig, ax, texts, xs, ys, [14.0 if n == optimum else 7.0 for n in names])
    ax.set_xlabel("largest torsion ψ at the branch end (deg)")
    ax.set_ylabel("range of height change max |h/h₀ − 1| (%)")
    ax.set_title(f"Fig. 7 — height change vs torsion, {len(rows)} mirror classes")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _spread_labels(fig, ax, texts, xs, ys, gaps_px, iterations: int = 200):
    """Offset each label right of its point and separate overlapping ones vertically
    (in display pixels); a thin leader line joins a moved label to its point."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    to_px, to_data = ax.transData.transform, ax.transData.inverted().transform
    pts = [to_px((x, y)) for x, y in zip(xs, ys)]
    boxes = [t.get_window_extent(renderer) for t in texts]
    w = [b.width for b in boxes]
    h = [b.height for b in boxes]
    lx = [p[0] + g for p, g in zip(pts, gaps_px)]
    ly = [p[1] for p in pts]
    for _ in range(iterations):
        moved = False
        for i in range(len(texts)):
            for j in range(i + 1, len(texts)):
                if lx[i] + w[i] < lx[j] or lx[j] + w[j] < lx[i]:
                    continue
                need = 0.5 * (h[i] + h[j]) + 1.0
                d = ly[j] - ly[i]
                if abs(d) >= need:
                    continue
                push = 0.5 * (need - abs(d)) + 0.1
                sgn = 1.0 if (d > 0 or (d == 0 and j > i)) else -1.0
                ly[i] -= sgn * push
                ly[j] += sgn * push
                moved = True
        if not moved:
            break
    for t, p, x, y in zip(texts, pts, lx, ly):
        t.set_position(tuple(to_data((x, y))))
        if abs(y - p[1]) > 2.0:
            ax.annotate("", xy=tuple(to_data(p)), xytext=tuple(to_data((x - 1.0, y))),
                        arrowprops=dict(arrowstyle="-", color="0.5", lw=0.6), zorder=4)
