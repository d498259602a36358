"""import-linter contracts that also see imports by string (``lint-imports`` loads them from
``pyproject.toml``'s ``contract_types``; the tool puts the working directory on ``sys.path``).

import-linter builds its graph from ``import`` statements only: ``importlib.import_module("agents.node")``
is invisible to it, so a module could depend on a layer above it and every contract would stay
kept. Before checking, these contract types add every import by a constant string in the root
packages to the graph, as an import of that module on that line:

- ``importlib.import_module("x")`` (``import_module`` however imported, a relative name with a
  constant ``package=``), ``__import__("x")``, ``importlib.util.find_spec("x")`` (a probe by name is a
  dependency by name), and a thread started on one (``Thread(target=importlib.import_module,
  args=("x",))``, the recorder's warm-up);
- any other use of them (a name computed at run time, ``import_module`` passed around) is an
  *unfollowed* site: the layers contract is broken by it, naming file and line, unless its module
  is listed in ``dynamic_imports`` with the reason in the configuration.

``layers_with_strings`` is import-linter's ``layers`` and ``forbidden_with_strings`` its
``forbidden`` over that graph (same options, plus ``dynamic_imports`` for the first).
``tests/test_shell.py`` shows a deliberate string import breaking the contract.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grimp
from importlinter.application import output
from importlinter.contracts.forbidden import ForbiddenContract
from importlinter.contracts.layers import LayersContract
from importlinter.domain import fields
from importlinter.domain.contract import ContractCheck

IMPORTERS = {"import_module", "__import__", "find_spec"}


@dataclass(frozen=True)
class StringImport:
    importer: str  # the module the call is in
    imported: str | None  # the module it names; None: not a constant (an unfollowed site)
    path: str
    line_number: int
    line_contents: str


def _module_files(root: str) -> dict[str, Path]:
    """Every module of the root package ``root`` and its file (found as grimp finds the package)."""
    spec = importlib.util.find_spec(root)
    if spec is None or not spec.submodule_search_locations:
        return {}
    base = Path(next(iter(spec.submodule_search_locations)))
    out: dict[str, Path] = {}
    for f in sorted(base.rglob("*.py")):
        parts = list(f.relative_to(base).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        if any(not p.isidentifier() for p in parts):
            continue
        out[".".join([root, *parts])] = f
    return out


def _resolve(name: str, package: str | None) -> str | None:
    if not name.startswith("."):
        return name
    if package is None:
        return None
    try:
        return importlib.util.resolve_name(name, package)
    except (ImportError, ValueError):
        return None


def _const_str(node: ast.AST | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


class _Scanner(ast.NodeVisitor):
    """The string imports of one module."""

    def __init__(self, module: str, path: Path, source: str):
        self.module, self.path = module, path
        self.lines = source.splitlines()
        self.found: list[StringImport] = []
        self.importlib_names = {"importlib"}  # import importlib [as il]
        self.util_names: set[str] = set()  # from importlib import util [as u]; import importlib.util as u
        self.direct_names = {"__import__"}  # from importlib import import_module [as im]
        self.consumed: set[int] = set()  # ids of the references a recognised call used

    # what a name refers to
    def _is_importer(self, node: ast.AST) -> bool:
        if isinstance(node, ast.Name):
            return node.id in self.direct_names
        if isinstance(node, ast.Attribute) and node.attr in IMPORTERS:
            v = node.value
            if isinstance(v, ast.Name):
                return v.id in self.importlib_names | self.util_names | {"builtins"}
            if isinstance(v, ast.Attribute) and v.attr == "util" and isinstance(v.value, ast.Name):
                return v.value.id in self.importlib_names
        return False

    def _add(self, node: ast.AST, imported: str | None) -> None:
        line = getattr(node, "lineno", 0)
        text = self.lines[line - 1].strip() if 0 < line <= len(self.lines) else ""
        self.found.append(StringImport(self.module, imported, str(self.path), line, text))

    def visit_Import(self, node: ast.Import) -> None:
        for a in node.names:
            if a.name == "importlib":
                self.importlib_names.add(a.asname or "importlib")
            elif a.name == "importlib.util" and a.asname:
                self.util_names.add(a.asname)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.module == "importlib" and node.level == 0:
            for a in node.names:
                if a.name == "import_module":
                    self.direct_names.add(a.asname or a.name)
                elif a.name == "util":
                    self.util_names.add(a.asname or "util")
        elif node.module == "importlib.util" and node.level == 0:
            for a in node.names:
                if a.name == "find_spec":
                    self.direct_names.add(a.asname or a.name)

    def visit_Call(self, node: ast.Call) -> None:
        if self._is_importer(node.func):
            self.consumed.add(id(node.func))
            name = _const_str(node.args[0]) if node.args else _const_str(_kw(node, "name"))
            package = _const_str(node.args[1] if len(node.args) > 1 else _kw(node, "package"))
            self._add(node, None if name is None else _resolve(name, package))
        else:
            target = _kw(node, "target")
            args = _kw(node, "args")
            if target is not None and self._is_importer(target):
                self.consumed.add(id(target))
                first = args.elts[0] if isinstance(args, ast.Tuple | ast.List) and args.elts else None
                name = _const_str(first)
                self._add(node, name if name is not None and not name.startswith(".") else None)
        self.generic_visit(node)

    def leftover(self, tree: ast.AST) -> None:
        """References to an importer that no recognised call used: unfollowed."""
        for node in ast.walk(tree):
            if self._is_importer(node) and id(node) not in self.consumed:
                self._add(node, None)


def _kw(node: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in node.keywords if k.arg == name), None)


@functools.cache
def string_imports(roots: tuple[str, ...]) -> tuple[StringImport, ...]:
    """Every import by string in the root packages ``roots``."""
    out: list[StringImport] = []
    for root in roots:
        for module, path in _module_files(root).items():
            source = path.read_text(encoding="utf-8")
            if not any(word in source for word in IMPORTERS):
                continue
            tree = ast.parse(source, filename=str(path))
            scanner = _Scanner(module, path, source)
            for node in ast.walk(tree):  # the aliases first (an import inside a function counts too)
                if isinstance(node, ast.Import):
                    scanner.visit_Import(node)
                elif isinstance(node, ast.ImportFrom):
                    scanner.visit_ImportFrom(node)
            scanner.visit(tree)  # then the calls
            scanner.leftover(tree)
            out.extend(scanner.found)
    return tuple(out)


def _roots(session_options: dict[str, Any]) -> tuple[str, ...]:
    roots = session_options.get("root_packages") or [session_options["root_package"]]
    return tuple(sorted(roots))


def add_string_imports(
    graph: grimp.ImportGraph, session_options: dict[str, Any]
) -> tuple[list[tuple[str, str, int, str]], list[StringImport]]:
    """Put the constant string imports into ``graph``; return them (importer, imported as added,
    line, text) and the unfollowed sites."""
    roots = _roots(session_options)
    added: list[tuple[str, str, int, str]] = []
    unfollowed = []
    for s in string_imports(roots):
        if s.imported is None:
            unfollowed.append(s)
            continue
        imported = s.imported
        top = imported.split(".")[0]
        if top not in roots:  # an external package: grimp squashes it to its top-level name
            imported = top
        elif imported not in graph.modules:  # no such module of ours: its nearest parent that is
            while "." in imported and imported not in graph.modules:
                imported = imported.rpartition(".")[0]
        graph.add_import(
            importer=s.importer, imported=imported, line_number=s.line_number, line_contents=s.line_contents
        )
        added.append((s.importer, imported, s.line_number, s.line_contents))
    return added, unfollowed


def _links(data: Any) -> set[tuple[str, str]]:
    """The (importer, imported) pairs anywhere in a broken contract's metadata."""
    if isinstance(data, dict):
        out = set().union(*(_links(v) for v in data.values())) if data else set()
        if isinstance(data.get("importer"), str) and isinstance(data.get("imported"), str):
            out.add((data["importer"], data["imported"]))
        return out
    if isinstance(data, list | tuple):
        return set().union(*(_links(v) for v in data)) if data else set()
    return set()


def render_string_imports(check: ContractCheck) -> None:
    """Which imports of the broken chains are by string (import-linter prints only their line)."""
    links = _links({k: v for k, v in check.metadata.items() if k != "string_imports"})
    rows = [r for r in check.metadata.get("string_imports", []) if (r[0], r[1]) in links]
    if rows:
        output.print("Of these, imports by string:")
        output.new_line()
        for importer, imported, line, text in rows:
            output.print_error(f"- {importer} -> {imported} (l.{line}): {text}", bold=False)
        output.new_line()


class LayersWithStrings(LayersContract):
    """``layers``, over a graph with the imports by constant string; an unfollowed site breaks it
    unless its module is in ``dynamic_imports``."""

    type_name = "layers_with_strings"
    dynamic_imports = fields.SetField(subfield=fields.StringField(), required=False)

    def check(self, graph: grimp.ImportGraph, verbose: bool, **kwargs: Any) -> ContractCheck:
        added, unfollowed = add_string_imports(graph, self.session_options)
        allowed: set[str] = set(self.dynamic_imports or set())  # type: ignore[call-overload]
        bad = [s for s in unfollowed if s.importer not in allowed]
        check = super().check(graph, verbose, **kwargs)
        check.metadata["unfollowed"] = [(s.path, s.line_number, s.importer, s.line_contents) for s in bad]
        check.metadata["string_imports"] = added
        check.kept = check.kept and not bad
        return check

    def render_broken_contract(self, check: ContractCheck) -> None:
        super().render_broken_contract(check)
        render_string_imports(check)
        rows = check.metadata.get("unfollowed") or []
        if rows:
            output.print("Imports by a name computed at run time (no contract can follow them):")
            output.new_line()
            for path, line, module, text in rows:
                output.print_error(f"- {module} (l.{line}, {path}): {text}", bold=False)
            output.new_line()
            output.print("Import the module by name, or list its module in dynamic_imports with the reason.")
            output.new_line()


class ForbiddenWithStrings(ForbiddenContract):
    """``forbidden``, over a graph with the imports by constant string."""

    type_name = "forbidden_with_strings"

    def check(self, graph: grimp.ImportGraph, verbose: bool, **kwargs: Any) -> ContractCheck:
        added, _ = add_string_imports(graph, self.session_options)
        check = super().check(graph, verbose, **kwargs)
        check.metadata["string_imports"] = added
        return check

    def render_broken_contract(self, check: ContractCheck) -> None:
        super().render_broken_contract(check)
        render_string_imports(check)
