"""The report's figures (matplotlib, Agg: no display), each written as a PNG into the report
folder. Every function returns the PNG's file name, relative to that folder."""

import numpy as np

DPI = 80


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, folder, name):
    fig.savefig(folder / name, dpi=DPI)
    _pyplot().close(fig)
    return name


def joints(result):
    """The joint names of a result: those with a `<joint>.force.x` column."""
    return [n[:-len(".force.x")] for n in result.dtype.names
            if n.endswith(".force.x") and n not in ("chassis.force.x", "wheel_load.force.x")
            and not n.startswith(("tyre.", "wheel."))]


def magnitude(result, prefix):
    return np.sqrt(sum(np.asarray(result[f"{prefix}.{c}"], dtype=float) ** 2 for c in "xyz"))


def case_figure(folder, run, elements):
    """One case through one FMU against time: every joint's force and moment (magnitude, the
    body the model names), the spring, damper and tyre forces, the travel and the road."""
    plt = _pyplot()
    r = run.result
    t = np.asarray(r["time"])
    fig, axes = plt.subplots(4, 1, figsize=(9, 9.5), sharex=True)
    names = joints(r)
    for j in names:
        axes[0].plot(t, magnitude(r, f"{j}.force") / 1e3, lw=0.9, label=j)
    axes[0].set_ylabel("|force| (kN)")
    axes[0].set_title(f"{run.fmu_name}: {run.case} — joint reactions (on the model's body, chassis axes)")
    carrying = [j for j in names if np.abs(magnitude(r, f"{j}.moment")).max() > 1e-9]
    for j in carrying:
        axes[1].plot(t, magnitude(r, f"{j}.moment"), lw=0.9, label=j)
    axes[1].set_ylabel("|moment| (N·m)")
    if not carrying:
        axes[1].text(0.5, 0.5, "no joint carries a moment", transform=axes[1].transAxes, ha="center")
    for name in elements:
        axes[2].plot(t, np.asarray(r[f"{name}.force"]) / 1e3, lw=0.9, label=name)
    axes[2].plot(t, np.asarray(r["tyre.force.z"]) / 1e3, lw=0.9, color="k", label="tyre.force.z")
    axes[2].set_ylabel("force (kN)")
    axes[3].plot(t, np.asarray(r["travel"]) * 1e3, lw=0.9, label="travel")
    if "road.z" in r.dtype.names:
        axes[3].plot(t, np.asarray(r["road.z"]) * 1e3, lw=0.8, ls="--", label="road.z")
    axes[3].set_ylabel("mm")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncol=6, loc="upper right")
    fig.tight_layout()
    return _save(fig, folder, f"case_{run.fmu_name}_{run.case}.png")


def kinematic_curves(corner, spring, count=81):
    """Camber, toe and the spring's motion ratio over the whole travel (rack at 0), and a steered
    corner's camber and toe against the rack at design travel, from the core with the FMU's
    tables, at rest."""
    travel = np.linspace(corner.s_min, corner.s_max, count)
    rows = []
    for s in travel:
        corner.set_state(travel=float(s), rate=0.0)
        out = corner.evaluate()
        rows.append((out["camber"], out["toe"], out[f"{spring}.motion_ratio"]))
    curves = np.array(rows)
    by_rack = None
    if corner.steered:
        rack = np.linspace(corner.u_min, corner.u_max, count)
        corner.set_state(travel=0.0, rate=0.0)
        rows = []
        for u in rack:
            corner.set_inputs({"rack": float(u)})
            out = corner.evaluate()
            rows.append((out["camber"], out["toe"]))
        by_rack = (rack, np.array(rows))
        corner.set_inputs({"rack": 0.0})
    return travel, curves, by_rack


def kinematics_figure(folder, fmu_name, corner, spring, runs):
    """Camber and toe against travel (and rack, steered), the motion ratio: curves from the
    core on the FMU's tables over the whole travel; dots: the FMU's outputs in the cases."""
    plt = _pyplot()
    travel, curves, by_rack = kinematic_curves(corner, spring)
    columns = 4 if by_rack else 3
    fig, axes = plt.subplots(1, columns, figsize=(3.6 * columns, 3.6))
    points = [r.result for r in runs if r.result is not None]
    for k, scale in ((0, 180 / np.pi), (1, 180 / np.pi), (2, 1.0)):
        axes[k].plot(travel * 1e3, curves[:, k] * scale, lw=1.2, label="core, whole travel, rack 0")
    for k, r in enumerate(points[:6]):
        s = np.asarray(r["travel"]) * 1e3
        for j, (name, scale) in enumerate((("camber", 180 / np.pi), ("toe", 180 / np.pi),
                                           (f"{spring}.motion_ratio", 1.0))):
            axes[j].plot(s[::10], np.asarray(r[name])[::10] * scale, ".", ms=2, color="0.4",
                         label="FMU, the cases" if k == 0 else None)
    for ax, label in zip(axes, ("camber (deg)", "toe (deg)", f"{spring} motion ratio")):
        ax.set_xlabel("travel (mm)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    if by_rack:
        rack, c = by_rack
        axes[3].plot(rack * 1e3, c[:, 1] * 180 / np.pi, label="toe")
        axes[3].plot(rack * 1e3, c[:, 0] * 180 / np.pi, label="camber")
        axes[3].set_xlabel("rack (mm), design travel")
        axes[3].set_ylabel("deg")
        axes[3].legend(fontsize=7)
        axes[3].grid(alpha=0.3)
    fig.suptitle(f"{fmu_name}: kinematics (lines: core on the FMU's tables; dots: FMU outputs in the cases)",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, folder, f"kinematics_{fmu_name}.png")


def transmissibility_figure(folder, fmu_name, tr):
    """|X/Z| and |ΔF/(k_tyre Z)| of the sine sweep against frequency, the linear model and the
    predicted wheel-hop frequency."""
    plt = _pyplot()
    p = tr["prediction"]
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(tr["f"], np.abs(tr["X"]), label="travel / road, |X/Z| (FMU)")
    ax.plot(tr["f"], np.abs(tr["F"]), label="tyre load / (k_tyre Z) (FMU)")
    ax.plot(tr["f_linear"], tr["linear"], "--", lw=0.9, label="linear model, mean damping")
    ax.axvline(p["f_n"], color="k", lw=0.8, ls=":", label=f"predicted f_n {p['f_n']:.2f} Hz")
    ax.set_xscale("log")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("amplitude ratio")
    ax.set_title(f"{fmu_name}: transmissibility from the 0.5–25 Hz sine sweep (2 mm)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, folder, f"transmissibility_{fmu_name}.png")
