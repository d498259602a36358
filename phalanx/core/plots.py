"""Figures of a run, readable at a glance (matplotlib, PNG).

The same function draws the figures of `phalanx simulate --plots` and `phalanx report`, from
:class:`~phalanx.core.simulate.SimResult` objects, so a recording and a simulation look alike.
Figure numbers in the titles refer to the paper (Case 1: Figs. 3–7; Case 2: Figs. 9, 11).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Protocol

import numpy as np

from phalanx.core.gains import Design
from phalanx.core.simulate import SimResult

if TYPE_CHECKING:  # matplotlib is imported lazily, when a figure is drawn
    from matplotlib.figure import Figure

METHOD_STYLE = {
    "resilient": dict(color="#1b7837", lw=2.0),
    "paper": dict(color="#b2182b", lw=1.5, ls="--"),
    "no-compensation": dict(color="#ef8a62", lw=1.5, ls="-."),
    "standard": dict(color="#2166ac", lw=1.5, ls=":"),
}


class Connectivity(Protocol):
    """What the run figures read of a design: Ξ_c membership per topology (a Design has it)."""

    @property
    def connected(self) -> Mapping[str, bool]: ...


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
    return plt


def _primary(results: dict[str, SimResult]) -> SimResult:
    return results.get("resilient") or next(iter(results.values()))


def simulation_figures(design: Connectivity | None, results: dict[str, SimResult], outdir: Path) -> list[Path]:
    """Write every figure for the given results (one or several methods) into ``outdir``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    r = _primary(results)
    containment = len(r.leader_ids) > 1
    case = "Case 2 (containment)" if containment else "Case 1"
    files: list[Path] = []
    colors = plt.cm.tab10(np.arange(len(r.ids)) % 10)

    def save(fig: Figure, name: str) -> None:
        path = outdir / name
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
        files.append(path)

    def per_component(data: np.ndarray, ylabel: str, title: str, name: str) -> None:
        """One panel per output component, one line per agent."""
        fig, axes = plt.subplots(1, data.shape[2], figsize=(10, 3.4), squeeze=False)
        for c, ax in enumerate(axes[0]):
            for k, i in enumerate(r.ids):
                ax.plot(r.times, data[k, :, c], color=colors[k], label=f"agent {i}")
            ax.set_xlabel("t (s)")
            ax.set_ylabel(ylabel.format(c=c + 1))
        axes[0][0].legend(ncol=2, fontsize=7)
        fig.suptitle(title)
        save(fig, name)

    per_component(
        r.attack_true, "$y^a_{{i{c}}}$", f"{case}: injected FDI sensor attacks $y^a_i(t)$ (paper Fig. 3)", "attacks.png"
    )
    target = r"$\sum_k \gamma_k x_k$" if containment else "$x_0$"
    per_component(
        r.zeta_error,
        r"$\tilde\xi_{{i{c}}}$",
        rf"{case}: leader-estimate errors $\zeta_i - $ {target} (paper Fig. {'11a' if containment else '4'})",
        "estimator_error.png",
    )
    per_component(
        r.tracking_error,
        "$e_{{i{c}}}$",
        f"{case}: formation tracking errors $e_i$ [{r.method}] (paper Fig. {'11b' if containment else '6'})",
        "tracking_error.png",
    )

    # Output snapshots (Fig. 5 / Fig. 9)
    snaps = [t for t in (0.0, 8.0, 15.0, 20.0) if t <= r.times[-1] + 1e-9]
    fig, axes = plt.subplots(1, len(snaps), figsize=(3.2 * len(snaps), 3.4), squeeze=False)
    for ax, t in zip(axes[0], snaps, strict=True):
        s = int(np.argmin(np.abs(r.times - t)))
        lo = max(0, s - int(2.0 / max(r.times[1] - r.times[0], 1e-9)))
        for k, i in enumerate(r.ids):
            ax.plot(r.y[k, lo : s + 1, 0], r.y[k, lo : s + 1, 1], color=colors[k], lw=0.8, alpha=0.5)
            ax.plot(r.y[k, s, 0], r.y[k, s, 1], "o", color=colors[k], ms=6, label=f"agent {i}")
            want = r.yh[k, s] + r.reference_y[s]
            ax.plot(want[0], want[1], "x", color=colors[k], ms=7)
        order = np.r_[np.arange(len(r.ids)), 0]
        ax.plot(r.y[order, s, 0], r.y[order, s, 1], color="0.6", lw=0.6)
        for q in range(len(r.leader_ids)):
            ax.plot(r.leader_y[q, s, 0], r.leader_y[q, s, 1], "*", color="k", ms=12)
        if containment:
            ly = r.leader_y[:, s]
            ax.fill(ly[:, 0], ly[:, 1], color="0.85", alpha=0.6, zorder=0)
            ax.plot(r.reference_y[s, 0], r.reference_y[s, 1], "P", color="purple", ms=9, label=r"$\sum\gamma_k y_k$")
        ax.set_title(f"t = {r.times[s]:.0f} s")
        ax.set_xlabel("$y_{i1}$")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0][0].set_ylabel("$y_{i2}$")
    axes[0][-1].legend(fontsize=6, loc="upper right")
    fig.suptitle(
        f"{case}: outputs (o), desired positions (x), leader{'s' if containment else ''} (*) "
        f"[{r.method}] (paper Fig. {'9' if containment else '5'})"
    )
    save(fig, "formation.png")

    # Performance index of all methods (Fig. 7 / Fig. 11c, extended): full range, and a zoom
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for panel, ax in enumerate(axes):
        for m, res in results.items():
            E = np.where(np.isfinite(res.E) & (res.E > 0), res.E, np.nan)
            label = m + (f" (diverged at {res.diverged_at:.0f} s)" if res.diverged_at is not None else "")
            ax.semilogy(res.times, E, label=label, **METHOD_STYLE.get(m, {}))
        ax.set_xlabel("t (s)")
        ax.set_ylabel("E(t)")
        if panel == 1:
            ax.set_ylim(1e-4, 1e3)
            ax.set_title("zoom: 1e-4 to 1e3")
        else:
            ax.set_title("full range")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{case}: performance index E(t) = (1/N)·sqrt(Σ‖e_i‖²) (paper Fig. {'11c' if containment else '7'}, extended)"
    )
    save(fig, "performance_index.png")

    # Topology over time
    fig, ax = plt.subplots(figsize=(8, 2.4))
    names = sorted(set(r.topology))
    idx = np.array([names.index(n) for n in r.topology])
    ax.step(r.times, idx, where="post", color="k", lw=1)
    ax.set_yticks(range(len(names)))
    labels = []
    for n in names:
        conn = design.connected.get(n) if design is not None else None
        labels.append(f"{n}" + ("" if conn is None else (" (spanning tree)" if conn else " (disconnected)")))
    ax.set_yticklabels(labels)
    ax.set_xlabel("t (s)")
    ax.set_xlim(r.times[0], min(r.times[-1], 20.0))
    fig.suptitle(r"Active topology $\sigma(t)$ (first 20 s)")
    save(fig, "topology.png")

    # Estimated vs injected attack per agent
    N = len(r.ids)
    cols = 3 if N >= 3 else N
    rows = int(np.ceil(N / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.6 * rows), squeeze=False)
    for k, i in enumerate(r.ids):
        ax = axes[k // cols][k % cols]
        for c in range(r.attack_true.shape[2]):
            ax.plot(r.times, r.attack_true[k, :, c], color=f"C{c}", lw=2, alpha=0.45, label=f"true $y^a_{{{c + 1}}}$")
            ax.plot(r.times, r.attack_est[k, :, c], color=f"C{c}", lw=1, ls="--", label=rf"$\hat y^a_{{{c + 1}}}$")
        ax.set_title(f"agent {i}")
        ax.set_xlabel("t (s)")
    for k in range(N, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"{case}: injected attack vs the controller's estimate [{r.method}]")
    save(fig, "attack_estimates.png")
    return files


def paper_divergence_figure(design: Design, outdir: Path, agent_id: int | None = None) -> Path:
    """Why the paper's compensation diverges: the root locus of its growing gain.

    For |ρ̄_j| ≪ ϑ_j the compensation is f^a ≈ diag(ε̂/ϑ) ρ̄ = k G ỹ with k = ε̂/ϑ growing without
    bound (ε̂ never decreases, ϑ = exp(−ϑ0 t) → 0). The error system is then
    ϱ̇ = (A_ρ − k B_ρ G C̄) ϱ, whose poles tend, as k grows, to the invariant zeros of
    (A_ρ, B_ρ, C̄), the eigenvalues of A_i (MATH.md §4).
    """
    plt = _plt()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    agents = [design.agent(agent_id)] if agent_id is not None else list(design.agents)
    ks = np.logspace(-2, 4, 400)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for idx, a in enumerate(agents):
        n, p = a.n, a.p
        B_rho = np.vstack([np.zeros((n, p)), np.eye(p)])
        C_bar = np.hstack([a.C, np.eye(p)])
        absc = [np.linalg.eigvals(a.A_rho - k * B_rho @ a.paper_G @ C_bar).real.max() for k in ks]
        axes[0].semilogx(ks, absc, color=f"C{idx}", label=f"agent {a.id}")
        if idx == 0:
            locus = np.array([np.linalg.eigvals(a.A_rho - k * B_rho @ a.paper_G @ C_bar) for k in ks])
            axes[1].plot(locus.real, locus.imag, ".", ms=1.5, color="C0")
            z = a.residual_zeros
            axes[1].plot(z.real, z.imag, "o", mfc="none", mec="r", ms=10, label="zeros = eig(A_i)")
            ev0 = np.linalg.eigvals(a.A_rho)
            axes[1].plot(ev0.real, ev0.imag, "x", color="k", ms=8, label="k = 0 (A_ρ)")
            axes[1].set_title(f"agent {a.id}: poles of A_ρ − k B_ρ G C̄ for k = 1e-2 … 1e4")
            axes[1].axvline(0, color="0.4", lw=0.8)
            axes[1].set_xlim(-6, 3)
            axes[1].set_ylim(-2, 2)
            axes[1].legend(fontsize=7)
            axes[1].set_xlabel("Re")
            axes[1].set_ylabel("Im")
    axes[0].axhline(0, color="0.4", lw=0.8)
    axes[0].set_xlabel("compensation gain k = ε̂/ϑ (G = the certificate's ρ̄ gain)")
    axes[0].set_ylabel("largest real part of the error-system poles")
    axes[0].set_title("the gain grows without bound; the poles cross into the right half-plane")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle("Why method 'paper' diverges on Case 1: a growing output feedback drives the poles to unstable zeros")
    path = outdir / "paper_divergence.png"
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def attack_response_figure(design: Design, outdir: Path, *, max_curves: int = 12) -> Path:
    """Bode-style magnitude of the attack → tracking-error gain, per method and agent.

    σ_max of H(e^{j2πf dt}) for every agent (the certificate's ``attack_response``, computed at the
    certificate's dt), one panel per method; dots mark each agent's H∞ at its worst frequency,
    dashed lines the internal model's frequencies (where the resilient estimator's gain is 0), the
    grey line gain 1 (above it the loop amplifies the attack). Swarms of more than ``max_curves``
    agents show the first ones and the envelope over all.
    """
    from phalanx.core.frequency import attack_response
    from phalanx.core.method import agent_systems

    plt = _plt()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    cert = design.certificate
    dt = float(cert["sampled_data"]["dt"])
    freqs_im = [float(f) for f in (cert.get("internal_model") or {}).get("frequencies_hz", [])]
    methods = list(METHOD_STYLE)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True, squeeze=False)
    for ax, m in zip(axes.ravel(), methods, strict=True):
        rows, bode = attack_response(agent_systems(design, m), m, dt)
        G = len(bode.ids)
        for g in range(min(G, max_curves)):
            if not bode.stable[g]:
                continue
            ax.loglog(bode.freqs_hz, bode.gains[g], lw=1.0, color=f"C{g % 10}", label=f"agent {bode.ids[g]}")
            r = rows[bode.ids[g]]
            if r.worst_hz > 0:
                ax.plot([r.worst_hz], [r.hinf], "o", ms=4, color=f"C{g % 10}")
        if G > max_curves:
            env = np.nanmax(np.where(bode.stable[:, None], bode.gains, np.nan), axis=0)
            ax.loglog(bode.freqs_hz, env, color="k", lw=1.6, label=f"max over {G} agents")
        unstable = int(np.sum(~bode.stable))
        ax.axhline(1.0, color="0.5", lw=0.8)
        if m == "resilient":
            for f in freqs_im:
                ax.axvline(f, color="0.3", ls="--", lw=0.8)
        title = f"{m}" + (" (compensation linearised at f^a = ρ̄)" if m == "paper" else "")
        if unstable:
            title += f" — {unstable} agent{'s' if unstable > 1 else ''} unstable at dt"
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("gain ‖e_i‖ / ‖y^a_i‖")
        if np.any(bode.stable):
            ax.legend(fontsize=6, ncol=2)
        else:
            ax.text(
                0.5, 0.5, "unstable at this dt: no frequency response", ha="center", va="center", transform=ax.transAxes
            )
            ax.set_yticks([])
    for ax in axes[-1]:
        ax.set_xlabel("attack frequency (Hz)")
    fig.suptitle(f"{design.scenario.name}: attack → tracking-error gain of the loop sampled at dt = {dt:g} s")
    path = outdir / "attack_response.png"
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
