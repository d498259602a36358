"""``phalanx sweep SWEEP.yaml --out DIR``: thousands of runs on this machine or a Ray cluster.

The sweep is expanded and checked whole before anything runs or is written
(:func:`phalanx.core.sweep.plan_sweep`, then one design per distinct design input, computed by the
engine); a mistake is one line and exit code 2. Then every pending run goes to the engine:

- ``--engine local`` (default): a process pool (spawn, ``--workers``, default the CPU count), no
  cluster, no extra dependency;
- ``--engine ray``: a local Ray (``ray.init(num_cpus=--workers)``) when no ``--address`` is given,
  or the cluster at ``--address``. Each design is put in the object store once.

Both call :func:`run_chunk` on the same inputs, so they give the same table to the last bit.

The store in DIR is resumable: every finished run is written at once as ``runs/<run_hash>.json``
(written to a temporary file, fsynced, renamed: a SIGKILL leaves either the whole file or none);
a restarted sweep skips every run whose file exists and computes only the rest. The table
``results.parquet`` + ``results.csv`` is assembled from the run files in the plan's order
(one row per resolved scenario and method; columns in :mod:`phalanx.core.sweep`).

``--runner lockstep`` runs each point as the real processes (``phalanx up --mode lockstep
--json``, one at a time by default) instead of the reference simulator.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from phalanx.core.errors import PhalanxError
from phalanx.core.sweep import (
    CERTIFICATE_COLUMNS,
    RUNNERS,
    Plan,
    Run,
    SweepError,
    certificate_columns,
    load_sweep,
    plan_sweep,
    row,
    table_columns,
)

ENGINES = ("local", "ray")
RESULTS_VERSION = 1
# one BLAS thread per worker: the workers are the parallelism, and the numbers do not depend on
# how a library splits its sums
SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("sweep", help="the sweep file (YAML)")
    p.add_argument("--out", required=True, metavar="DIR", help="results directory (created; resumed when it exists)")
    p.add_argument("--engine", choices=ENGINES, default="local", help="local process pool (default) or Ray")
    p.add_argument("--address", default=None, help="Ray: join the cluster at this address (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=None, help="worker processes / Ray CPUs (default: the CPU count)")
    p.add_argument(
        "--runner",
        choices=RUNNERS,
        default="reference",
        help="reference simulator (default) or the real processes in lockstep (small sweeps)",
    )
    p.add_argument("--plots", action="store_true", help="also draw the figures (as `phalanx sweep-report DIR`)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# --------------------------------------------------------------------------------------------
# What a worker does (the same function under every engine)


@dataclasses.dataclass(frozen=True)
class Task:
    """One run as shipped to a worker."""

    index: int
    run_hash: str
    method: str
    scenario: Any  # phalanx.core.scenario.Scenario


def design_one(key: str, scenario: Any) -> tuple[str, Any, str]:
    """(key, Design or None, error message) for one design input."""
    from phalanx.core.design import design

    try:
        return key, design(scenario), ""
    except PhalanxError as err:
        return key, None, str(err)


def run_chunk(design: Any, tasks: list[Task], runner: str) -> list[tuple[str, dict[str, Any]]]:
    """Run tasks that share one design; (run_hash, metrics) each."""
    return [(t.run_hash, run_one(design, t, runner)) for t in tasks]


def run_one(design: Any, task: Task, runner: str) -> dict[str, Any]:
    from phalanx.core.sweep import json_metrics, result_metrics

    sc = task.scenario
    if runner == "lockstep":
        return json_metrics(run_lockstep(sc, task.method, task.run_hash))
    from phalanx.cli.commands.simulate import replay_loader as loader
    from phalanx.core.simulate import simulate

    # the design ignores attacks, the network and netem's seed: the run's own scenario carries them
    d = dataclasses.replace(design, scenario=sc)
    return result_metrics(simulate(d, task.method, replay_loader=loader))


def run_lockstep(sc: Any, method: str, run_hash: str) -> dict[str, Any]:
    """One run as the real processes: ``phalanx up SCENARIO --mode lockstep --json``."""
    with tempfile.TemporaryDirectory(prefix="phalanx-sweep-") as tmp:
        scen = Path(tmp) / "scenario.json"
        scen.write_text(json.dumps(sc.model_dump(mode="json")))
        out = Path(tmp) / "run.json"
        argv = [
            sys.executable,
            "-m",
            "phalanx.cli.main",
            "up",
            str(scen),
            "--mode",
            "lockstep",
            "--duration",
            repr(sc.timing.duration_s),
            "--method",
            method,
            "--json",
            str(out),
            "--no-dashboard",
            "--quiet",
            "--run",
            f"sweep-{run_hash[:12]}",
        ]
        proc = subprocess.run(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        if proc.returncode != 0 or not out.exists():
            tail = (proc.stderr or "").strip().splitlines()[-1:] or ["no output"]
            raise RuntimeError(f"phalanx up exited {proc.returncode}: {tail[0]}")
        return dict(json.loads(out.read_text()))


def _worker_init() -> None:
    os.environ.update(SINGLE_THREAD)


# --------------------------------------------------------------------------------------------
# Engines


class LocalEngine:
    """A process pool (spawn) on this machine."""

    name = "local"

    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init
        )

    def designs(self, inputs: dict[str, Any]) -> Iterator[tuple[str, Any, str]]:
        from concurrent.futures import as_completed

        futs = [self.pool.submit(design_one, k, sc) for k, sc in inputs.items()]
        for f in as_completed(futs):
            yield f.result()

    def runs(
        self, chunks: list[tuple[str, list[Task]]], designs: dict[str, Any], runner: str
    ) -> Iterator[list[tuple[str, dict[str, Any]]]]:
        from concurrent.futures import FIRST_COMPLETED, wait

        pending = list(reversed(chunks))
        live: set[Any] = set()
        # keep a few chunks per worker in flight so a killed sweep loses little
        while pending or live:
            while pending and len(live) < 2 * self.workers:
                key, tasks = pending.pop()
                live.add(self.pool.submit(run_chunk, designs[key], tasks, runner))
            done, live = wait(live, return_when=FIRST_COMPLETED)
            for f in done:
                yield f.result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayEngine:
    """Ray: a local instance (``num_cpus=workers``) or the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int, address: str | None):
        try:
            import ray
        except ImportError:
            raise PhalanxError("--engine ray needs Ray: pip install 'phalanx[ray]'") from None
        self.ray = ray
        import logging

        if address:  # the cluster's workers do not inherit this process's environment
            ray.init(
                address=address,
                runtime_env={"env_vars": dict(SINGLE_THREAD)},
                log_to_driver=False,
                logging_level=logging.WARNING,
            )
        else:  # a local Ray's workers do (run() set SINGLE_THREAD)
            # Ray runs its workers at nice 15 by default; on a machine shared with other work
            # that starves them (a 400-run sweep took 2x the local pool's time), so run them at
            # the driver's priority, as the local pool's workers run
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", workers)))
        self._design = ray.remote(num_cpus=1)(design_one)
        self._chunk = ray.remote(num_cpus=1)(run_chunk)
        self._refs: dict[str, Any] = {}

    def designs(self, inputs: dict[str, Any]) -> Iterator[tuple[str, Any, str]]:
        ray = self.ray
        refs = [self._design.remote(k, sc) for k, sc in inputs.items()]
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            yield ray.get(done[0])

    def runs(
        self, chunks: list[tuple[str, list[Task]]], designs: dict[str, Any], runner: str
    ) -> Iterator[list[tuple[str, dict[str, Any]]]]:
        ray = self.ray
        for key in {k for k, _ in chunks}:
            if key not in self._refs:
                self._refs[key] = ray.put(designs[key])
        pending = list(reversed(chunks))
        live: list[Any] = []
        while pending or live:
            while pending and len(live) < 2 * self.workers:
                key, tasks = pending.pop()
                live.append(self._chunk.remote(self._refs[key], tasks, runner))
            done, live = ray.wait(live, num_returns=1)
            yield ray.get(done[0])

    def close(self) -> None:
        self.ray.shutdown()


# --------------------------------------------------------------------------------------------
# The store


def _dump(obj: Any) -> str:
    return json.dumps(obj, allow_nan=True, separators=(",", ":"))


class Store:
    """DIR/runs/<run_hash>.json per finished run; DIR/plan.json; DIR/results.{parquet,csv}."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"

    def check(self) -> None:
        if self.root.exists() and not self.root.is_dir():
            raise PhalanxError(f"--out {self.root}: exists and is not a directory")

    def finished(self, plan: Plan) -> set[str]:
        """Hashes of the plan's runs whose result file is whole."""
        done: set[str] = set()
        if not self.runs_dir.is_dir():
            return done
        present = {p.stem for p in self.runs_dir.glob("*.json")}
        for r in plan.runs:
            if r.run_hash in present and r.run_hash not in done and self.read(r.run_hash) is not None:
                done.add(r.run_hash)
        return done

    def read(self, run_hash: str) -> dict[str, Any] | None:
        try:
            rec = json.loads((self.runs_dir / f"{run_hash}.json").read_text())
        except (OSError, ValueError):
            return None
        return rec if isinstance(rec, dict) and rec.get("run_hash") == run_hash else None

    def start(self, plan: Plan, sweep_text: str) -> None:
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        for tmp in self.runs_dir.glob(".*.tmp"):  # a write cut short by a kill
            tmp.unlink(missing_ok=True)
        self._atomic(self.root / "sweep.yaml", sweep_text)
        self._atomic(
            self.root / "plan.json",
            _dump(
                {
                    "version": RESULTS_VERSION,
                    "name": plan.sweep.name,
                    "source": plan.sweep.source,
                    "runner": plan.runner,
                    "params": list(plan.param_names),
                    "runs": [
                        {"run_hash": r.run_hash, "method": r.method, "point": r.point, "params": r.params}
                        for r in plan.runs
                    ],
                }
            ),
        )

    def write(self, run: Run, metrics: dict[str, Any], cert: dict[str, Any]) -> None:
        rec = {
            "version": RESULTS_VERSION,
            "run_hash": run.run_hash,
            "method": run.method,
            "params": run.params,
            "metrics": metrics,
            "certificate": cert,
            "scenario": run.scenario.model_dump(mode="json"),
        }
        self._atomic(self.runs_dir / f"{run.run_hash}.json", _dump(rec), durable=True)

    def _atomic(self, path: Path, text: str, *, durable: bool = False) -> None:
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "w") as f:
            f.write(text)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)

    def assemble(self, plan: Plan) -> tuple[Path, Path]:
        """results.parquet and results.csv, one row per run of the plan, in the plan's order."""
        rows: list[dict[str, Any]] = []
        for r in plan.runs:
            rec = self.read(r.run_hash)
            if rec is None:
                raise PhalanxError(f"{self.root}: run {r.run_hash} has no result (the sweep did not finish)")
            rows.append(row(r, rec["metrics"], rec["certificate"]))
        cols = table_columns(plan.param_names, rows)
        return write_table(self.root, cols, rows, plan.param_names)


def _column_values(name: str, values: list[Any], is_param: bool) -> tuple[str, list[Any]]:
    """(kind, values): a parameter column is float, int, bool, str, list of floats or JSON."""
    if not is_param:
        return "auto", values
    present = [v for v in values if v is not None]
    if all(isinstance(v, bool) for v in present):
        return "bool", values
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return "int", values
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return "float", [None if v is None else float(v) for v in values]
    if all(isinstance(v, str) for v in present):
        return "str", values
    if all(
        isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) for v in present
    ):
        return "floats", [None if v is None else [float(x) for x in v] for v in values]
    return "json", [None if v is None else json.dumps(v) for v in values]


def write_table(root: Path, cols: list[str], rows: list[dict[str, Any]], params: tuple[str, ...]) -> tuple[Path, Path]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    fields = []
    for c in cols:
        kind, vals = _column_values(c, [r.get(c) for r in rows], c in params)
        typ = {
            "bool": pa.bool_(),
            "int": pa.int64(),
            "float": pa.float64(),
            "str": pa.string(),
            "floats": pa.list_(pa.float64()),
            "json": pa.string(),
        }.get(kind)
        if typ is None:
            typ = _metric_type(c, vals)
        arrays[c] = pa.array(vals, type=typ)
        fields.append(pa.field(c, typ))
    table = pa.Table.from_arrays([arrays[c] for c in cols], schema=pa.schema(fields))
    pq_path, csv_path = root / "results.parquet", root / "results.csv"
    tmp = root / ".results.parquet.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, pq_path)
    tmp_csv = root / ".results.csv.tmp"
    with open(tmp_csv, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_csv_cell(r.get(c)) for c in cols])
    os.replace(tmp_csv, csv_path)
    return pq_path, csv_path


def _metric_type(name: str, vals: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in vals if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.bool_()
    if present and all(isinstance(v, str) for v in present):
        return pa.string()
    if name in ("outcome", "certificate_fails", "sampled_data", "run_hash", "method"):
        return pa.string()
    if name in ("sampled_data_holds", "detected"):
        return pa.bool_()
    if name == "detector":
        return pa.string()
    return pa.float64()


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else ("-inf" if v < 0 else "nan"))
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


# --------------------------------------------------------------------------------------------
# The command


def _chunks(runs: list[Run], workers: int, runner: str) -> list[tuple[str, list[Task]]]:
    """Runs grouped by design, in plan order, in chunks small enough to spread and to lose little."""
    if runner == "lockstep":
        size = 1
    else:
        size = max(1, min(16, math.ceil(len(runs) / (4 * max(1, workers)))))
    out: list[tuple[str, list[Task]]] = []
    by_key: dict[str, list[Run]] = {}
    for r in runs:
        by_key.setdefault(r.design_key, []).append(r)
    for key, rs in by_key.items():
        for i in range(0, len(rs), size):
            out.append((key, [Task(r.index, r.run_hash, r.method, r.scenario) for r in rs[i : i + size]]))
    out.sort(key=lambda c: c[1][0].index)
    return out


def _progress(total: int, initial: int, enabled: bool, desc: str, unit: str = "run") -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=not enabled,
        mininterval=0.5,
        smoothing=0.1,
    )


def execute(
    plan: Plan,
    store: Store,
    sweep_text: str,
    *,
    engine: str,
    workers: int,
    address: str | None,
    show: bool,
    log: Callable[[str], None],
) -> dict[str, Any]:
    """Design what is needed, run what is pending, write each run as it finishes, assemble."""
    done = store.finished(plan)
    pending = [r for r in plan.runs if r.run_hash not in done]
    # the same resolved scenario and method twice in a sweep is one run
    unique: list[Run] = []
    seen: set[str] = set()
    for r in pending:
        if r.run_hash not in seen:
            seen.add(r.run_hash)
            unique.append(r)
    needed = {r.design_key: plan.designs[r.design_key] for r in unique}
    stats: dict[str, Any] = {
        "runs": len(plan.runs),
        "finished_before": len(plan.runs) - len(pending),
        "computed": 0,
        "designs": len(needed),
        "engine": engine,
        "workers": workers,
    }
    eng: LocalEngine | RayEngine | None = None
    t0 = time.perf_counter()
    try:
        designs: dict[str, Any] = {}
        if unique:
            eng = RayEngine(workers, address) if engine == "ray" else LocalEngine(workers)
            stats["workers"] = eng.workers
            first_point = {r.design_key: r for r in reversed(unique)}
            dbar = _progress(len(needed), 0, show and len(needed) > 1, "designs", unit="design")
            try:
                for key, d, err in eng.designs(needed):
                    if d is None:
                        p = first_point[key]
                        where = ", ".join(f"{k} = {json.dumps(v)}" for k, v in p.params.items()) or "base"
                        raise SweepError(f"{plan.sweep.source}: point {where}: {err}")
                    designs[key] = d
                    dbar.update(1)
            finally:
                dbar.close()
        store.start(plan, sweep_text)
        cert_json = {k: d.to_json()["certificate"] for k, d in designs.items()}
        certs: dict[tuple[str, str], dict[str, Any]] = {}
        by_hash: dict[str, list[Run]] = {}
        for r in unique:
            by_hash.setdefault(r.run_hash, []).append(r)
        if unique:
            assert eng is not None
            log(
                f"{plan.sweep.name}: {len(plan.runs)} runs, {stats['finished_before']} already done, "
                f"{len(needed)} design{'s' if len(needed) != 1 else ''}, engine {engine} × {eng.workers}"
            )
            bar = _progress(stats["finished_before"] + len(unique), stats["finished_before"], show, plan.sweep.name)
            try:
                for results in eng.runs(_chunks(unique, eng.workers, plan.runner), designs, plan.runner):
                    for h, metrics in results:
                        r = by_hash[h][0]
                        ck = (r.design_key, r.method)
                        if ck not in certs:
                            certs[ck] = certificate_columns(cert_json[r.design_key], r.method)
                        cert = certs[ck]
                        store.write(r, metrics, {k: cert[k] for k in CERTIFICATE_COLUMNS})
                        stats["computed"] += 1
                        bar.update(1)
            finally:
                bar.close()
    finally:
        if eng is not None:
            eng.close()
    stats["wall_s"] = time.perf_counter() - t0
    store.assemble(plan)
    return stats


def run(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise PhalanxError(f"--workers must be >= 1, got {args.workers}")
    if args.address and args.engine != "ray":
        raise PhalanxError("--address needs --engine ray")
    sweep = load_sweep(args.sweep)
    plan = plan_sweep(sweep, runner=args.runner)
    store = Store(Path(args.out))
    store.check()
    workers = args.workers or (1 if args.runner == "lockstep" else (os.cpu_count() or 1))
    os.environ.update({k: os.environ.get(k, v) for k, v in SINGLE_THREAD.items()})  # inherited by the workers

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr)

    show = sys.stderr.isatty() and not args.quiet
    stats = execute(
        plan,
        store,
        Path(args.sweep).read_text(),
        engine=args.engine,
        workers=workers,
        address=args.address,
        show=show,
        log=log,
    )
    print(
        f"{plan.sweep.name}: {stats['runs']} runs ({stats['computed']} computed, {stats['finished_before']} "
        f"already done) in {stats['wall_s']:.1f} s; wrote {store.root / 'results.parquet'} and results.csv",
        file=sys.stderr,
    )
    if args.plots:
        from phalanx.cli.commands.sweep_report import report

        report(store.root, quiet=args.quiet)
    return 0
