"""Components: controllers, attacks, network impairments and detectors, found by name.

A component is a class deriving one of Phalanx's component bases (:class:`phalanx.core.method.Method`
for a controller, and the attack, impairment and detector bases of their modules). Phalanx finds
them in two ways, the same for its built-ins and for a user's package:

- **entry points** in the group ``phalanx.<kind>`` (``phalanx.methods``, ``phalanx.attacks``,
  ``phalanx.impairments``, ``phalanx.detectors``) of any installed distribution, as pytest
  plugins and Gymnasium environments are found: ``resilient = phalanx.core.methods.resilient:Resilient``
  in Phalanx's own ``pyproject.toml``, ``my-pi = my_controller:PIFormation`` in a user's;
- **``module:Name``** in a scenario field, for one-off local code (the module must be importable).

What is installed, and from where, is listed by ``phalanx components``. A name that is not
installed, a module that does not import, an object that is not a component of that kind: one
:class:`ComponentError` naming the scenario field and the component, which the CLI prints as one
line with exit code 2. Nothing here runs a component; the modules that use one check what it
returns (:mod:`phalanx.core.method` for a controller's blocks and shapes).

Reading the installed distributions' metadata is the only thing this module does outside the
process (``importlib.metadata``); it does it once per process and kind.
"""

from __future__ import annotations

import importlib.metadata as md
from dataclasses import dataclass
from typing import Any

from phalanx.core.errors import ScenarioError

KINDS: dict[str, str] = {
    "methods": "method",
    "attacks": "attack",
    "impairments": "impairment",
    "detectors": "detector",
}

# Phalanx's own entry points (as in its pyproject.toml): used when Phalanx runs from a source tree
# that is not installed, so that the built-ins are still found the same way (by target string)
BUILTIN: dict[str, dict[str, str]] = {
    "methods": {
        "resilient": "phalanx.core.methods.resilient:Resilient",
        "paper": "phalanx.core.methods.paper:Paper",
        "no-compensation": "phalanx.core.methods.no_compensation:NoCompensation",
        "standard": "phalanx.core.methods.standard:Standard",
    },
    "attacks": {
        "ramp": "phalanx.core.attack_kinds.ramp:Ramp",
        "bias": "phalanx.core.attack_kinds.bias:Bias",
        "sine": "phalanx.core.attack_kinds.sine:Sine",
        "polynomial": "phalanx.core.attack_kinds.polynomial:Polynomial",
        "random_walk": "phalanx.core.attack_kinds.random_walk:RandomWalk",
        "none": "phalanx.core.attack_kinds.none:NoAttack",
        "replay": "phalanx.core.attack_kinds.replay:Replay",
        "worst-case": "phalanx.core.attack_kinds.worst_case:WorstCase",
    },
    "impairments": {
        "bernoulli": "phalanx.core.impairments.bernoulli:Bernoulli",
        "gilbert-elliott": "phalanx.core.impairments.gilbert_elliott:GilbertElliott",
        "delay": "phalanx.core.impairments.delay:Delay",
        "partition": "phalanx.core.impairments.partition:Partition",
    },
    "detectors": {
        "chi2": "phalanx.core.detectors.chi2:Chi2",
        "cusum": "phalanx.core.detectors.cusum:Cusum",
    },
}
DISTRIBUTION = "phalanx"


class ComponentError(ScenarioError):
    """A component that cannot be found, loaded or used, with the scenario field that names it."""


@dataclass(frozen=True)
class Entry:
    """An installed component: its kind, name, ``module:attr`` target and where it comes from."""

    kind: str
    name: str
    target: str
    origin: str

    @property
    def builtin(self) -> bool:
        return self.origin.startswith(DISTRIBUTION + " ")


_entries: dict[str, dict[str, Entry]] = {}
_loaded: dict[tuple[str, str], Any] = {}


def group(kind: str) -> str:
    """The entry-point group of a kind: ``phalanx.methods`` and so on."""
    if kind not in KINDS:
        raise ValueError(f"unknown component kind '{kind}' (kinds: {', '.join(KINDS)})")
    return f"phalanx.{kind}"


def available(kind: str) -> dict[str, Entry]:
    """Every installed component of ``kind`` by name (entry points; nothing imported)."""
    hit = _entries.get(kind)
    if hit is not None:
        return hit
    out: dict[str, Entry] = {}
    own = False
    for ep in md.entry_points(group=group(kind)):
        dist = getattr(ep, "dist", None)
        name = dist.metadata["Name"] if dist is not None else "?"
        version = dist.version if dist is not None else "?"
        own = own or name == DISTRIBUTION
        origin = f"{name} {version}" + (" (built-in)" if name == DISTRIBUTION else "")
        if ep.name in out and out[ep.name].builtin:
            continue  # a user's package cannot shadow a built-in's name
        out[ep.name] = Entry(kind, ep.name, ep.value, origin)
    if not own:  # a source tree run without being installed: the same targets, from the table
        for name, target in BUILTIN[kind].items():
            out.setdefault(name, Entry(kind, name, target, f"{DISTRIBUTION} (built-in, not installed)"))
    _entries[kind] = out
    return out


def names(kind: str) -> list[str]:
    """The installed names of ``kind``: the built-ins first, in their table's order, then the rest."""
    entries = available(kind)
    first = [n for n in BUILTIN[kind] if n in entries]
    return first + sorted(n for n in entries if n not in BUILTIN[kind])


def _import(target: str) -> Any:
    """What ``module:attr.path`` names, loaded as the standard library loads an entry point (a
    ``module:Name`` given in a scenario, or a built-in of a source tree not installed, the same way)."""
    return md.EntryPoint(name=target, value=target, group="phalanx").load()


def load(kind: str, ref: str, *, field: str, base: type, source: str | None = None) -> Any:
    """The component class ``ref`` names: an installed name or ``module:Name``.

    Raises
    ------
    ComponentError
        Naming ``field``: unknown name, a module that fails to import, an attribute that is not
        there, or an object that is not a subclass of ``base``.
    """
    what = KINDS[kind]
    key = (kind, ref)
    hit = _loaded.get(key)
    if hit is not None:
        return hit
    if ":" in ref:
        target, where = ref, f"{what} '{ref}'"
    else:
        entries = available(kind)
        entry = entries.get(ref)
        if entry is None:
            known = ", ".join(names(kind)) or "none"
            raise ComponentError(
                field, f"unknown {what} '{ref}' (installed: {known}; or give module:Name)", source
            ) from None
        target, where = entry.target, f"{what} '{ref}' ({entry.target} from {entry.origin})"
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise ComponentError(field, f"{where}: expected module:Name", source)
    try:
        obj = _import(target)
    except ModuleNotFoundError as err:
        raise ComponentError(field, f"{where} cannot be imported: {err}", source) from None
    except AttributeError:
        raise ComponentError(field, f"{where}: module '{module}' has no '{attr}'", source) from None
    except Exception as err:  # noqa: BLE001 - a user's module failing as it imports: one line
        raise ComponentError(
            field,
            f"{where} failed to import: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}",
            source,
        ) from None
    if not (isinstance(obj, type) and issubclass(obj, base)):
        raise ComponentError(
            field,
            f"{where} is not {'an' if what[0] in 'aeiou' else 'a'} {what} (a class deriving {base.__module__}.{base.__name__})",
            source,
        )
    _loaded[key] = obj
    return obj


def reset() -> None:
    """Forget what was found and loaded (tests that install or write components)."""
    _entries.clear()
    _loaded.clear()
