"""The shell's structure: settings declared once, the design handed over, messages typed once,
and the layers a tool checks (issue 11)."""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phalanx.core import wire
from phalanx.core.errors import DesignError
from phalanx.core.handoff import design_from_payload, design_payload
from phalanx.shell.settings import (
    ROLE_SETTINGS,
    AgentSettings,
    DashboardSettings,
    RecorderSettings,
    SettingsError,
    UpSettings,
    add_arguments,
    env_of,
    flag_of,
)

ROOT = Path(__file__).resolve().parent.parent


def parse(cls, argv):
    p = argparse.ArgumentParser()
    add_arguments(p, cls)
    return cls.from_args(p.parse_args(argv))


# --------------------------------------------------------------------------------------------
# Settings


def test_flags_beat_environment_beat_config_file_beat_defaults(tmp_path, monkeypatch):
    for k in list(__import__("os").environ):
        if k.startswith("PHALANX_"):
            monkeypatch.delenv(k)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("rate: 50\nmode: realtime\nrun: from-file\ntick_timeout: 3\n")
    s = parse(AgentSettings, ["paper-case1", "--id", "2", "--config", str(cfg)])
    assert (s.rate, s.mode, s.run, s.tick_timeout, s.start_timeout) == (50.0, "realtime", "from-file", 3.0, 120.0)
    monkeypatch.setenv("PHALANX_RATE", "70")
    monkeypatch.setenv("PHALANX_RUN", "from-env")
    s = parse(AgentSettings, ["paper-case1", "--id", "2", "--config", str(cfg)])
    assert (s.rate, s.run) == (70.0, "from-env")
    s = parse(AgentSettings, ["paper-case1", "--id", "2", "--config", str(cfg), "--rate", "90", "--run", "from-flag"])
    assert (s.rate, s.run, s.mode) == (90.0, "from-flag", "realtime")


def test_every_setting_of_every_role_is_in_its_help_with_its_environment_variable():
    for role in ("agent", "leader", "netem", "adversary", "up", "dashboard", "record", "replay", "router"):
        r = subprocess.run(
            [sys.executable, "-m", "phalanx", role, "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60
        )
        assert r.returncode == 0, r.stderr
        text = " ".join(r.stdout.split())
        from phalanx.shell import settings as S

        cls = {
            "up": S.UpSettings,
            "dashboard": S.DashboardSettings,
            "record": S.RecorderSettings,
            "replay": S.ReplaySettings,
            "router": S.RouterSettings,
        }.get(role) or ROLE_SETTINGS[role]
        for name, f in cls.model_fields.items():
            extra = f.json_schema_extra or {}
            if not extra.get("cli", True) or extra.get("positional"):
                continue
            assert flag_of(name, f) in text, (role, name)
            assert env_of(name) in text, (role, name)


def test_bad_values_are_one_line_naming_flag_and_variable(tmp_path):
    with pytest.raises(SettingsError, match=r"^--rate must be a positive number, got -1.0 \(or env PHALANX_RATE\)$"):
        parse(AgentSettings, ["x", "--id", "1", "--rate", "-1"])
    with pytest.raises(
        SettingsError, match=r"^--input-wait Input should be less than 1 \(or env PHALANX_INPUT_WAIT\)$"
    ):
        parse(AgentSettings, ["x", "--id", "1", "--input-wait", "1.5"])
    assert parse(AgentSettings, ["x", "--id", "1", "--input-wait", "0.6"]).input_wait == 0.6
    with pytest.raises(SettingsError, match=r"--run .*must be non-empty and contain none of"):
        parse(AgentSettings, ["x", "--id", "1", "--run", "a/b"])
    bad = tmp_path / "c.yaml"
    bad.write_text("rate: 50\nrat: 3\n")
    with pytest.raises(SettingsError, match=rf"^--config {bad}: unknown setting 'rat'"):
        parse(AgentSettings, ["x", "--id", "1", "--config", str(bad)])
    with pytest.raises(SettingsError, match="no such file"):
        parse(AgentSettings, ["x", "--id", "1", "--zenoh-config", str(tmp_path / "none.json5")])
    r = subprocess.run(
        [sys.executable, "-m", "agents", "paper-case1", "--id", "1", "--tick-timeout", "0"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "phalanx: error: --tick-timeout must be a positive number, got 0.0 (or env PHALANX_TICK_TIMEOUT)"
    ]


def test_zenoh_config_file_sits_between_phalanx_defaults_and_the_flags(tmp_path):
    from phalanx.shell.node import zenoh_config
    from phalanx.shell.settings import RunSettings

    plain = zenoh_config(RunSettings.build(zenoh_connect="tcp/127.0.0.1:7447"))
    assert plain.get_json("scouting/multicast/enabled") == "false"
    assert plain.get_json("transport/link/tx/lease") == "5000"
    assert plain.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'
    f = tmp_path / "z.json5"
    f.write_text(
        "{ // a user's Zenoh config\n transport: {link: {tx: {lease: 3000}}},\n"
        " listen: {endpoints: ['tcp/127.0.0.1:0']}, mode: 'client' }\n"
    )
    cfg = zenoh_config(RunSettings.build(zenoh_config=f))
    assert cfg.get_json("transport/link/tx/lease") == "3000"  # the file beats Phalanx's default
    assert cfg.get_json("scouting/multicast/enabled") == "false"  # what it leaves alone keeps Phalanx's
    assert cfg.get_json("mode") == '"client"'
    cfg = zenoh_config(RunSettings.build(zenoh_config=f, zenoh_mode="peer"))
    assert cfg.get_json("mode") == '"peer"'  # a flag beats the file
    bad = tmp_path / "bad.json5"
    bad.write_text("{ transport: { no_such_key: 1 } }")
    with pytest.raises(SettingsError, match=rf"^--zenoh-config {bad}: "):
        zenoh_config(RunSettings.build(zenoh_config=bad))


def test_up_builds_every_childs_flags_from_its_settings_model(tmp_path, monkeypatch):
    from phalanx.cli import up

    for k in list(__import__("os").environ):
        if k.startswith("PHALANX_"):
            monkeypatch.delenv(k)
    s = UpSettings.build(
        scenario="paper-case2",
        mode="realtime",
        rate=150.0,
        duration=3.0,
        run="r1",
        seed=4,
        record=tmp_path / "x.mcap",
        host="127.0.0.1",
        port=0,
    )
    plan = up.plan(s, tmp_path)
    up.write_design(plan)  # up writes it while the other processes start, before the agents
    roles = [c.role for c in plan.children]
    assert roles.count("agent") == 6 and roles.count("leader") == 3 and {"netem", "adversary", "recorder"} <= set(roles)
    for c in plan.children:
        cls = {"recorder": RecorderSettings, "dashboard": DashboardSettings}.get(c.role) or ROLE_SETTINGS[c.role]
        child = parse(cls, c.argv[3:])  # [python, -m, package, ...]
        assert child.run == "r1" and child.zenoh_connect == plan.seed_ep
        if c.role in ROLE_SETTINGS:
            assert (child.mode, child.rate, child.duration, child.seed) == ("realtime", 150.0, 3.0, 4)
            assert child.design == plan.design_file and child.design.is_file()
            assert ("recorder", "0") in child.awaited
        if c.role == "netem":
            assert ("up", "0") in child.awaited


# --------------------------------------------------------------------------------------------
# The design, handed over


def test_the_design_round_trips_exactly_and_a_stale_one_is_refused(case1_design):
    sc = case1_design.scenario
    faster = sc.model_copy(update={"timing": sc.timing.model_copy(update={"dt": 0.005})})
    d = design_from_payload(design_payload(case1_design), faster)  # a realtime rate changes dt, not the gains
    for a, b in zip(case1_design.agents, d.agents, strict=True):
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, np.ndarray):
                assert x.dtype.kind == y.dtype.kind and np.array_equal(x, y), (a.id, f.name)
            elif isinstance(x, dict):
                assert all(np.array_equal(x[k], y[k]) for k in x), (a.id, f.name)
            else:
                assert x == y, (a.id, f.name)
    assert np.array_equal(case1_design.K0, d.K0)
    edited = sc.model_copy(update={"seed": sc.seed + 1})
    with pytest.raises(DesignError, match=r"^--design: computed for another scenario \('paper-case1'.*stale"):
        design_from_payload(design_payload(case1_design), edited)
    with pytest.raises(DesignError, match="not a Phalanx design file"):
        design_from_payload(b'{"format": "x"}', sc)


def test_an_agent_refuses_a_stale_design_file_in_one_line(tmp_path, case1_design):
    f = tmp_path / "design.json"
    f.write_bytes(design_payload(case1_design))
    r = subprocess.run(
        [sys.executable, "-m", "agents", "paper-case2", "--id", "1", "--design", str(f)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert f"--design {f}: computed for another scenario ('paper-case1'" in r.stderr


# --------------------------------------------------------------------------------------------
# Messages typed once


def test_every_message_kind_round_trips_through_its_encoders():
    samples = [
        wire.SensorMsg(agent=1, tick=3, t=0.003, y=[0.1, -0.2]),
        wire.MeasuredMsg(agent=1, tick=3, t=0.003, yc=[0.1, 0.2], attacked=True),
        wire.EstimateMsg(agent=2, tick=4, t=0.004, zeta=[1.0, 2.0]),
        wire.LeaderMsg(leader=0, tick=5, t=0.005, x=[1.0, -1.0], y=[1.0, 3.0]),
        wire.DeliveryMsg(
            agent=3,
            tick=5,
            t=0.005,
            topology="G1",
            inputs=[
                wire.LinkInput(src=1, weight=1.0, state=[0.5, 0.5]),
                wire.LinkInput(src=0, weight=2.0, state=[1.0, 0.0], leader=True),
            ],
        ),
        wire.TopologyMsg(
            tick=5,
            t=0.005,
            topology="G2",
            mode="forced",
            edges=[[0, 1, 1.0]],
            delivered={"0->1": 4},
            dropped={"1->2": 1},
            loss={"0->1": 0.1},
        ),
        wire.AttackMsg(agent=4, tick=6, t=0.006, ya=[0.1, 0.2], active=["a1"]),
        wire.FaultMsg(id="f1", op="kill", target="agent/3", t=1.5, state="applied", duration_s=2.0),
        wire.EpochMsg(epoch=1.7e9, rate_hz=40.0, dt=0.025, probe_ticks_per_s=301.5, probe_ticks=300),
        wire.TelemetryMsg(
            agent=5,
            tick=7,
            t=0.007,
            method="resilient",
            y=[1.0, 2.0],
            yh=[0.0, 1.0],
            zeta=[0.1, 0.2],
            xhat=[1.0, 2.0, 3.0],
            ya_hat=[0.0, 0.1],
            eps_hat=[],
            u=[0.3],
            topology="G1",
            fallback=True,
            counters={"stale": 2},
        ),
        wire.StatusMsg(
            role="agent", ident=3, tick=9, t=0.009, counters={"dropped_bad": 1}, stats={"cpu_per_tick_ms": 0.4}
        ),
        wire.PublishedMsg(role="netem", counts={"phalanx/r/net/1": 5}),
        wire.AdversaryCommand(op="start", attack=wire.AttackSpec(agents=[1], signal={"kind": "bias", "value": [1, 2]})),
        wire.NetemCommand(op="loss", edges="all", p=0.2),
        wire.ReplayCommand(op="seek", t=2.5),
        wire.CommandReply(ok=False, error="no", data={"x": 1}),
    ]
    kinds = {type(m) for m in samples}
    assert set(wire.MESSAGE_TYPES.values()) <= kinds  # every data message kind is covered
    for m in samples:
        cls = type(m)
        assert wire.decode(wire.encode(m), cls) == m
        fields = m.model_dump(mode="json", exclude={"kind"})
        assert wire.decode(wire.encode_fields(cls, **fields), cls) == m
    with pytest.raises(TypeError, match="SensorMsg has no field 'ycc'"):
        wire.encode_fields(wire.SensorMsg, agent=1, tick=0, t=0.0, ycc=[1.0])


@pytest.mark.parametrize(
    ("given", "expect"),
    [
        (None, "SMALL"),  # unset: one worker per pool
        ("", "()"),  # empty: Zenoh's defaults (Zenoh itself panics on "")
        ("(rx: (worker_threads: 2))", "(rx: (worker_threads: 2))"),  # the user's own wins
    ],
)
def test_the_shell_sizes_zenohs_runtime_unless_the_user_did_and_a_session_opens_with_it(given, expect):
    import os

    from phalanx.shell import SMALL_ZENOH_RUNTIME

    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if given is not None:
        env["ZENOH_RUNTIME"] = given
    code = (
        "import os, phalanx.shell, zenoh; c = zenoh.Config(); "
        "c.insert_json5('scouting/multicast/enabled', 'false'); s = zenoh.open(c); s.close(); "
        "print(os.environ['ZENOH_RUNTIME'])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip() == (SMALL_ZENOH_RUNTIME if expect == "SMALL" else expect)


def test_rate_auto_runs_2x_below_the_share_of_the_probe_realtime_sustains():
    """--rate auto: probe x REALTIME_SHARE (0.3, measured by bench/bench_processes.py) / 2, rounded
    down to 10 Hz (1 Hz below 20 Hz), clamped to 5..1000 Hz; no usable probe gives 10 Hz."""
    from phalanx.cli.conductor import auto_rate

    # probe ticks/s -> Hz: 301 x 0.15 = 45.2 -> 40; 241 -> 36.2 -> 30; 120 -> 18.0 -> 18; 60 -> 9.0 -> 9
    assert [auto_rate(p) for p in (301, 241, 120, 60, 10, 1e6)] == [40, 30, 18, 9, 5, 1000]
    assert [auto_rate(p) for p in (0.0, -5.0, float("nan"), float("inf"))] == [10, 10, 10, 10]


def test_the_overrun_alarm_wants_more_than_one_late_tick_and_5_percent_of_the_window(monkeypatch):
    from phalanx.shell import clock

    now = [1000.0]
    monkeypatch.setattr(clock.time, "time", lambda: now[0])
    dt = 1 / 30  # the window (0.5 s) holds 15 ticks

    def run(pattern: str) -> list[bool]:
        load, seen = clock.Load(dt), []
        for c in "." * 45 + pattern:  # 1.5 s on time: past the warm-up
            now[0] += dt
            load.tick(c == "x")
            seen.append(load.overrun)
        return seen[45:]

    assert not any(run("." * 7 + "x" + "." * 20))  # one late tick: a hiccup (6.7 % of the window)
    assert any(run("." * 7 + "xx" + "." * 20))  # two in half a second at 30 Hz: an overrun
    assert not run("." * 7 + "xx" + "." * 20)[-1]  # and it clears once they leave the window
    assert all(run("x" * 30)[2:])  # overload: on from the second miss
    now[0] = 2000.0
    load = clock.Load(1e-3)  # 1 kHz: the window holds 500 ticks, the alarm needs > 25 misses
    for i in range(2000):
        now[0] += 1e-3
        load.tick(i >= 1500 and i % 20 == 0)  # 5 %: not more than 5 %
    assert not load.overrun
    for _ in range(30):
        now[0] += 1e-3
        load.tick(True)
    assert load.overrun


# --------------------------------------------------------------------------------------------
# Layers


def test_every_command_loads_its_module_by_an_ordinary_import():
    from phalanx.cli.main import COMMANDS, load

    for name, (module, _) in COMMANDS.items():
        assert load(name).__name__ == module, name


@pytest.mark.parametrize("missing", ["bridge", "bridge.node"])
def test_a_command_whose_package_is_not_in_the_build_says_so_in_one_line(monkeypatch, capsys, missing):
    from phalanx.cli.main import main

    monkeypatch.delitem(sys.modules, "bridge.node", raising=False)
    if "bridge" in sys.modules:  # imported by an earlier test: `from bridge import node` would find it
        monkeypatch.delattr(sys.modules["bridge"], "node", raising=False)
    monkeypatch.setitem(sys.modules, missing, None)  # as if the build had no bridge/ (or no bridge/node.py)
    assert main(["foxglove"]) == 2
    assert capsys.readouterr().err.strip() == "phalanx: error: 'foxglove' is not available in this build"


@pytest.mark.parametrize(
    "package, command",
    [("agents", "agent"), ("leader", "leader"), ("netem", "netem"), ("adversary", "adversary"),
     ("dashboard", "dashboard"), ("recorder", "record"), ("bridge", "foxglove")],
)  # fmt: skip
def test_python_m_a_process_package_is_its_phalanx_command(package, command):
    """``python -m agents`` runs the module the package hands over (the shell imports no process
    package and no CLI): the same --help and the same one-line errors as ``phalanx agent``."""

    def run(*argv: str) -> tuple[int, str, str]:
        r = subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=ROOT, timeout=60)
        return r.returncode, r.stdout, r.stderr

    assert run("-m", package, "--help") == run("-m", "phalanx", command, "--help")
    rc, out, err = run("-m", package, "--no-such-flag")
    assert rc == 2 and err.splitlines()[-1].startswith("phalanx: error: "), err
    assert (rc, out, err) == run("-m", "phalanx", command, "--no-such-flag")
    # the shell before numpy: it sets one BLAS thread per process (phalanx/shell/__init__.py)
    loaded = [ln.rsplit("|", 1)[-1].strip() for ln in run("-X", "importtime", "-m", package, "--help")[2].splitlines()]
    assert loaded.index("phalanx.shell") < loaded.index("numpy"), loaded


def test_importing_the_step_code_loads_no_solver_and_no_plotting():
    code = (
        "import sys, phalanx.core.dynamics, phalanx.core.simulate, phalanx.core.netsim, phalanx.core.handoff, "
        "agents.logic, leader.logic; bad = [m for m in ('cvxpy', 'matplotlib', 'zenoh', 'phalanx.core.design') "
        "if m in sys.modules]; print(bad); sys.exit(bool(bad))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.timeout(300)
def _lint_a_copy(exe: Path, tmp_path: Path, appended: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` on a copy of the tree with ``appended[path]`` added to each file."""
    for name in ("phalanx", "agents", "leader", "netem", "adversary", "dashboard", "recorder", "bridge", "tools"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    for rel, text in appended.items():
        f = tmp_path / rel
        f.write_text(f.read_text() + text)
    return subprocess.run(
        [str(exe)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=240,
        env={"PYTHONPATH": str(tmp_path), "PATH": str(exe.parent)},
    )


def test_lint_imports_keeps_the_layers_and_fails_on_a_deliberate_violation(tmp_path):
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    ok = subprocess.run([str(exe)], capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert ok.returncode == 0, ok.stdout[-3000:]
    assert "Contracts: " in ok.stdout and " broken" in ok.stdout
    # a copy of the tree where the core imports Zenoh and the shell imports a process package
    bad = _lint_a_copy(
        exe,
        tmp_path,
        {
            "phalanx/core/graphs.py": "\nimport zenoh  # deliberate violation\n",
            "phalanx/shell/context.py": "\nimport agents.logic  # deliberate violation\n",
        },
    )
    assert bad.returncode != 0, bad.stdout[-3000:]
    out = " ".join(bad.stdout.split())
    assert "the core is pure" in out and "BROKEN" in out
    assert "phalanx.core.graphs -> zenoh" in out
    assert "processes over the shell over the core BROKEN" in out


@pytest.mark.timeout(300)
def test_lint_imports_sees_imports_by_string_and_fails_on_a_deliberate_one(tmp_path):
    """import-linter reads import statements only; tools/import_contracts.py adds every import by
    a constant string to its graph, and breaks the layers on a name computed at run time."""
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    bad = _lint_a_copy(
        exe,
        tmp_path,
        {
            # the shell reaching a process package, the core Zenoh, by string
            "phalanx/shell/context.py": (
                "\n\ndef _deliberate():\n    import importlib\n\n"
                "    return importlib.import_module('agents.logic')  # deliberate violation\n"
            ),
            "phalanx/core/graphs.py": "\n\ndef _deliberate():\n    return __import__('zenoh')  # deliberate violation\n",
            # a name no contract can follow
            "phalanx/shell/clock.py": (
                "\n\ndef _deliberate(name):\n    from importlib import import_module as im\n\n"
                "    return im(name)  # deliberate violation\n"
            ),
        },
    )
    assert bad.returncode != 0, bad.stdout[-3000:]
    out = " ".join(bad.stdout.split())
    assert "the CLI over the processes over the shell over the core BROKEN" in out, out[-3000:]
    assert "phalanx.shell.context -> agents.logic" in out, out[-3000:]  # the line names the module
    assert "Of these, imports by string: - phalanx.shell.context -> agents.logic (l." in out
    assert "importlib.import_module('agents.logic')" in out
    assert "phalanx.core.graphs -> zenoh" in out  # the core's purity: broken too
    assert "Of these, imports by string: - phalanx.core.graphs -> zenoh (l." in out
    assert "): return __import__('zenoh')" in out
    assert "Imports by a name computed at run time" in out and "- phalanx.shell.clock (l." in out
    assert "return im(name)" in out
    assert "phalanx.core.components" not in out  # the sanctioned registry (dynamic_imports)


def test_the_string_import_scanner_follows_constant_names_and_flags_computed_ones(tmp_path, monkeypatch):
    """tools/import_contracts.py: which calls are imports by string, and which it cannot follow."""
    monkeypatch.syspath_prepend(str(ROOT))
    from tools.import_contracts import string_imports

    pkg = tmp_path / "strpkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text(
        "import importlib\n"
        "import importlib.util as iu\n"
        "import threading\n"
        "from importlib import import_module as im\n\n\n"
        "def f(name):\n"
        "    importlib.import_module('agents.node')\n"
        "    im('.b', package='strpkg.sub')\n"
        "    __import__('zenoh')\n"
        "    iu.find_spec('recorder')\n"
        "    threading.Thread(target=importlib.import_module, args=('phalanx.core.simulate',)).start()\n"
        "    im(name)\n"
        "    im('.c')\n"
        "    return importlib.import_module\n"
    )
    (pkg / "sub" / "quiet.py").write_text("import importlib  # a mention in a comment: import_module\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    got = [(s.importer, s.imported, s.line_number) for s in string_imports(("strpkg",))]
    assert got == [
        ("strpkg.a", "agents.node", 8),
        ("strpkg.a", "strpkg.sub.b", 9),
        ("strpkg.a", "zenoh", 10),
        ("strpkg.a", "recorder", 11),
        ("strpkg.a", "phalanx.core.simulate", 12),
        ("strpkg.a", None, 13),  # a name computed at run time
        ("strpkg.a", None, 14),  # relative, without its package
        ("strpkg.a", None, 15),  # import_module handed on
    ], got


def test_no_process_package_opens_a_session_or_handles_a_signal_of_its_own():
    """One node runtime for every process: only :class:`phalanx.shell.node.Node` opens a Zenoh
    session and installs the stop signal handlers (one stop event, that every role's loop checks)."""
    import ast

    found = []
    for package in ("agents", "leader", "netem", "adversary", "dashboard", "recorder", "bridge"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                    owner = node.func.value
                    name = f"{owner.id}.{node.func.attr}" if isinstance(owner, ast.Name) else ""
                    if name in ("zenoh.open", "signal.signal", "signal.set_wakeup_fd"):
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {name}")
    assert found == []
