"""The built-in methods compute today what they computed at b6bfdc5, before they became
components: E(t), the estimator error, the attack estimates of every preset and method over 10 s,
and the design certificate, to 1e-9 relative: b6bfdc5's numbers computed here by
tools/make_reference.py on that commit's package (tests/data/reference-b6bfdc5.json.gz, the same
tool's output on the machine that wrote it, only without the history: see STORED_REL)."""

from __future__ import annotations

import gzip
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from phalanx.core.design import design
from phalanx.core.scenario import load_scenario
from phalanx.core.simulate import simulate

# What may differ, and why: the certificate's loops are now derived from each method's declared
# blocks (in the local-state coordinates x, x̂, ŷ^a, ...) instead of written out in error
# coordinates (x̄, e_x, χ): the same matrices up to a similarity, so the same numbers up to the
# conditioning of what is computed from them. Two quantities are ill-conditioned and differ more
# than 1e-9: the frequency at which a gain peaks (``worst_hz``: the argmax of a flat maximum moves by
# about the square root of the round-off in the gain; measured <= 6.1e-7 relative, the peak gains
# themselves agree to 1e-9), and the decay rate of a loop whose slowest eigenvalue is repeated (the
# standard method's agent 1, the plant's double pole: an eigenvalue of multiplicity two is accurate
# to sqrt(eps) relative to its neighbourhood; measured 1.9e-9 relative).
LOOSER = {"worst_hz": 1e-6, "rate_per_s": 1e-8, "decay_rate": 1e-8}

REL = 1e-9
ROOT = Path(__file__).resolve().parent.parent
BASE = "b6bfdc5"
STORED = Path(__file__).parent / "data" / f"reference-{BASE}.json.gz"
# The stored values are those of b6bfdc5 on the machine that wrote them. On another CPU b6bfdc5
# itself computes the resilient method's E(t) up to 1.5e-7 relative away from them (measured on an
# AMD EPYC against the file: the internal-model design's solves round differently), so "unchanged"
# is judged against b6bfdc5 run here and now, from the repository's history (git archive); only
# without that history (a tarball, a shallow clone) against the file, at the looser tolerance the
# machines' difference needs.
STORED_REL = 1e-6


def _reference() -> tuple[dict, float, str]:
    """b6bfdc5's numbers computed on this machine (tools/make_reference.py run on that commit's
    package, in this environment), or the stored file's when the commit is not in the history."""
    have = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{BASE}^{{commit}}"], capture_output=True)
    if have.returncode != 0:
        return json.loads(gzip.decompress(STORED.read_bytes())), STORED_REL, f"{STORED.name} (no {BASE} in the history)"
    tmp = Path(tempfile.mkdtemp(prefix="phalanx-ref-"))
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASE, "phalanx"], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive.stdout, check=True)
        out = tmp / "ref.json"
        # run from the unpacked tree: its phalanx is the one imported (ahead of the editable install)
        r = subprocess.run(
            [sys.executable, str(ROOT / "tools" / "make_reference.py"), str(out)],
            cwd=tmp,
            env={**os.environ, "PYTHONPATH": str(tmp)},
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        return json.loads(out.read_text()), REL, f"{BASE} computed on this machine"
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


REF, TOL, SOURCE = _reference()


def _close(a, b, path: str, rel: float = REL, floor: float = 1e-12) -> list[str]:
    """Every number of ``a`` within rel of ``b`` (absolute ``floor`` near zero); paths that differ."""
    if isinstance(b, dict):
        if not isinstance(a, dict) or set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b)) if isinstance(a, dict) else type(a).__name__}"]
        return [d for k in b for d in _close(a[k], b[k], f"{path}.{k}", max(LOOSER.get(k, rel), rel), floor)]
    if isinstance(b, list):
        if not isinstance(a, list) or len(a) != len(b):
            return [f"{path}: length {len(a) if isinstance(a, list) else type(a).__name__} != {len(b)}"]
        return [d for k, (x, y) in enumerate(zip(a, b, strict=True)) for d in _close(x, y, f"{path}[{k}]", rel, floor)]
    if isinstance(b, bool) or b is None or isinstance(b, str):
        return [] if a == b else [f"{path}: {a!r} != {b!r}"]
    if isinstance(b, (int, float)):
        if not isinstance(a, (int, float)) or isinstance(a, bool):
            return [f"{path}: {a!r} != {b!r}"]
        if math.isclose(a, b, rel_tol=rel, abs_tol=floor) or (math.isnan(a) and math.isnan(b)):
            return []
        return [f"{path}: {a!r} != {b!r}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


@pytest.mark.parametrize("preset", sorted(REF["presets"]))
def test_builtin_methods_simulate_as_at_b6bfdc5(preset):
    sc = load_scenario(preset)
    d = design(sc)
    row = REF["presets"][preset]
    for m, want in row["methods"].items():
        r = simulate(d, m, duration_s=REF["duration_s"]).to_json()
        assert r["times"] == row["times"]
        got = {
            "E": r["E"],
            "estimator_error": r["estimator_error"],
            "attack_estimated": {i: v["estimated"][::25] for i, v in r["attack"].items()},
            "diverged_at": r["diverged_at"],
        }
        # E far past divergence (the paper method at 1e130) is compared relative like the rest
        diffs = _close(got, want, f"{preset}.{m}", TOL)
        assert not diffs, (SOURCE, diffs[:5])
        assert np.isfinite(np.array([e for e in r["E"] if e is not None], float)).all()


@pytest.mark.parametrize("preset", sorted(REF["presets"]))
def test_design_certificate_as_at_b6bfdc5(preset):
    d = design(load_scenario(preset))
    got = json.loads(json.dumps(d.to_json()["certificate"]))
    diffs = _close(got, REF["presets"][preset]["certificate"], f"{preset}.certificate", TOL)
    assert not diffs, (SOURCE, diffs[:5])
