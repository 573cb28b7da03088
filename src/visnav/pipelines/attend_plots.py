"""Figures of ``visnav attend eval``: success against cost, where each extractor is chosen, H(A | S_o)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_entropy", "plot_extractor_map", "plot_tradeoff"]

_CURVES = (
    ("select", "selection (H_th swept)", "tab:blue", "o-"),
    ("random", "random extractors (k swept)", "tab:red", "s--"),
    ("greedy", "greedy by validation (k swept)", "tab:green", "^--"),
)
_POINTS = (
    ("all", "all extractors", "k", "*"),
    ("all-joint", "all, joint W", "0.4", "P"),
    ("select-joint", "selection, joint W", "tab:cyan", "D"),
    ("logreg", "logistic regression", "tab:purple", "X"),
)


def _family(name: str) -> str | None:
    if name == "select" or (name.startswith("select@") and "g" not in name):
        return "select"
    if name == "random" or name.startswith("random-"):
        return "random"
    if name in ("single", "greedy") or name.startswith("greedy-"):
        return "greedy"
    return None


def _xy(v: dict[str, Any], axis: str) -> tuple[float, float, float]:
    """x (mean over seeds), y (mean over seeds) and y's standard deviation over seeds."""
    key = "mean_extractors_per_step_per_seed" if axis == "ext" else "seconds_per_step_per_seed"
    scale = 1.0 if axis == "ext" else 1e3
    y = np.asarray(v["success_rate_per_seed"])
    return scale * float(np.mean(v[key])), float(y.mean()), float(y.std())


def _panel(ax, methods: dict[str, dict[str, Any]], axis: str) -> None:
    for fam, label, colour, style in _CURVES:
        pts = sorted(_xy(v, axis) for m, v in methods.items() if _family(m) == fam)
        if pts:
            x, y, e = (np.array(c) for c in zip(*pts, strict=True))
            ax.errorbar(x, y, yerr=e, fmt=style, color=colour, label=label, ms=4, capsize=2, lw=1)
    for m, label, colour, marker in _POINTS:
        if m in methods:
            x, y, e = _xy(methods[m], axis)
            ax.errorbar([x], [y], yerr=[e], fmt=marker, color=colour, label=label, ms=7, capsize=2)
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)


def plot_tradeoff(path: Path, metrics: dict[str, Any], settings) -> Path:
    """Success against extractors computed per step (left) and time per step (right), a row per task
    and one for all tasks; error bars: standard deviation over seeds (over task x seed units in the
    last row)."""
    import matplotlib.pyplot as plt

    from visnav.eval import save_figure

    rows = [(name, t["methods"]) for name, t in metrics["tasks"].items()] + [
        ("all tasks", metrics["methods"])
    ]
    fig, axes = plt.subplots(len(rows), 2, figsize=(9.5, 2.6 * len(rows)), squeeze=False)
    for r, (name, methods) in enumerate(rows):
        for c, axis in enumerate(("ext", "time")):
            ax = axes[r, c]
            _panel(ax, methods, axis)
            ax.set_ylabel(f"{name}\nsuccess rate")
            if r == len(rows) - 1:
                ax.set_xlabel("extractors computed per step" if axis == "ext" else "time per step [ms]")
            if axis == "time":
                ax.set_xlim(left=0.0)
    handles, labels = axes[-1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=4, frameon=False)
    fig.subplots_adjust(bottom=0.45 / len(rows) + 0.02, top=1.0 - 0.25 / len(rows), hspace=0.3)
    fig.suptitle(
        f"closed loop, seeds {metrics['seeds']}, {settings.n_runs} runs per task and seed", fontsize=9
    )
    out = save_figure(path, fig, dpi=90)
    plt.close(fig)
    return out


def plot_extractor_map(path: Path, units: list[dict[str, Any]]) -> Path | None:
    """Per task (first seed): the closed-loop positions of the selector, coloured by the first
    extractor it chose there."""
    import matplotlib.pyplot as plt

    from visnav.eval import save_figure

    firsts = [u for u in units if u.get("traces")]
    if not firsts:
        return None
    fig, axes = plt.subplots(1, len(firsts), figsize=(4.2 * len(firsts), 4.2), squeeze=False)
    cmap = plt.get_cmap("tab10")
    for ax, u in zip(axes[0], firsts, strict=True):
        poses = np.vstack([np.asarray(t["poses"]).reshape(-1, 3) for t in u["traces"]])
        first = np.concatenate([np.asarray(t["first"], dtype=int) for t in u["traces"]])
        for i in np.unique(first):
            sel = first == i
            name = u["extractors"][i] if i >= 0 else "none (prior)"
            ax.scatter(
                poses[sel, 0], poses[sel, 1], s=6, color=cmap(int(i) % 10) if i >= 0 else "0.3", label=name
            )
        ax.set_aspect("equal")
        ax.set_title(f"{u['task']} (seed {u['seed']})", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.legend(fontsize=6, loc="best", markerscale=2)
    axes[0, 0].set_ylabel("y [m]")
    out = save_figure(path, fig, dpi=90)
    plt.close(fig)
    return out


def plot_entropy(path: Path, units: list[dict[str, Any]], threshold: float) -> Path | None:
    """``H(A | S_o)`` before and after each selected extractor, the first closed-loop run per task."""
    import matplotlib.pyplot as plt

    from visnav.eval import save_figure

    firsts = [u for u in units if u.get("traces")]
    if not firsts:
        return None
    fig, axes = plt.subplots(len(firsts), 1, figsize=(7, 2.2 * len(firsts)), squeeze=False)
    for ax, u in zip(axes[:, 0], firsts, strict=True):
        for k, ent in enumerate(u["traces"][0]["entropies"]):
            ax.plot(k + np.linspace(0, 0.8, len(ent)), ent, "-", color="tab:blue", lw=0.8)
            ax.plot(k + 0.8 * (len(ent) > 1), ent[-1], ".", color="tab:red", ms=3)
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label="H_th")
        ax.set_ylabel("H(A | S_o) [nats]")
        ax.set_title(u["task"], fontsize=9)
    axes[-1, 0].set_xlabel("step (within a step: after each selected extractor)")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    out = save_figure(path, fig, dpi=90)
    plt.close(fig)
    return out
