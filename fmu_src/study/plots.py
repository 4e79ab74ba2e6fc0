"""A study's plots: each metric against each parameter, and the sensitivity ranking.

    scatter.png      one panel per (metric, parameter): the ok points; failed points as red
                     ticks on the parameter axis, so a range's infeasible end shows
    sensitivity.png  |Spearman rank correlation| of each metric with each parameter over the ok
                     points (monotone effects, whatever their shape; each parameter's values are
                     independent in a Latin hypercube or a full factorial), parameters ranked by
                     their mean |rho| over the metrics; the sign printed in each cell
    sensitivity.csv  the same numbers
"""

import csv
import math

import numpy as np

from . import metrics as metric_mod


def _finite(values):
    return np.array([v if isinstance(v, float) else math.nan for v in values], float)


def sensitivity(rows, parameters, metric_names):
    """{metric: {parameter: rho}} (NaN where a metric or parameter does not vary)."""
    from scipy.stats import spearmanr

    ok = [r for r in rows if r["status"] == "ok"]
    out = {}
    for m in metric_names:
        y = _finite([r[m] for r in ok])
        out[m] = {}
        for p in parameters:
            x = _finite([r[p] for r in ok])
            keep = np.isfinite(x) & np.isfinite(y)
            if keep.sum() < 3 or np.ptp(x[keep]) == 0 or np.ptp(y[keep]) == 0:
                out[m][p] = math.nan
            else:
                out[m][p] = float(spearmanr(x[keep], y[keep]).statistic)
    return out


def ranking(rho, parameters):
    """Parameters by mean |rho| over the metrics, most influential first: [(name, mean)]."""
    means = []
    for p in parameters:
        v = [abs(r[p]) for r in rho.values() if math.isfinite(r[p])]
        means.append((p, float(np.mean(v)) if v else 0.0))
    return sorted(means, key=lambda t: -t[1])


def plot_study(rows, parameters, metric_names, units, folder, title):
    """Write the plots and sensitivity.csv into `folder`; returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r["status"] == "ok"]
    bad = [r for r in rows if r["status"] != "ok"]
    n_m, n_p = len(metric_names), len(parameters)
    fig, axes = plt.subplots(n_m, n_p, figsize=(2.6 * n_p + 0.8, 1.55 * n_m + 0.8), squeeze=False,
                             sharex="col")
    for i, m in enumerate(metric_names):
        y = _finite([r[m] for r in ok])
        for j, p in enumerate(parameters):
            ax = axes[i, j]
            ax.plot(_finite([r[p] for r in ok]), y, ".", ms=3.5, color="tab:blue")
            if bad:
                for x in _finite([r[p] for r in bad]):
                    ax.axvline(x, color="tab:red", lw=0.6, alpha=0.5)
            ax.tick_params(labelsize=6)
            if j == 0:
                ax.set_ylabel(f"{m}\n[{metric_mod.unit(m)}]", fontsize=6.5)
            if i == n_m - 1:
                ax.set_xlabel(f"{p} [{units[p]}]", fontsize=7)
    fig.suptitle(f"{title}: {len(ok)} ok, {len(bad)} failed (red lines)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))
    scatter = folder / "scatter.png"
    fig.savefig(scatter, dpi=90)
    plt.close(fig)

    rho = sensitivity(rows, parameters, metric_names)
    order = [p for p, _ in ranking(rho, parameters)]
    grid = np.array([[rho[m][p] for p in order] for m in metric_names])
    fig, ax = plt.subplots(figsize=(1.3 * n_p + 3.2, 0.32 * n_m + 1.6))
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")  # grey: does not vary
    ax.imshow(np.ma.masked_invalid(np.abs(grid)), vmin=0, vmax=1, cmap=cmap, aspect="auto")
    for i in range(n_m):
        for j in range(n_p):
            v = grid[i, j]
            ax.text(j, i, "-" if not math.isfinite(v) else f"{v:+.2f}", ha="center", va="center",
                    fontsize=7, color="white" if math.isfinite(v) and abs(v) < 0.6 else "black")
    means = dict(ranking(rho, parameters))
    ax.set_xticks(range(n_p), [f"{k + 1}. {p}\n(mean |rho| {means[p]:.2f})" for k, p in enumerate(order)],
                  fontsize=7)
    ax.set_yticks(range(n_m), [f"{m} [{metric_mod.unit(m)}]" for m in metric_names], fontsize=7)
    ax.set_title(f"{title}: sensitivity ranking, |Spearman rho| over {len(ok)} ok points", fontsize=9)
    fig.tight_layout()
    sens = folder / "sensitivity.png"
    fig.savefig(sens, dpi=100)
    plt.close(fig)

    table = folder / "sensitivity.csv"
    with open(table, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric"] + order)
        for m in metric_names:
            w.writerow([m] + [repr(rho[m][p]) for p in order])
        w.writerow(["mean |rho|"] + [repr(means[p]) for p in order])
    return [scatter, sens, table]
