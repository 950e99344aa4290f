"""Figures of a study, drawn from its ``series.nc`` alone (nothing is computed here).

Each figure is saved as PNG and PDF.  The Burgers set mirrors the paper's
Figs. 1-5: softmax weights for several eps, error vs time, state at the final
time, parameter estimate vs time, time-averaged error vs p.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLORS = {
    "rROM-KF": "tab:red",
    "apROM-jKF": "tab:blue",
    "apROM-mKF": "tab:green",
    "MMKF": "tab:orange",
    "apROM-KF (true p)": "tab:purple",
    "lower bound": "black",
    "lifted bound": "gray",
}
BOUNDS = ("lower bound", "lifted bound")  # drawn dashed


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, folder: Path, name: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        p = folder / f"{name}.{ext}"
        fig.savefig(p, dpi=130, bbox_inches="tight")
        paths.append(p)
    _plt().close(fig)
    return paths


def weights_figure(ds, folder: Path) -> list[Path]:
    plt = _plt()
    eps = ds["eps"].values
    fig, axes = plt.subplots(1, len(eps), figsize=(3.2 * len(eps), 2.8), sharey=True)
    for ax, e in zip(np.atleast_1d(axes), eps):
        w = ds["weights"].sel(eps=e)
        for c in ds["center"].values:
            ax.plot(ds["p_grid"], w.sel(center=c), label=f"$p^{{(i)}}$ = {c:g}")
        ax.set_title(rf"$\epsilon$ = {e:g}")
        ax.set_xlabel("p")
    np.atleast_1d(axes)[0].set_ylabel(r"$w_i(p)$")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    return _save(fig, folder, "weights")


def _test_params(ds):
    return ds["p"].values[ds["is_test"].values.astype(bool)]


def error_vs_time(ds, folder: Path, label: str = "p") -> list[Path]:
    plt = _plt()
    ps = _test_params(ds)
    fig, axes = plt.subplots(1, len(ps), figsize=(3.3 * len(ps), 3.0), sharey=True, squeeze=False)
    t = ds["time"].values
    for ax, p in zip(axes[0], ps):
        for name in ds["estimator"].values:
            m = ds["rel_mse_mean"].sel(estimator=name, p=p).values
            s = ds["rel_mse_std"].sel(estimator=name, p=p).values
            ls = "--" if name in BOUNDS else "-"
            ax.semilogy(t, m, ls, color=COLORS.get(name), lw=1, label=name, rasterized=True)
            # +-1 std band drawn symmetric in log space: [m^2/(m+s), m+s] (0 where m and s are: an exact estimate)
            hi = m + s
            lo = np.divide(m**2, hi, out=np.zeros_like(hi, dtype=float), where=hi > 0)
            ax.fill_between(t, lo, hi, color=COLORS.get(name), alpha=0.2, lw=0, rasterized=True)
        ax.set_title(f"{label} = {p:g}")
        ax.set_xlabel("t")
    axes[0][0].set_ylabel("relative MSE")
    axes[0][0].legend(fontsize=7)
    return _save(fig, folder, "error_vs_time")


def param_vs_time(ds, folder: Path, label: str = "p") -> list[Path]:
    plt = _plt()
    ps = _test_params(ds)
    names = ds["adaptive"].values
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.2), sharey=True, squeeze=False)
    t = ds["time"].values
    cmap = plt.get_cmap("viridis")
    for ax, name in zip(axes[0], names):
        for j, p in enumerate(ps):
            c = cmap(j / max(1, len(ps) - 1))
            m = ds["p_hat_mean"].sel(adaptive=name, p=p).values
            s = ds["p_hat_std"].sel(adaptive=name, p=p).values
            ax.plot(t, m, color=c, lw=1, label=f"{label} = {p:g}", rasterized=True)
            ax.fill_between(t, m - s, m + s, color=c, alpha=0.25, lw=0, rasterized=True)
            ax.axhline(p, color=c, ls=":", lw=1)
        ax.set_title(name)
        ax.set_xlabel("t")
    axes[0][0].set_ylabel(rf"$\hat{{{label}}}$")
    axes[0][0].legend(fontsize=7)
    return _save(fig, folder, "param_vs_time")


def error_vs_param(ds, folder: Path, label: str = "p") -> list[Path]:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    p = ds["p"].values
    train = ds["is_train"].values.astype(bool)
    test = ds["is_test"].values.astype(bool)
    for name in ds["estimator"].values:
        m = ds["tavg_mean_all"].sel(estimator=name).values
        s = ds["tavg_std_all"].sel(estimator=name).values
        c = COLORS.get(name)
        ls = "--" if name in BOUNDS else "-"
        ax.plot(p, m, ls, color=c, lw=0.8, label=name)
        ax.errorbar(p[train], m[train], s[train], fmt="o", color=c, ms=4, capsize=2)
        ax.errorbar(p[test], m[test], s[test], fmt="s", mfc="white", color=c, ms=4, capsize=2)
    ax.set_yscale("log")
    ax.set_xlabel(f"{label} (filled: training, open: test)")
    ax.set_ylabel("time-averaged relative MSE")
    ax.legend(fontsize=7)
    return _save(fig, folder, "error_vs_param")


def burgers_state(ds, folder: Path) -> list[Path]:
    plt = _plt()
    ps = _test_params(ds)
    x = ds["grid"].values
    fig, axes = plt.subplots(1, len(ps), figsize=(3.3 * len(ps), 3.0), sharey=True, squeeze=False)
    for ax, p in zip(axes[0], ps):
        ax.plot(x, ds["final_truth"].sel(p=p), "k", lw=2, label="truth")
        for name in ds["filter"].values:
            ax.plot(x, ds["final_estimate"].sel(filter=name, p=p), color=COLORS.get(name), lw=1, label=name)
        idx = ds["sensor_index"].values
        ax.plot(x[idx], ds["final_truth"].sel(p=p).values[idx], "kx", ms=7, label="sensors")
        ax.set_title(f"p = {p:g}, t = {float(ds['time'].values[-1]):g}")
        ax.set_xlabel("x")
    axes[0][0].set_ylabel(r"$u$, $\hat u$")
    axes[0][0].legend(fontsize=6)
    return _save(fig, folder, "state_final")


def _draw(series_path: Path, folder: Path, figures) -> list[Path]:
    """Each of ``figures`` (``fn(ds, folder) -> paths``) drawn from the series file."""
    import xarray as xr

    with xr.open_dataset(series_path, engine="h5netcdf") as ds:
        ds = ds.load()
    return [p for fn in figures for p in fn(ds, Path(folder))]


def burgers_figures(series_path: Path, folder: Path) -> list[Path]:
    return _draw(series_path, folder, (weights_figure, error_vs_time, burgers_state, param_vs_time, error_vs_param))


def cylinder_field(ds, folder: Path, n_rows: int = 3) -> list[Path]:
    """Velocity magnitude at the final time on the mesh: truth and each estimate, sensors marked."""
    import matplotlib.tri as mtri

    plt = _plt()
    dim = "point" if "point" in ds["final_truth"].dims else "p"  # a two-parameter study's test points, or p's
    ps = ds["point"].values if dim == "point" else _test_params(ds)
    ps = ps[np.linspace(0, len(ps) - 1, min(n_rows, len(ps))).round().astype(int)]
    x, y = ds["cell_x"].values, ds["cell_y"].values
    n = x.size
    keep = (x > -2) & (x < 16) & (np.abs(y) < 5)
    tri = mtri.Triangulation(x[keep], y[keep])
    cx = x[keep][tri.triangles].mean(axis=1)
    cy = y[keep][tri.triangles].mean(axis=1)
    tri.set_mask(cx**2 + cy**2 < 0.25)  # no triangles across the cylinder
    names = [f for f in ds["filter"].values if "true p" not in f]
    cols = ["truth", *names]
    fig, axes = plt.subplots(len(ps), len(cols), figsize=(3.4 * len(cols), 1.9 * len(ps)), squeeze=False)
    sens = ds["sensor_index"].values
    sens_cells = np.unique(sens % n)

    def speed(v):
        return np.hypot(v[:n], v[n:])[keep]

    for row, p in zip(axes, ps):
        fields = [ds["final_truth"].sel({dim: p}).values] + [ds["final_estimate"].sel({"filter": f, dim: p}).values
                                                            for f in names]
        vmax = speed(fields[0]).max()
        for ax, title, f in zip(row, cols, fields):
            ax.tripcolor(tri, speed(f), shading="gouraud", vmin=0, vmax=vmax, cmap="viridis", rasterized=True)
            ax.add_patch(plt.Circle((0, 0), 0.5, color="white"))
            ax.plot(x[sens_cells], y[sens_cells], "kx", ms=6, mew=1.5)
            ax.set_aspect("equal")
            ax.set_xlim(-2, 16)
            ax.set_ylim(-4, 4)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{title}, (Re, alpha) = {p}" if dim == "point" else f"{title}, Re = {p:g}", fontsize=8)
    return _save(fig, folder, "flow_final")


def cylinder_figures(series_path: Path, folder: Path) -> list[Path]:
    from functools import partial

    return _draw(series_path, folder, (cylinder_field, partial(error_vs_time, label="Re"),
                                       partial(param_vs_time, label="Re"), partial(error_vs_param, label="Re")))


def field_final(ds, folder: Path, n_rows: int = 3) -> list[Path]:
    """The state at the final time on any grid: truth and each estimate, per test parameter.

    A 1D grid (one point coordinate) is drawn as lines against it; a 2D one (two coordinates) as a
    colour map of the first component (the magnitude of a vector field); anything else against the
    state index.  The grid comes from ``point_coord_*`` and ``point_index`` in the series."""
    import matplotlib.tri as mtri

    plt = _plt()
    ps = _test_params(ds)
    ps = ps[np.linspace(0, len(ps) - 1, min(n_rows, len(ps))).round().astype(int)]
    names = [str(f) for f in ds["filter"].values if "true p" not in str(f)]
    coord_vars = [v for v in ds.data_vars if str(v).startswith("point_coord_")]
    index = ds["point_index"].values if "point_index" in ds else None

    def per_point(v):
        if index is None:
            return v
        vals = v[index]
        return vals[:, 0] if vals.shape[1] == 1 else np.linalg.norm(vals, axis=1)

    if len(coord_vars) == 2:
        x, y = (ds[v].values for v in coord_vars)
        tri = mtri.Triangulation(x, y)
        cols = ["truth", *names]
        fig, axes = plt.subplots(len(ps), len(cols), figsize=(3.2 * len(cols), 2.6 * len(ps)), squeeze=False)
        for row, p in zip(axes, ps):
            fields = [ds["final_truth"].sel(p=p).values] + [ds["final_estimate"].sel(filter=f, p=p).values for f in names]
            lo, hi = per_point(fields[0]).min(), per_point(fields[0]).max()
            for ax, title, f in zip(row, cols, fields):
                ax.tripcolor(tri, per_point(f), shading="gouraud", vmin=lo, vmax=hi, cmap="viridis", rasterized=True)
                ax.set_aspect("equal")
                ax.set_title(f"{title}, p = {p:g}", fontsize=8)
                ax.set_xticks([])
                ax.set_yticks([])
        return _save(fig, folder, "field_final")
    fig, axes = plt.subplots(1, len(ps), figsize=(3.6 * len(ps), 2.8), squeeze=False)
    for ax, p in zip(axes[0], ps):
        truth = ds["final_truth"].sel(p=p).values
        if len(coord_vars) == 1:
            xs = ds[coord_vars[0]].values
            order = np.argsort(xs)
            xs, label = xs[order], coord_vars[0][len("point_coord_"):]
        else:
            order, xs, label = None, np.arange(per_point(truth).size), "point"
        pick = (lambda a: a) if order is None else (lambda a: a[order])
        ax.plot(xs, pick(per_point(truth)), "k", lw=1.5, label="truth")
        for f in names:
            v = ds["final_estimate"].sel(filter=f, p=p).values
            ax.plot(xs, pick(per_point(v)), color=COLORS.get(f), lw=1, label=f)
        ax.set_title(f"p = {p:g}")
        ax.set_xlabel(label)
    axes[0][0].legend(fontsize=7)
    return _save(fig, folder, "field_final")


def twin_figures(series_path: Path, folder: Path) -> list[Path]:
    """The figures of a twin experiment on a user's model and data (any grid)."""
    return _draw(series_path, folder, (field_final, error_vs_time, param_vs_time, error_vs_param))


# ------------------------------------------------------------------ two parameters (burgers-2p, cylinder-2p)


def error_vs_time_2p(ds, folder: Path) -> list[Path]:
    """Relative error against time at each test point (mean over the initial conditions)."""
    plt = _plt()
    pts = ds["point"].values
    fig, axes = plt.subplots(1, len(pts), figsize=(3.0 * len(pts), 2.8), sharey=True, squeeze=False)
    for ax, pt in zip(axes[0], pts):
        for est in ds["estimator"].values:
            ax.semilogy(ds["time"], ds["rel_mse_mean"].sel(estimator=est, point=pt), color=COLORS.get(est),
                        ls="--" if est in BOUNDS else "-", lw=1, label=est)
        ax.set_title(f"p = {pt}", fontsize=8)
        ax.set_xlabel("t")
    axes[0, 0].set_ylabel("relative MSE")
    axes[0, 0].legend(fontsize=6)
    return _save(fig, folder, "error_vs_time")


def param_plane(ds, folder: Path) -> list[Path]:
    """The estimates of p in the (p_1, p_2) plane over time (each initial condition), the training grid and the truth."""
    plt = _plt()
    names = list(ds["component"].values)
    fig, axes = plt.subplots(1, len(ds["adaptive"]), figsize=(3.6 * len(ds["adaptive"]), 3.4), squeeze=False)
    nodes = ds["train_params"].values
    for ax, est in zip(axes[0], ds["adaptive"].values):
        ax.plot(nodes[:, 0], nodes[:, 1], "o", color="0.7", ms=4, label="training grid")
        for k, pt in enumerate(ds["point"].values):
            c = f"C{k}"
            for ic in ds["ic"].values:
                ph = ds["p_hat"].sel(adaptive=est, point=pt, ic=ic).values
                ax.plot(ph[:, 0], ph[:, 1], color=c, lw=0.6, alpha=0.6)
                ax.plot(ph[-1, 0], ph[-1, 1], "o", color=c, ms=3)
            tp = ds["p_true"].sel(point=pt).values
            ax.plot(tp[0], tp[1], "*", color=c, ms=11, mec="k", mew=0.5)
        ax.set_title(est, fontsize=9)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.set_box_aspect(1)  # square whatever the components' units
    axes[0, 0].legend(fontsize=6, loc="upper left")
    return _save(fig, folder, "param_plane")


def param_components_vs_time(ds, folder: Path) -> list[Path]:
    """Each component's estimate against time with its 95% interval (first initial condition), truth dashed."""
    plt = _plt()
    pts, comps = ds["point"].values, ds["component"].values
    fig, axes = plt.subplots(len(comps), len(pts), figsize=(2.8 * len(pts), 2.2 * len(comps)), sharex=True,
                             squeeze=False)
    ic = ds["ic"].values[0]
    nodes = ds["train_params"].values
    for j, comp in enumerate(comps):
        lo, hi = nodes[:, j].min(), nodes[:, j].max()
        for ax, pt in zip(axes[j], pts):
            for est in ds["adaptive"].values:
                m = ds["p_hat"].sel(adaptive=est, point=pt, ic=ic, component=comp).values
                s = ds["p_std"].sel(adaptive=est, point=pt, ic=ic, component=comp).values
                ax.plot(ds["time"], m, color=COLORS.get(est), lw=1, label=est)
                ax.fill_between(ds["time"], m - 1.96 * s, m + 1.96 * s, color=COLORS.get(est), alpha=0.15, lw=0)
            ax.axhline(float(ds["p_true"].sel(point=pt, component=comp)), color="k", ls="--", lw=0.8)
            ax.set_title(f"{comp}, p = {pt}", fontsize=7)
            ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))  # the training range
    axes[-1, 0].set_xlabel("t")
    axes[0, 0].legend(fontsize=6)
    return _save(fig, folder, "param_vs_time")


def cylinder_2p_figures(series_path: Path, folder: Path) -> list[Path]:
    """The two-parameter figures and the flow at the final time (:func:`cylinder_field`)."""
    return _draw(series_path, folder, (cylinder_field, error_vs_time_2p, param_plane, param_components_vs_time))


def two_param_figures(series_path: Path, folder: Path) -> list[Path]:
    """The figures of a two-parameter study (series of :func:`dualest.experiments.burgers2p.run_vector_study`)."""
    return _draw(series_path, folder, (error_vs_time_2p, param_plane, param_components_vs_time))
