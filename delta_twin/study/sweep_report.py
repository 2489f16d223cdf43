"""A sweep's DIR/report.md: distributions, outputs against parameters, sensitivity ranking, the table.

Sensitivity (over the runs that finished):

* standardised regression coefficients (SRC): the least-squares fit of each standardised output on
  the standardised parameters, y_s = sum_j b_j x_s,j; for a model near linear (R^2 near 1) b_j^2 is
  the share of the output's variance that parameter j explains. R^2 is given beside them: where it
  is low the output is not linear in the parameters and the SRC say little.
* the first-order share from the data, any design: the correlation ratio eta_j^2 = Var(E[y | x_j]) / Var(y),
  E[y | x_j] estimated as the mean of y in B equal-count bins of x_j (B = sqrt(n), 2..20, CHOSEN:
  about sqrt(n) runs per bin balances the noise of each bin mean against the resolution along x_j);
  model-free (a V-shaped output, such as a maximum |deviation| around the nominal value, gets its
  share where its SRC is near 0), biased up by about (B - 1) / n where a parameter does nothing.
  The ranking uses SRC^2 where R^2 >= LINEAR_R2, eta^2 otherwise;
* with design ``sobol`` (Saltelli's layout, ``sweep_spec``): first-order and total Sobol indices
  from the A, B and A_B^(j) blocks, S_j = mean(f(B) (f(A_B^j) - f(A))) / V (Saltelli et al. 2010,
  Comput. Phys. Commun. 181, eq. (b) of table 2) and S_Tj = mean((f(A) - f(A_B^j))^2) / (2 V)
  (Jansen 1999), V the variance over A and B, f centred on its mean over A and B first (which leaves
  the estimators' expectations as they are and takes the mean's noise out); base samples with a
  failed run are left out.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from delta_twin.io.files import write_text

#: CHOSEN: rows of the table shown in report.md (the whole table is sweep.parquet / sweep.csv)
REPORT_ROWS = 200
#: CHOSEN: a linear fit explaining at least half the variance makes the SRC a ranking; below, eta^2 ranks
LINEAR_R2 = 0.5


def correlation_ratio(x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """eta_j^2 of y (n,) for each column of x (n, d), from equal-count bins (module docstring); None if too few."""
    n, d = x.shape
    if n < 8 or np.var(y) == 0:
        return None
    bins = int(min(20, max(2, round(np.sqrt(n)))))
    total = np.sum((y - y.mean()) ** 2)
    out = np.full(d, np.nan)
    for j in range(d):
        if np.ptp(x[:, j]) == 0:
            continue
        order = np.argsort(x[:, j], kind="stable")
        parts = np.array_split(y[order], bins)
        out[j] = sum(len(b) * (b.mean() - y.mean()) ** 2 for b in parts if len(b)) / total
    return out


def src(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Standardised regression coefficients of y (n,) on x (n, d) and the fit's R^2; None if too few runs or y flat."""
    n, d = x.shape
    if n < d + 2 or np.std(y) == 0:
        return None
    sx = np.std(x, axis=0)
    keep = sx > 0
    coef = np.full(d, np.nan)
    if not keep.any():
        return None
    xs = (x[:, keep] - x[:, keep].mean(axis=0)) / sx[keep]
    ys = (y - y.mean()) / np.std(y)
    b, *_ = np.linalg.lstsq(np.column_stack([xs, np.ones(n)]), ys, rcond=None)
    coef[keep] = b[:-1]
    fit = np.column_stack([xs, np.ones(n)]) @ b
    r2 = 1.0 - float(np.sum((ys - fit) ** 2) / np.sum(ys ** 2))
    return coef, r2


def sobol_indices(y: np.ndarray, base: int, d: int) -> tuple[np.ndarray, np.ndarray, int] | None:
    """First-order and total indices from Saltelli's layout y = [f(A), f(B), f(A_B^1) .. f(A_B^d)] (module docstring)."""
    blocks = y[: base * (d + 2)].reshape(d + 2, base)
    ok = np.all(np.isfinite(blocks), axis=0)
    if ok.sum() < 4:
        return None
    fa, fb, fab = blocks[0, ok], blocks[1, ok], blocks[2:, ok]
    # centred first: the first-order estimator's noise grows with the output's mean (a torque of 900 N m
    # varying by 5 N m), its expectation does not change
    mean = float(np.mean(np.concatenate([fa, fb])))
    fa, fb, fab = fa - mean, fb - mean, fab - mean
    var = float(np.var(np.concatenate([fa, fb])))
    if var == 0:
        return None
    first = np.array([np.mean(fb * (fab[j] - fa)) / var for j in range(d)])
    total = np.array([0.5 * np.mean((fa - fab[j]) ** 2) / var for j in range(d)])
    return first, total, int(ok.sum())


def _fmt(x, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{x:.{digits}g}"


def _slug(name: str) -> str:
    return name.replace(".", "_")


def plot_histograms(outputs, columns: dict, units: dict, path: Path) -> Path:
    from delta_twin.io.figures import plt, save_figure

    k = len(outputs)
    cols = min(3, k)
    rows = math.ceil(k / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    for ax, name in zip(axes.flat, outputs):
        v = columns[name][np.isfinite(columns[name])]
        if len(v):
            ax.hist(v, bins=max(5, min(40, int(np.sqrt(len(v))) * 2)), color="tab:blue", alpha=0.8)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(units[name], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[k:]:
        ax.axis("off")
    fig.suptitle("distribution of each output over the runs that finished", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_scatter(output: str, params, columns: dict, units: dict, path: Path) -> Path:
    from delta_twin.io.figures import plt, save_figure

    d = len(params)
    fig, axes = plt.subplots(1, d, figsize=(3.6 * d, 3.0), squeeze=False, sharey=True)
    y = columns[output]
    for ax, p in zip(axes[0], params):
        ok = np.isfinite(y)
        ax.plot(columns[p][ok], y[ok], ".", ms=4, alpha=0.7)
        ax.set_xlabel(p, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel(f"{output} [{units[output]}]", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def write_report(out: Path, spec, table, state: dict) -> Path:
    """DIR/report.md and DIR/figures/ (module docstring)."""
    from delta_twin.study.sweep_outputs import output_unit

    out = Path(out)
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    params, outputs = list(spec.names), list(spec.outputs)
    data = table.to_pydict()
    columns = {c: np.array([np.nan if v is None else v for v in data[c]], dtype=float) for c in params + outputs}
    units = {o: output_unit(o) for o in outputs}
    ok = np.array([s == "ok" for s in data["status"]])
    n_ok = int(ok.sum())

    lines = [f"# Sweep: {spec.name}", "",
             f"SPEC `{spec.source}` (digest {spec.digest}): base model `{spec.scenario}`, config stacked: "
             + ", ".join(f"`{o.source}`" for o in spec.overlays)
             + "; deviations e_X = X_run - X_ref against the "
             + ("base model with nothing varied" if spec.reference_overlays == spec.overlays
                else f"reference `{spec.document.get('reference')}`") + ".",
             "",
             f"Design **{spec.design}**, seed {spec.seed}: {spec.n} runs, {n_ok} finished, {spec.n - n_ok} failed. "
             f"Engine: {state.get('engine') or 'none this time (every run was stored already)'}"
             + (f"; {state['runs_this_time']} runs in {state['runs_wall_time_s']:.1f} s "
                f"({state['runs_per_s']:.2f} runs/s)" if state.get("runs_per_s") else "") + ".", "",
             "| parameter | distribution | arguments |", "|---|---|---|"]
    for p in spec.parameters:
        lines.append(f"| `{p.path}` | {p.distribution} | "
                     + ", ".join(f"{k} = {v}" for k, v in p.args.items()) + " |")

    # -- sensitivity --------------------------------------------------------------------------------
    lines += ["", "## Sensitivity ranking", "",
              "Over the runs that finished: the standardised regression coefficients (SRC) of each output on the "
              "parameters and the fit's R^2 (SRC^2 is the share of the variance a parameter explains where R^2 is "
              "near 1), and eta^2, the share of the variance explained by each parameter alone, from the data "
              f"(binned; no model assumed). The ranking orders the parameters by SRC^2 where R^2 >= {LINEAR_R2}, "
              "otherwise by eta^2 (the output is not linear in the parameters: see the scatter plots).", "",
              "| output | " + " | ".join(f"SRC `{p}`" for p in params) + " | R^2 | "
              + " | ".join(f"eta^2 `{p}`" for p in params) + " | ranking |",
              "|---|" + "---|" * (2 * len(params) + 2)]
    x = np.column_stack([columns[p] for p in params])[ok] if n_ok else np.zeros((0, len(params)))
    for o in outputs:
        res = src(x, columns[o][ok]) if n_ok else None
        eta = correlation_ratio(x, columns[o][ok]) if n_ok else None
        if res is None:
            lines.append(f"| {o} | " + " | ".join("-" for _ in params) + " | - | " + " | ".join("-" for _ in params)
                         + " | too few runs or a constant output |")
            continue
        coef, r2 = res
        linear = r2 >= LINEAR_R2 or eta is None
        key = coef ** 2 if linear else eta
        order = [params[i] for i in np.argsort(-np.nan_to_num(key, nan=-1.0), kind="stable")]
        etas = " | ".join(_fmt(e, 3) for e in eta) if eta is not None else " | ".join("-" for _ in params)
        lines.append(f"| {o} | " + " | ".join(_fmt(c, 3) for c in coef) + f" | {_fmt(r2, 3)} | {etas} | "
                     + " > ".join(f"`{p}`" for p in order) + (" (SRC^2)" if linear else " (eta^2)") + " |")
    if spec.design == "sobol":
        base, d = spec.sobol_base, len(params)
        lines += ["", "### Sobol indices", "",
                  f"Saltelli's layout with N = {base} base samples (n = N (d + 2) = {base * (d + 2)}): first-order "
                  "S (the share of the variance a parameter explains alone) and total S_T (with all its "
                  "interactions); S_T - S is the share in interactions. Estimators: module sweep_report.", "",
                  "| output | " + " | ".join(f"S / S_T `{p}`" for p in params) + " | base samples used |",
                  "|---|" + "---|" * (d + 1)]
        for o in outputs:
            res = sobol_indices(columns[o], base, d)
            if res is None:
                lines.append(f"| {o} | " + " | ".join("-" for _ in params) + " | too few or constant |")
                continue
            first, total, used = res
            lines.append(f"| {o} | " + " | ".join(f"{_fmt(a, 3)} / {_fmt(b, 3)}" for a, b in zip(first, total))
                         + f" | {used} |")

    # -- distributions --------------------------------------------------------------------------------
    lines += ["", "## Distribution of each output", "", "![histograms](figures/histograms.png)", "",
              "| output | unit | mean | std | min | 5 % | median | 95 % | max |", "|---|---|---|---|---|---|---|---|---|"]
    if n_ok:
        plot_histograms(outputs, columns, units, figures / "histograms.png")
    for o in outputs:
        v = columns[o][np.isfinite(columns[o])]
        if len(v):
            q = np.percentile(v, [5, 50, 95])
            lines.append(f"| {o} | {units[o]} | {_fmt(v.mean())} | {_fmt(v.std())} | {_fmt(v.min())} | {_fmt(q[0])} | "
                         f"{_fmt(q[1])} | {_fmt(q[2])} | {_fmt(v.max())} |")
        else:
            lines.append(f"| {o} | {units[o]} | - | - | - | - | - | - | - |")

    lines += ["", "## Outputs against each parameter", ""]
    for o in outputs:
        if n_ok:
            plot_scatter(o, params, columns, units, figures / f"scatter_{_slug(o)}.png")
            lines.append(f"![{o}](figures/scatter_{_slug(o)}.png)")
    failed = [(i, e) for i, s, e in zip(data["index"], data["status"], data["error"]) if s != "ok"]
    if failed:
        lines += ["", "## Failed runs", "", "| run | " + " | ".join(f"`{p}`" for p in params) + " | error |",
                  "|---|" + "---|" * (len(params) + 1)]
        for i, err in failed:
            lines.append(f"| {i} | " + " | ".join(_fmt(columns[p][i], 6) for p in params) + " | "
                         + str(err).replace("|", "/").replace("\n", " ") + " |")
    lines += ["", "## The table", "",
              "Every run: `sweep.parquet` and `sweep.csv` (one row per run, by index); each run as it was stored: "
              "`runs/run-FIRST-COUNT.parquet`."
              + (f" The first {REPORT_ROWS} of {spec.n} rows:" if spec.n > REPORT_ROWS else ""), "",
              "| run | status | " + " | ".join(f"`{c}`" for c in params + outputs) + " |",
              "|---|---|" + "---|" * (len(params) + len(outputs))]
    for r in range(min(spec.n, table.num_rows, REPORT_ROWS)):
        lines.append(f"| {data['index'][r]} | {data['status'][r]} | "
                     + " | ".join(_fmt(columns[c][r], 6) for c in params + outputs) + " |")
    return write_text(out / "report.md", "\n".join(lines) + "\n")
