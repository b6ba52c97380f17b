"""Command-line flags from a dataclass: one ``--flag`` per field, its default the field's, its help the field's.

Every subcommand whose options are a dataclass (``train-bc``'s ``BCArgs``, ``train-sarl``'s ``Args``,
``reproduce``'s ``ReproduceArgs``) is parsed through this module, and so can the simulator's ``SimConfig``:

    names = ("human_num", "scenario", "robot_visible")
    add_flags(parser.add_argument_group("simulator"), SimConfig, only=names,
              helps={"human_num": "number of humans"})
    ...
    config = SimConfig(**flag_values(SimConfig, ns, only=names))

and, to let only the flags given override a file's settings, ``add_flags(..., given_only=True)`` and
``SimConfig.from_dict({**from_file, **flag_values(SimConfig, ns, only=names)})``.

The rules, by the field's default:

- the flag is ``--`` + the field name with ``_`` written ``-`` (``human_num`` -> ``--human-num``);
- ``False``: a switch that turns it on (``--quick``); ``True``: ``--name`` / ``--no-name``;
- an ``Enum`` member: its values are the choices, the value given is the member's value (a string);
- ``None``: a string unless the field says otherwise; anything else: parsed as the default's type
  (``int``, ``float``, ``str``, ``Path``); a list default (``default_factory``) takes ``nargs="+"``.

A field says more through its metadata, which ``flag()`` writes: ``help``, and ``type``, ``choices``,
``nargs``, ``metavar`` passed on to ``add_argument``. Without metadata the help can come from ``helps``.
"""
from __future__ import annotations

import argparse
import dataclasses
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from snce_nav.sim.config import SimConfig
from snce_nav.sim.errors import ConfigFileError

_PASSED_ON = ("type", "choices", "nargs", "metavar")


def flag(default: Any = dataclasses.MISSING, help: str = "", *, default_factory: Any = dataclasses.MISSING,
         **options: Any) -> Any:
    """A dataclass field with its command-line help (and optionally ``type``, ``choices``, ``nargs``,
    ``metavar``): ``epochs: int = flag(200, "passes over the demonstrations")``."""
    unknown = sorted(set(options) - set(_PASSED_ON))
    if unknown:
        raise TypeError(f"flag() got unknown options {unknown}; it knows {list(_PASSED_ON)}")
    metadata = {"help": help, **options}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def flag_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"field {f.name!r} has no default: a flag needs one")


def _fields(cls: type, only: Iterable[str] | None, skip: Iterable[str]) -> list[dataclasses.Field]:
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    names = list(by_name) if only is None else list(only)
    unknown = [n for n in names if n not in by_name] + [n for n in skip if n not in by_name]
    if unknown:
        raise ValueError(f"{cls.__name__} has no field {unknown[0]!r}")
    skipped = set(skip)
    return [by_name[n] for n in names if n not in skipped]


def add_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, *,
              only: Iterable[str] | None = None, skip: Iterable[str] = (),
              helps: Mapping[str, str] | None = None, given_only: bool = False) -> list[str]:
    """Add one flag per field of the dataclass ``cls`` (in field order; ``only`` picks and orders some,
    ``skip`` leaves some out) to ``parser`` (a parser or an argument group). ``helps`` gives the help of
    fields without a ``flag()`` help. With ``given_only`` a flag not given leaves no value in the namespace
    (so ``flag_values`` holds only the flags given, e.g. to override a configuration file); the help still
    shows the field's default. Returns the names of the fields added."""
    helps = dict(helps or {})
    unset = {"default": argparse.SUPPRESS} if given_only else {}
    added = []
    for f in _fields(cls, only, skip):
        default = _default(f)
        meta = dict(f.metadata)
        text = (meta.pop("help", "") or helps.get(f.name, "")).replace("%", "%%")  # argparse formats help with %
        options = {k: meta[k] for k in _PASSED_ON if k in meta}
        name = flag_name(f.name)
        if isinstance(default, bool):
            if default or given_only:  # overriding a file's setting needs both --x and --no-x
                parser.add_argument(name, action=argparse.BooleanOptionalAction,
                                    help=f"{text} (default: {'on' if default else 'off'})".lstrip(),
                                    **{"default": default, **unset})
            else:
                parser.add_argument(name, action="store_true", help=text or None, **unset)
            added.append(f.name)
            continue
        if isinstance(default, Enum):
            options.setdefault("choices", [m.value for m in type(default)])
            default = default.value
        if isinstance(default, list):
            options.setdefault("nargs", "+")
            options.setdefault("type", type(default[0]) if default else str)
        elif default is None:
            options.setdefault("type", str)
        else:
            options.setdefault("type", type(default))
        shown = (" ".join(map(str, default)) if isinstance(default, list) else str(default)).replace("%", "%%")
        parser.add_argument(name, help=f"{text} (default: {shown})".lstrip(),
                            **{"default": default, **unset}, **options)
        added.append(f.name)
    return added


def flag_values(cls: type, ns: argparse.Namespace, *, only: Iterable[str] | None = None,
                skip: Iterable[str] = ()) -> dict[str, Any]:
    """The parsed values of ``cls``'s flags, by field name: ``cls(**flag_values(cls, ns))``. Flags added
    with ``given_only`` and not given are left out."""
    return {f.name: getattr(ns, f.name) for f in _fields(cls, only, skip) if hasattr(ns, f.name)}


__all__ = ["add_flags", "flag", "flag_name", "flag_values"]


# ---------------------------------------------------------------------------- the simulator's flags
SIM_FLAGS = ("human_num", "scenario", "robot_visible", "kinematics", "randomize_attributes")
SIM_HELP = {"human_num": "number of humans", "scenario": "where starts and goals lie",
            "robot_visible": "humans react to the robot", "kinematics": "the robot's action space",
            "randomize_attributes": "humans' v_pref ~ U[0.5, 1.5] and radius ~ U[0.3, 0.5]"}


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    """Simulator options shared by every command that runs episodes, made from SimConfig's fields. A flag
    given overrides --sim-config's value; a flag not given leaves the file's (or SimConfig's default)."""
    g = p.add_argument_group("simulator")
    add_flags(g, SimConfig, only=SIM_FLAGS, helps=SIM_HELP, given_only=True)
    g.add_argument("--sim-config", type=Path, default=None,
                   help="YAML/JSON file of SimConfig fields (the options above, when given, override it)")


def read_sim_config_file(path: Path) -> SimConfig:
    """``SimConfig.from_file`` for the command line: the error names the flag and the file."""
    try:
        return SimConfig.from_file(path)
    except ConfigFileError as exc:
        raise ConfigFileError(f"--sim-config {exc}") from None


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    """--sim-config's file sets the configuration (SimConfig's defaults without one); the simulator flags
    given on the command line override it."""
    config = SimConfig() if args.sim_config is None else read_sim_config_file(args.sim_config)
    overrides = flag_values(SimConfig, args, only=SIM_FLAGS)
    return dataclasses.replace(config, **overrides) if overrides else config


def run_command(register: Callable[[Any], Any], command: str, prog: str,
                argv: Sequence[str] | None = None) -> int:
    """Run one subcommand as its own program (``python -m <module> [flags]``): a parser holding only
    ``command``, registered by the same ``register`` the ``snce-nav`` CLI uses, so both read the same flags."""
    import sys

    parser = argparse.ArgumentParser(prog=prog)
    register(parser.add_subparsers(dest="command", required=True))
    ns = parser.parse_args([command, *(sys.argv[1:] if argv is None else argv)])
    return int(ns.func(ns))
