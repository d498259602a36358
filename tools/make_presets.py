"""Regenerate phalanx/core/presets/*.yaml (the paper's numbers, plus seeded initial states).

Run: python tools/make_presets.py. The YAML files are the source of truth once written; this
script documents where every number came from.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "phalanx" / "presets"
PARAMS = [(-1, 1, 0, 1, 1), (-1.5, 2, 0, 1, 1), (-2, 3, 0, 1, 1), (2.5, 4, 4, 1, 1), (3, 5, 5, 1, 1), (3.5, 6, 6, 1, 1)]
K1 = [[-8, -4], [-7.5, -2.75], [-8, -2.3333], [-78.75, -26.875, -5.5], [-96, -29.4, -5.2], [-115.5, -32.0833, -5]]
L = [
    [[2, 1], [0, 1]],
    [[2, 1], [0, 0.5]],
    [[2, 1], [0, 0]],
    [[4.9998, 0.9927], [-0.331, 11.0002], [-2.6786, 65.504]],
    [[4.9997, 0.9930], [-0.4036, 12.0003], [-3.6811, 83.0059]],
    [[4.9995, 0.9933], [-0.4811, 13.0005], [-4.8797, 102.5079]],
]
M12 = [[-1, 1.3], [-0.2, 1]]
M36 = [[-1, 0.3], [-0.2, -1]]
ZETA0 = [[0.2, -0.2], [-0.1, 0], [-0.3, 0.4], [0.1, -0.1], [-0.4, 0.3], [-0.5, 0.5]]
SEED = 2021


def fmt(v) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(fmt(x) for x in v) + "]"
    v = float(v)
    return repr(round(v, 6)) if v != int(v) else str(int(v)) + ".0" if abs(v) < 1e15 else repr(v)


def plant(i: int, stable: bool = False):
    a, b, c, d, e = PARAMS[i - 1]
    if stable:
        # Hurwitz A = [[1, 1], [s, q]] keeps the regulator equations solvable with C = I
        s, q = [(-3.0, -2.0), (-4.0, -2.5), (-5.0, -3.0), (-6.0, -3.5), (-7.0, -4.0), (-8.0, -4.5)][i - 1]
        return [[1, 1], [s, q]], [[0], [b]], [[1, 0], [0, 1]]
    if i <= 3:
        return [[1, 1], [0, a]], [[0], [b]], [[d, 0], [0, e]]
    return [[1, 1, 0], [0, -1, 1], [0, a, c]], [[0], [0], [b]], [[d, 0, 0], [0, e, 0]]


def followers(stable: bool, printed: bool) -> list[str]:
    rng = np.random.default_rng(SEED)
    out = []
    for i in range(1, 7):
        A, B, C = plant(i, stable)
        n = len(A)
        x0 = rng.uniform(-1.0, 1.0, n)
        xhat0 = x0 + rng.uniform(-0.5, 0.5, n)
        h0 = [10 * math.sin((i - 1) * math.pi / 3), 10 * math.cos((i - 1) * math.pi / 3)]
        lines = [
            f"  - id: {i}",
            f"    A: {fmt(A)}",
            f"    B: {fmt(B)}",
            f"    C: {fmt(C)}",
            "    Ah: [[0.0, 1.0], [-1.0, 0.0]]",
            "    Ch: [[1.0, 0.0], [-1.0, 1.0]]",
            f"    h0: {fmt(h0)}",
            f"    x0: {fmt(x0)}",
            f"    xhat0: {fmt(xhat0)}",
            "    ya_hat0: [0.0, 0.0]",
            "    eps_hat0: [0.0, 0.0]",
            f"    zeta0: {fmt(ZETA0[i - 1])}",
        ]
        if printed:
            lines += [
                "    gains:",
                f"      K1: [{fmt(K1[i - 1])}]",
                f"      L: {fmt(L[i - 1])}",
                f"      M: {fmt(M12 if i <= 3 else M36)}",
            ]
        out += lines
    return out


def attacks() -> list[str]:
    out = ["attacks:"]
    for i in range(1, 7):
        out += [
            f"  - agent: {i}",
            f"    signal: {{kind: ramp, slope: [{fmt(0.1 * i)}, {fmt(0.2 * i)}]}}",
            "    start_s: 0.0",
        ]
    return out


COMMON_TAIL = """controller:
  method: resilient
  K0: [[0.0339, 0.0524], [-0.0175, -0.1517]]
  K0_design: {kappa0: 2.0, R0: [[1.0, 0.0], [0.0, 1.0]], Q0: [[4.0, 0.0], [0.0, 4.0]], epsilon: 6.0}
  internal_model_degree: 1
  theta0: 1.0
timing: {dt: 0.001, duration_s: 20.0, sample_s: 0.01}
"""

SCHEDULE = """schedule:
  # τ_a = 4.0 s / 4 switches = 1 s; disconnected share 0.1 / 3.9 = 0.026 <= π = 0.05
  segments: [[G1, 1.9], [G2, 0.05], [G1, 2.0], [G3, 0.05]]
  repeat: true
"""


def case1(stable: bool = False) -> str:
    name = "stable-agents" if stable else "paper-case1"
    head = [
        f"name: {name}",
        "description: >-",
        (
            "  Case 1 of Feng & Hu with Hurwitz agents: A_i = [[1, 1], [s_i, q_i]], otherwise as Case 1. "
            "The certificate certifies the paper's compensation here, and 'paper' converges."
            if stable
            else "  Case 1 of Feng & Hu (Section V): six heterogeneous followers, one leader, ramp FDI attacks "
            "on every sensor from t = 0, switching digraphs G1/G2/G3."
        ),
        "notes:",
        "  - The paper's Fig. 1 is missing; G1 (MATH.md §2) reproduces its μ = 1, λ_m = 0.7262 and, with G2, σ_m = 2.7071.",
        "  - G3 is the paralysed graph (every link down); its eigenvalue 0 leaves σ_m unchanged.",
        f"  - x_i(0) ~ U(-1, 1) and x̂_i(0) = x_i(0) + U(-0.5, 0.5), drawn with numpy default_rng({SEED}) (the paper says 'random').",
        "  - ŷ^a_i(0) = 0 and ε̂_i(0) = 0 (the paper is silent); ε = 6 so that κ0 = 2 < ε/σ_m.",
        "  - The printed K0 is used by default; its implied P0 violates the first LMI as written (see the certificate).",
    ]
    if stable:
        head.append("  - K1, L, M are designed (no printed gains): L, M are chosen to passify the residual channel.")
    else:
        head.append("  - K1, L, M are the printed ones; the resilient method's internal-model gains are designed.")
    body = [
        "leader_dynamics:",
        "  A0: [[1.0, -3.0], [2.0, -1.0]]",
        "  C0: [[1.0, 0.0], [0.0, -3.0]]",
        "leaders:",
        "  - {id: 0, x0: [1.0, -1.0]}",
        "followers:",
        *followers(stable, printed=not stable),
        "topologies:",
        "  G1: {connected: true, edges: [[0, 1], [1, 2], [1, 3], [2, 3], [3, 4], [3, 5], [4, 5], [5, 6]]}",
        "  G2: {connected: false, edges: [[0, 1], [1, 2]]}",
        "  G3: {connected: false, edges: []}",
    ]
    if stable:
        body.append("K1_design: {method: place, poles: [-1.0, -3.0]}")
    return "\n".join(head + body) + "\n" + SCHEDULE + "\n".join(attacks()) + "\n" + COMMON_TAIL


def case2() -> str:
    head = [
        "name: paper-case2",
        "description: >-",
        "  Case 2 of Feng & Hu (Section V): containment. Six followers track a formation around the convex",
        "  combination of three leaders (γ_k = 1/3) under the ramp attacks of Case 1.",
        "notes:",
        "  - The paper's Fig. 10 is missing; follower 1 is the only well-informed follower (hears leaders 7, 8, 9",
        "    with equal weights), the follower edges are those of Case 1's G1, so estimates converge to Σ γ_k x_k.",
        "  - G2 keeps the leaders' links to follower 1 and 1->2; G3 is paralysed.",
        f"  - Initial states as Case 1 (seed {SEED}).",
    ]
    body = [
        "leader_dynamics:",
        "  A0: [[1.0, -3.0], [2.0, -1.0]]",
        "  C0: [[1.0, 0.0], [0.0, -3.0]]",
        "leaders:",
        "  - {id: 7, x0: [1.0, 0.0]}",
        "  - {id: 8, x0: [-1.0, 2.0]}",
        "  - {id: 9, x0: [2.0, -2.0]}",
        "followers:",
        *followers(False, printed=True),
        "topologies:",
        "  G1: {connected: true, edges: [[7, 1], [8, 1], [9, 1], [1, 2], [1, 3], [2, 3], [3, 4], [3, 5], [4, 5], [5, 6]]}",
        "  G2: {connected: false, edges: [[7, 1], [8, 1], [9, 1], [1, 2]]}",
        "  G3: {connected: false, edges: []}",
    ]
    return "\n".join(head + body) + "\n" + SCHEDULE + "\n".join(attacks()) + "\n" + COMMON_TAIL


def quote_notes(text: str) -> str:
    """Quote the free-text lines under notes: so a colon in them stays text."""
    out, in_notes = [], False
    for line in text.splitlines():
        if line == "notes:":
            in_notes = True
        elif not line.startswith(" "):
            in_notes = False
        if in_notes and line.startswith("  - "):
            line = "  - " + json.dumps(line[4:], ensure_ascii=False)
        elif in_notes and line.startswith("    "):
            out[-1] = out[-1][:-1] + " " + line.strip() + '"'
            continue
        out.append(line)
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    (OUT / "paper-case1.yaml").write_text(quote_notes(case1()))
    (OUT / "stable-agents.yaml").write_text(quote_notes(case1(stable=True)))
    (OUT / "paper-case2.yaml").write_text(quote_notes(case2()))
    print("wrote", *sorted(p.name for p in OUT.glob("*.yaml")))
