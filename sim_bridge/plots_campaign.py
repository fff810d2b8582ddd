"""A campaign's summary plots (edge: writes PNG files into DIR).

- ``converged.png``: the converged fraction against each axis (over every other axis
  and seed);
- ``errors.png``: the distribution of the position error at the fixed times the runner
  reports (``error_at_*s_m``; ``final_position_error_m`` for ``ideal_batch``);
- ``map_<i>_<j>.png``: the converged fraction over each pair of numeric axes (a basin
  map when the pair is the start's north and east).
"""

from __future__ import annotations

import itertools
import os
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    import pyarrow as pa

    from sim_bridge.campaign_spec import CampaignSpec

_MAX_MAPS = 3


def _numeric(values: tuple[Any, ...]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _label(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def converged_fraction(col: list[Any], conv: np.ndarray, values: tuple[Any, ...]
                       ) -> np.ndarray:
    """Per axis value: the fraction of its cases that converged (NaN: none ran)."""
    s: dict[str, list[float]] = {repr(v): [0.0, 0.0] for v in values}
    for v, c in zip(col, conv, strict=True):
        if not np.isnan(c):
            acc = s[repr(v)]
            acc[0] += c
            acc[1] += 1.0
    return np.array([a / n if n else np.nan for a, n in (s[repr(v)] for v in values)])


def plot_campaign(spec: CampaignSpec, table: pa.Table, out_dir: str) -> list[str]:
    written: list[str] = []
    cols = table.to_pydict()
    title = os.path.basename(spec.source)
    if "converged" in cols:
        conv = np.array([np.nan if c is None else float(c) for c in cols["converged"]])
        if spec.axes:
            written.append(_plot_fractions(spec, cols, conv, title, out_dir))
        for (i, a), (j, b) in itertools.islice(itertools.combinations(
                [(k, a) for k, a in enumerate(spec.axes) if _numeric(a.values)
                 and len(a.values) > 1], 2), _MAX_MAPS):
            written.append(_plot_map(cols, conv, a, b, i, j, title, out_dir))
    err_cols = [m for m in spec.metrics if m.startswith("error_at_") and m.endswith("s_m")
                and m != "error_at_failsafe_m"] or \
        [m for m in spec.metrics if m == "final_position_error_m"]
    if err_cols:
        written.append(_plot_errors(cols, err_cols, title, out_dir))
    return written


def _plot_fractions(spec: CampaignSpec, cols: dict[str, list[Any]], conv: np.ndarray,
                    title: str, out_dir: str) -> str:
    n = len(spec.axes)
    fig, axs = plt.subplots(1, n, figsize=(4.2 * n, 3.4), squeeze=False)
    for ax, a in zip(axs[0], spec.axes, strict=True):
        frac = converged_fraction(cols[a.key], conv, a.values)
        if _numeric(a.values):
            order = np.argsort(a.values)
            ax.plot(np.asarray(a.values, float)[order], frac[order], "o-")
        else:
            ax.bar(range(len(a.values)), frac)
            ax.set_xticks(range(len(a.values)), [_label(v) for v in a.values], rotation=30)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(a.key)
        ax.set_ylabel("converged fraction")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: converged (no failsafe), {len(conv)} cases")
    fig.tight_layout()
    path = os.path.join(out_dir, "converged.png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _plot_map(cols: dict[str, list[Any]], conv: np.ndarray, a: Any, b: Any, i: int, j: int,
              title: str, out_dir: str) -> str:
    xa, xb = sorted(a.values), sorted(b.values)
    ia = {v: k for k, v in enumerate(xa)}
    ib = {v: k for k, v in enumerate(xb)}
    s, n = np.zeros((len(xa), len(xb))), np.zeros((len(xa), len(xb)))
    for va, vb, c in zip(cols[a.key], cols[b.key], conv, strict=True):
        if not np.isnan(c):
            s[ia[va], ib[vb]] += c
            n[ia[va], ib[vb]] += 1
    frac = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    fig, ax = plt.subplots(figsize=(6.4, 5))
    m = ax.pcolormesh(xb, xa, frac, vmin=0, vmax=1, cmap="viridis", shading="nearest")
    fig.colorbar(m, ax=ax, label="converged fraction")
    ax.set_xlabel(b.key)
    ax.set_ylabel(a.key)
    ax.set_title(f"{title}: converged fraction\n{a.key} x {b.key}", fontsize=9)
    fig.tight_layout()
    path = os.path.join(out_dir, f"map_{i}_{j}.png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _plot_errors(cols: dict[str, list[Any]], names: list[str], title: str,
                 out_dir: str) -> str:
    fig, ax = plt.subplots(figsize=(1.8 * len(names) + 3, 3.8))
    data = []
    for m in names:
        v = np.array([np.nan if x is None else x for x in cols[m]], dtype=float)
        data.append(v[np.isfinite(v) & (v > 0)])
    ax.boxplot([d if d.size else [np.nan] for d in data], whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), [f"{m}\n(n = {d.size})" for m, d in
                                             zip(names, data, strict=True)], fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("|xi - xi*| [m] (box: quartiles, whiskers 5-95 %)")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(f"{title}: position error", fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, "errors.png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
