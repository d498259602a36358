"""Figures of a sweep: what was measured, with the certificate's boundary drawn over it.

From the rows of a sweep's table (:mod:`phalanx.core.sweep`):

- ``heatmap_<method>__<a>__<b>.png``: the final E over two swept parameters (median of log10 E(T)
  over the runs that share a cell: other parameters and seeds), with the certificate's boundary
  drawn on the cell edges where its verdict switches from holding to failing (overall, and the
  τ_a, π and κ0 conditions each), so what the theory promises can be read against what happened;
- ``distributions.png``: log10 E(T) over the seeds (parameters whose name ends in ``seed``, or
  the random draws) for each combination of the other parameters, per method;
- ``summary.png`` and ``summary.md``: a one-page table of which runs diverged and why, and how the
  certificate's verdicts compare with the outcomes.

matplotlib (Agg) is imported only here, lazily.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from phalanx.core.sweep import why

CONDITIONS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("certificate_holds", "certificate holds", {"color": "white", "lw": 3.0, "ls": "-"}),
    ("tau_ok", "τ_a > τ_a,min", {"color": "#e41a1c", "lw": 2.0, "ls": "--"}),
    ("pi_ok", "share < π_max", {"color": "#ff7f00", "lw": 2.0, "ls": "-."}),
    ("kappa0_ok", "κ0 in (1/λ_m, ε/σ_m)", {"color": "#f781bf", "lw": 2.0, "ls": ":"}),
)
MAX_BINS = 12


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "font.size": 8})
    return plt


def is_seed(param: str) -> bool:
    return param.split(".")[-1].lower().endswith("seed")


def _key(v: Any) -> str:
    return json.dumps(v, sort_keys=True)


def _label(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_label(x) for x in v) + "]"
    return str(v)


def _log_e(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    if math.isinf(x) and x > 0:
        return math.inf
    return math.log10(x) if x > 0 else math.nan


class Axis:
    """A swept parameter as a heat-map axis: its distinct values in order, or bins of them."""

    def __init__(self, name: str, values: list[Any]):
        self.name = name
        distinct = {_key(v): v for v in values}
        nums = [v for v in distinct.values() if isinstance(v, (int, float)) and not isinstance(v, bool)]
        self.binned = len(nums) == len(distinct) and len(distinct) > MAX_BINS
        if self.binned:
            lo, hi = min(nums), max(nums)
            self.edges = np.linspace(lo, hi, MAX_BINS + 1) if hi > lo else np.array([lo, lo + 1.0])
            self.labels = [f"{(a + b) / 2:.3g}" for a, b in zip(self.edges[:-1], self.edges[1:], strict=True)]
        else:
            vals = list(distinct.values())
            if len(nums) == len(vals):
                vals.sort()
            elif all(isinstance(v, list) for v in vals):
                vals.sort(
                    key=lambda v: (float(np.linalg.norm(np.asarray(v, float))) if _numeric_list(v) else 0.0, _key(v))
                )
            else:
                vals.sort(key=_key)
            self.values = vals
            self.index = {_key(v): k for k, v in enumerate(vals)}
            self.labels = [_label(v) for v in vals]

    def __len__(self) -> int:
        return len(self.labels)

    def cell(self, v: Any) -> int:
        if self.binned:
            k = int(np.searchsorted(self.edges, float(v), side="right")) - 1
            return min(len(self) - 1, max(0, k))
        return self.index[_key(v)]


def _numeric_list(v: list[Any]) -> bool:
    return all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def axes_of(rows: list[dict[str, Any]], params: list[str]) -> list[Axis]:
    """The parameters that vary (at least two values) and are not seeds, as axes."""
    out = []
    for p in params:
        if is_seed(p):
            continue
        ax = Axis(p, [r[p] for r in rows])
        if len(ax) >= 2:
            out.append(ax)
    return out


def _grid(
    rows: list[dict[str, Any]], ax: Axis, ay: Axis
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, np.ndarray]:
    cells: dict[tuple[int, int], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        cells[(ay.cell(r[ay.name]), ax.cell(r[ax.name]))].append(r)
    shape = (len(ay), len(ax))
    med = np.full(shape, np.nan)
    blew = np.zeros(shape)
    div = np.zeros(shape)
    frac = {c: np.full(shape, np.nan) for c, _, _ in CONDITIONS}
    for (i, j), rs in cells.items():
        le = np.array([_log_e(r["E_final"]) for r in rs])
        fin = le[np.isfinite(le)]
        med[i, j] = np.median(fin) if fin.size else np.nan
        blew[i, j] = np.mean([bool(r.get("blew_up")) for r in rs])
        div[i, j] = np.mean([bool(r.get("diverged")) for r in rs])
        for c, _, _ in CONDITIONS:
            vals = [r.get(c) for r in rs if r.get(c) is not None]
            if vals:
                frac[c][i, j] = np.mean([bool(v) for v in vals])
    return med, frac, blew, div


def _boundary(ax: Any, holds: np.ndarray, style: dict[str, Any], label: str) -> bool:
    """Draw cell edges between cells where the verdict (fraction >= 0.5) differs."""
    ok = holds >= 0.5
    known = ~np.isnan(holds)
    segs = []
    ny, nx = holds.shape
    for i in range(ny):
        for j in range(nx):
            if j + 1 < nx and known[i, j] and known[i, j + 1] and ok[i, j] != ok[i, j + 1]:
                segs.append(((j + 0.5, j + 0.5), (i - 0.5, i + 0.5)))
            if i + 1 < ny and known[i, j] and known[i + 1, j] and ok[i, j] != ok[i + 1, j]:
                segs.append(((j - 0.5, j + 0.5), (i + 0.5, i + 0.5)))
    for n, (xs, ys) in enumerate(segs):
        ax.plot(xs, ys, label=label if n == 0 else None, solid_capstyle="butt", **style)
    return bool(segs)


def heatmap(rows: list[dict[str, Any]], ax_x: Axis, ax_y: Axis, method: str, out: Path) -> Path:
    plt = _plt()
    med, frac, blew, div = _grid(rows, ax_x, ax_y)
    fig, ax = plt.subplots(figsize=(max(6.5, 0.55 * len(ax_x) + 3.5), max(5.0, 0.45 * len(ax_y) + 3.5)))
    finite = med[np.isfinite(med)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    im = ax.imshow(med, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=max(vmax, vmin + 1e-9))
    fig.colorbar(im, ax=ax, label="log10 E(T)  (median over the runs of a cell)")
    for i, j in zip(*np.nonzero(blew > 0), strict=True):
        ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx", edgecolor="red", lw=0))
    if len(ax_x) * len(ax_y) <= 160:
        for i, j in itertools.product(range(len(ax_y)), range(len(ax_x))):
            if np.isnan(div[i, j]) and np.isnan(med[i, j]):
                continue
            mark = "" if div[i, j] == 0 else ("↑" if div[i, j] == 1 else f"↑{div[i, j]:.0%}")
            if mark:
                ax.text(j, i, mark, ha="center", va="center", color="red", fontsize=8, fontweight="bold")
    notes = []
    for c, label, style in CONDITIONS:
        f = frac[c]
        if np.all(np.isnan(f)):
            continue
        drew = _boundary(ax, f, style, label)
        if not drew:
            held = np.nanmean(f) >= 0.5
            notes.append(f"{label}: {'holds' if held else 'fails'} everywhere")
    ax.set_xticks(range(len(ax_x)), ax_x.labels, rotation=45, ha="right")
    ax.set_yticks(range(len(ax_y)), ax_y.labels)
    ax.set_xlabel(ax_x.name + (" (binned)" if ax_x.binned else ""))
    ax.set_ylabel(ax_y.name + (" (binned)" if ax_y.binned else ""))
    ax.set_title(f"{method}: final E as measured,\nthe certificate's boundary drawn over it", fontsize=9)
    foot = ["red ↑: diverged (share of the cell's runs); red xx: blew up"] + notes
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(
            handles,
            labels,
            loc="lower left",
            bbox_to_anchor=(0.01, 0.0),
            ncol=2,
            fontsize=7,
            facecolor="#cccccc",
            title="verdict switches on these cell edges",
            title_fontsize=7,
        )
    fig.text(0.99, 0.01, "\n".join(foot), ha="right", va="bottom", fontsize=7)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.savefig(out)
    plt.close(fig)
    return out


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


def distributions(rows: list[dict[str, Any]], params: list[str], out: Path) -> Path | None:
    """log10 E(T) over the seeds for each combination of the other parameters, per method."""
    seeds = [p for p in params if is_seed(p)]
    others = [p for p in params if p not in seeds]
    if not seeds and len(rows) == len({(_key([r[p] for p in others]), r["method"]) for r in rows}):
        return None  # every combination ran once: nothing to distribute
    plt = _plt()
    methods = list(dict.fromkeys(r["method"] for r in rows))
    groups: dict[str, dict[str, list[float]]] = {m: defaultdict(list) for m in methods}
    for r in rows:
        label = ", ".join(_label(r[p]) for p in others) or "all"
        groups[r["method"]][label].append(_log_e(r["E_final"]))
    n_groups = max(len(g) for g in groups.values())
    shown = min(n_groups, 30)
    fig, axs = plt.subplots(len(methods), 1, figsize=(max(6.0, 0.35 * shown + 2), 2.6 * len(methods)), squeeze=False)
    what = ", ".join(seeds) if seeds else "random draws"
    for ax, m in zip(axs[:, 0], methods, strict=True):
        labels = list(groups[m])[:shown]
        data = [np.array(groups[m][k]) for k in labels]
        finite = [d[np.isfinite(d)] for d in data]
        ax.boxplot([f if f.size else np.array([np.nan]) for f in finite], widths=0.6, showfliers=False)
        for k, d in enumerate(finite):
            ax.plot(np.full(d.size, k + 1) + np.linspace(-0.15, 0.15, d.size), d, ".", ms=3, color="#444444")
            n_inf = int(np.sum(np.isinf(data[k])))
            if n_inf:
                ax.text(k + 1, ax.get_ylim()[1], f"{n_inf} blew up", ha="center", va="top", color="red", fontsize=6)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=60, ha="right", fontsize=6)
        ax.set_ylabel("log10 E(T)")
        ax.set_title(
            f"{m}: spread over {what}" + (f" (first {shown} of {n_groups} groups)" if shown < n_groups else ""),
            fontsize=8,
        )
    if others:
        axs[-1, 0].set_xlabel(", ".join(others))
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def summary(rows: list[dict[str, Any]], params: list[str], name: str) -> tuple[list[str], list[list[str]]]:
    """(headline lines, table rows) of the one-page summary: which runs diverged, and why."""
    n = len(rows)
    outcomes = Counter((r["method"], r["outcome"]) for r in rows)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = [f"{name}: {n} runs, {len(methods)} method{'s' if len(methods) != 1 else ''}"]
    for m in methods:
        parts = [f"{k} {outcomes[(m, k)]}" for k in ("converges", "bounded", "diverged", "blew up") if outcomes[(m, k)]]
        lines.append(f"  {m}: " + ", ".join(parts))
    agree = Counter((bool(r["certificate_holds"]), bool(r["diverged"])) for r in rows if r["method"] == "resilient")
    if agree:
        lines.append(
            f"  resilient vs the certificate: holds & stable {agree[(True, False)]}, "
            f"holds & diverged {agree[(True, True)]} (the theory contradicted), "
            f"fails & stable {agree[(False, False)]} (sufficient, not necessary), "
            f"fails & diverged {agree[(False, True)]}"
        )
    sd = [r for r in rows if r.get("sampled_data_holds") is not None]
    if sd:
        lines.append(
            f"  sampled-data condition: holds on {sum(bool(r['sampled_data_holds']) for r in sd)} of {len(sd)} runs"
        )
    table = []
    for r in rows:
        if not r["diverged"]:
            continue
        p = ", ".join(f"{k}={_label(r[k])}" for k in params)
        table.append([r["method"], p, f"{float(r['E_final']):.3g}", r["outcome"], why(r)])
    return lines, table


def summary_page(rows: list[dict[str, Any]], params: list[str], name: str, out_png: Path, out_md: Path) -> list[Path]:
    lines, table = summary(rows, params, name)
    md = ["# " + lines[0], "", *[f"- {ln.strip()}" for ln in lines[1:]], ""]
    if table:
        md += [
            f"## {len(table)} diverged run{'s' if len(table) != 1 else ''}",
            "",
            "| method | parameters | E(T) | outcome | why |",
            "|---|---|---|---|---|",
        ]
        md += ["| " + " | ".join(c.replace("|", "/") for c in t) + " |" for t in table]
    else:
        md.append("No run diverged.")
    out_md.write_text("\n".join(md) + "\n")
    plt = _plt()
    fig = plt.figure(figsize=(8.27, 11.69))  # one A4 page
    import textwrap

    head = "\n".join(w for ln in lines for w in textwrap.wrap(ln, 110, subsequent_indent="      "))
    fig.text(0.04, 0.97, head, va="top", family="monospace", fontsize=7)
    shown = table[:40]
    if shown:
        ax = fig.add_axes((0.03, 0.03, 0.94, 0.80))
        ax.axis("off")
        cells = [[t[0], _wrap(t[1], 40), t[2], t[3], _wrap(t[4], 60)] for t in shown]
        tb = ax.table(
            cellText=cells,
            colLabels=["method", "parameters", "E(T)", "outcome", "why"],
            loc="upper center",
            cellLoc="left",
            colWidths=[0.12, 0.3, 0.07, 0.08, 0.43],
        )
        tb.auto_set_font_size(False)
        tb.set_fontsize(5.5)
        tb.scale(1.0, 1.9)
        title = f"{len(table)} diverged runs" + (
            f" (first {len(shown)}; all in summary.md)" if len(table) > len(shown) else ""
        )
        ax.set_title(title, fontsize=8, loc="left")
    else:
        fig.text(0.04, 0.80, "No run diverged.", fontsize=9)
    fig.savefig(out_png)
    plt.close(fig)
    return [out_png, out_md]


def _wrap(s: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(s, width)[:3])


def sweep_figures(
    rows: list[dict[str, Any]], params: list[str], outdir: Path, *, name: str = "sweep", max_pairs: int = 6
) -> list[Path]:
    """Every figure of a sweep into ``outdir``; returns the files written."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    axes = axes_of(rows, params)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    if len(axes) == 1 and len(methods) > 1:  # one swept parameter: the methods are the other axis
        out = outdir / f"heatmap_methods__{_safe(axes[0].name)}.png"
        files.append(heatmap(rows, axes[0], Axis("method", methods), "every method", out))
    for ax_x, ax_y in list(itertools.combinations(axes, 2))[:max_pairs]:
        for m in methods:
            rs = [r for r in rows if r["method"] == m]
            out = outdir / f"heatmap_{_safe(m)}__{_safe(ax_x.name)}__{_safe(ax_y.name)}.png"
            files.append(heatmap(rs, ax_x, ax_y, m, out))
    d = distributions(rows, params, outdir / "distributions.png")
    if d is not None:
        files.append(d)
    files += summary_page(rows, params, name, outdir / "summary.png", outdir / "summary.md")
    return files
