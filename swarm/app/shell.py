"""One shell for every process: options from pydantic models, logging, signals, exit codes.

Every process of the swarm (agent, vehicle, plume server, router, launcher)
repeats the same things; they live here once:

- the command line is built from the process's frozen pydantic config model
  (``add_model_options``): one option per field, nested models flattened (the
  shared Zenoh options come from ``NetworkConfig`` this way). A field names its
  flag, environment variable and metavar in ``json_schema_extra``
  (``{"flag": "--id", "env": "AGENT_ID"}``); otherwise the flag is the field
  name with dashes, a trailing unit ``_s`` or ``_m`` dropped. argparse only
  collects strings: every check is the model's, once;
- values come from the flag, else the field's environment variable, else the
  model's default (so compose can pass ``AGENT_ID``);
- a validation error becomes one line naming the flag (``--id``, not
  ``agent_id``) and the bad value: ``swarm agent: error: --id: Input should be
  greater than or equal to 1 (got '0')``;
- ``run_process`` sets up logging, turns SIGINT / SIGTERM into a stop event and
  maps the outcome to the exit code: 0 stopped, 1 link failure, 2 bad input.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ValidationError

from swarm.core.errors import ConfigError, GraphError, LinkError, SwarmError

EXIT_OK = 0
EXIT_LINK_FAILURE = 1
EXIT_BAD_INPUT = 2
#: Stopped by a signal before its work began (a launch's start-up): 128 + SIGINT.
EXIT_INTERRUPTED = 130

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"

_M = TypeVar("_M", bound=BaseModel)
_UNIT_SUFFIXES = ("_s", "_m")


@dataclass(frozen=True)
class OptionSpec:
    """One command-line option for one (possibly nested) model field."""

    path: tuple[str, ...]  # field names from the top model down
    flag: str  # e.g. "--id"
    env: str | None  # environment variable read when the flag is absent
    kind: Literal["value", "list", "tuple", "true", "false"]
    arity: int  # values of a tuple option

    @property
    def dest(self) -> str:
        return "opt__" + "__".join(self.path)


def _default_flag(name: str) -> str:
    for suffix in _UNIT_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
            break
    return "--" + name.replace("_", "-")


def _strip_optional(annotation: Any) -> Any:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    inner = _strip_optional(annotation)
    return inner if isinstance(inner, type) and issubclass(inner, BaseModel) else None


def _choices(annotation: Any) -> list[str] | None:
    inner = _strip_optional(annotation)
    if typing.get_origin(inner) is Literal:
        return [str(v) for v in typing.get_args(inner)]
    return None


def _kind(annotation: Any, default: Any) -> tuple[str, int]:
    inner = _strip_optional(annotation)
    origin = typing.get_origin(inner)
    if inner is bool:
        return ("false" if default is True else "true"), 0
    if origin is list:
        return "list", 0
    if origin is tuple:
        args = [a for a in typing.get_args(inner) if a is not Ellipsis]
        return "tuple", len(args)
    return "value", 1


def _metavar(name: str, annotation: Any) -> str:
    for suffix, shown in (("_hz", "HZ"), ("_s", "S"), ("_m", "M")):
        if name.endswith(suffix):
            return shown
    inner = _strip_optional(annotation)
    return {int: "N", float: "X"}.get(inner, "TEXT")


def _help(field: Any, default: Any, env: str | None, kind: str) -> str:
    # A flag that turns a field off says what the flag does ("flag_help"); the field's
    # description says what the field means.
    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
    text = str(extra.get("flag_help") or field.description or "").rstrip(".")
    shown = None
    if field.is_required():
        shown = "required"
    elif "default" in text:  # the description says it better
        shown = None
    elif kind == "value" and default is not None and not isinstance(default, BaseModel):
        shown = f"default {default}"
    elif kind == "tuple" and default is not None:
        shown = "default " + " ".join(str(v) for v in default)
    parts = [p for p in (shown, f"env {env}" if env else None) if p]
    return f"{text} ({'; '.join(parts)})" if parts else text


def add_model_options(
    parser: argparse.ArgumentParser,
    model: type[BaseModel],
    *,
    skip: Sequence[str] = (),
    _prefix: tuple[str, ...] = (),
    _group: Any = None,
) -> list[OptionSpec]:
    """Add one option per field of model (recursively); return their specs.

    skip: dotted field paths ("scenario", "dynamics.controller_drift") the caller
    handles itself or that mean nothing on this command line.
    Options default to "absent" (argparse.SUPPRESS), so the model's own
    defaults apply and ``model_fields_set`` tells what the user gave.
    """
    specs: list[OptionSpec] = []
    target = _group or parser
    for name, field in model.model_fields.items():
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        path = (*_prefix, name)
        if ".".join(path) in skip:
            continue
        nested = _nested_model(field.annotation)
        if nested is not None:
            title = str(extra.get("group") or (nested.__doc__ or name).strip().splitlines()[0])
            group = parser.add_argument_group(title.rstrip("."))
            specs += add_model_options(parser, nested, skip=skip, _prefix=path, _group=group)
            continue
        default = field.get_default(call_default_factory=True)
        kind, arity = _kind(field.annotation, default)
        flag = str(extra.get("flag") or _default_flag(name))
        env = extra.get("env")
        spec = OptionSpec(path, flag, str(env) if env else None, kind, arity)  # type: ignore[arg-type]
        kwargs: dict[str, Any] = {"dest": spec.dest, "default": argparse.SUPPRESS,
                                  "help": _help(field, default, spec.env, kind)}
        if kind in ("true", "false"):
            kwargs["action"] = "store_const"
            kwargs["const"] = kind == "true"
        else:
            choices = _choices(field.annotation)
            kwargs["metavar"] = extra.get("metavar") or (
                "{" + ",".join(choices) + "}" if choices else _metavar(name, field.annotation))
            if kind == "list":
                kwargs["action"] = "append"
            elif kind == "tuple":
                kwargs["nargs"] = arity
                if isinstance(kwargs["metavar"], str) and arity > 1:
                    kwargs["metavar"] = tuple(
                        extra.get("metavars") or [kwargs["metavar"]] * arity)
        target.add_argument(flag, **kwargs)
        specs.append(spec)
    return specs


def _set(data: dict, path: tuple[str, ...], value: Any) -> None:
    for key in path[:-1]:
        data = data.setdefault(key, {})
    data[path[-1]] = value


def options_data(
    ns: argparse.Namespace, specs: Sequence[OptionSpec], environ: Mapping[str, str] | None = None
) -> dict:
    """The nested dict the user gave: flags first, else environment variables."""
    env = os.environ if environ is None else environ
    data: dict = {}
    for spec in specs:
        if hasattr(ns, spec.dest):
            _set(data, spec.path, getattr(ns, spec.dest))
        elif spec.env and env.get(spec.env, "") != "":
            raw = env[spec.env]
            value: Any = raw
            if spec.kind == "list":
                value = [v for v in raw.split(",") if v]
            elif spec.kind == "tuple":
                value = raw.split()
            elif spec.kind in ("true", "false"):
                value = raw.strip().lower() in ("1", "true", "yes", "on")
            _set(data, spec.path, value)
    return data


def _shown(value: Any) -> str:
    # Values came from a command line or the environment: show them as typed.
    if value is None or isinstance(value, dict):
        return ""
    if isinstance(value, list | tuple):
        return " (got " + " ".join(str(v) for v in value) + ")"
    return f" (got {value})" if isinstance(value, str) else f" (got {value!r})"


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit 2)."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def flag_error(err: ValidationError, specs: Sequence[OptionSpec], prog: str) -> str:
    """One line: `prog: error: --flag: message (got value)` for each problem, joined by '; '."""
    by_path = {spec.path: spec.flag for spec in specs}
    parts = []
    for e in err.errors():
        loc = tuple(str(p) for p in e["loc"] if not isinstance(p, int))
        flag = next((by_path[loc[:k]] for k in range(len(loc), 0, -1) if loc[:k] in by_path),
                    ".".join(loc) or None)
        shown = _shown(e.get("input"))
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(f"{flag}: {msg}{shown}" if flag else f"{msg}{shown}")
    return f"{prog}: error: " + "; ".join(parts)


def parse_model(
    model: type[_M],
    parser: argparse.ArgumentParser,
    specs: Sequence[OptionSpec],
    argv: Sequence[str] | None,
    *,
    prepare: Callable[[dict, argparse.Namespace], dict] | None = None,
    environ: Mapping[str, str] | None = None,
) -> tuple[_M, argparse.Namespace]:
    """Parse argv into a validated model. Raises ConfigError with the one-line message.

    prepare(data, ns) may fill in values derived from others (a scenario's
    start position, say) before validation; a ConfigError from it is passed on.
    """
    ns = parser.parse_args(argv)
    data = options_data(ns, specs, environ)
    if prepare is not None:
        data = prepare(data, ns)
    try:
        return model.model_validate(data), ns
    except ValidationError as err:
        raise ConfigError(flag_error(err, specs, parser.prog)) from None


def add_log_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log-level", default="INFO",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="stderr log level (default INFO)")
    parser.add_argument("-v", "--verbose", action="store_const", const="DEBUG",
                        dest="log_level", help="the same as --log-level DEBUG")


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level, format=LOG_FORMAT, stream=sys.stderr, force=True)


class StopOnSignals:
    """Context manager: SIGINT / SIGTERM set `event` (main thread only; restored after).

    The handler does not call ``event.set()`` itself. A Python signal handler runs in
    the main thread between two bytecodes, possibly while that thread holds the event's
    own lock inside ``Event.wait`` (every stop-aware loop here waits on it), and the
    set would then wait for that lock forever: a router killed with its launcher hung
    so (py-spy showed the handler blocked in ``Condition.__enter__``). The handler only
    writes a byte to a pipe (a system call, no lock); a relay thread sets the event.
    """

    def __init__(self, event: threading.Event | None = None) -> None:
        self.event = event or threading.Event()
        self._previous: dict[int, Any] = {}
        self._pipe: tuple[int, int] | None = None
        self._relay: threading.Thread | None = None

    def __enter__(self) -> threading.Event:
        if threading.current_thread() is not threading.main_thread():
            return self.event
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)  # a burst of signals must never block the handler
        self._pipe = (read_fd, write_fd)
        self._relay = threading.Thread(target=self._relay_signals, args=(read_fd,),
                                       name="signal-relay", daemon=True)
        self._relay.start()

        def on_signal(signum: int, frame: object) -> None:
            try:
                os.write(write_fd, b"s")
            except OSError:  # pipe full (the event is being set anyway) or closed
                pass

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, on_signal)
        return self.event

    def _relay_signals(self, read_fd: int) -> None:
        while True:
            try:
                data = os.read(read_fd, 64)
            except OSError:
                return
            if not data or b"q" in data:  # closed, or __exit__'s quit byte
                return
            self.event.set()

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        if self._pipe is not None:
            read_fd, write_fd = self._pipe
            try:
                os.write(write_fd, b"q")
            except OSError:
                pass
            if self._relay is not None:
                self._relay.join(1.0)
            os.close(write_fd)
            os.close(read_fd)
            self._pipe = self._relay = None


def run_plain(
    parser: argparse.ArgumentParser,
    argv: Sequence[str] | None,
    body: Callable[[argparse.Namespace, threading.Event], int | None],
    check: Callable[[argparse.Namespace], argparse.Namespace] | None = None,
) -> int:
    """run_process for a command whose options are plain argparse (no config model):
    check(ns) may validate and fill in the namespace, raising ConfigError."""

    def parse() -> tuple[argparse.Namespace, argparse.Namespace]:
        ns = parser.parse_args(argv)
        ns = check(ns) if check is not None else ns
        return ns, ns

    return run_process(parser.prog, parse, body)


def freeze_startup_objects() -> None:
    """Collect once, then leave every object alive now out of the garbage collector's
    later passes (gc.freeze). A process's imports (pymavlink's dialect, zenoh, numpy,
    pydantic) leave about 80 000 objects that a full collection would walk at each
    pass, 15-70 ms on these machines: a control tick of 20-50 ms cannot absorb that.
    Call it once, before a loop that must keep its rate."""
    import gc

    gc.collect()
    gc.freeze()


def run_process(
    prog: str,
    parse: Callable[[], tuple[Any, argparse.Namespace]],
    body: Callable[[Any, threading.Event], int | None],
) -> int:
    """Parse, set up logging and signals, run body(config, stop); return the exit code.

    0: body returned (stopped by a signal or done); 1: LinkError (a link could
    not open or failed) or another SwarmError; 2: bad input (ConfigError,
    GraphError, or argparse's own usage error); 130: stopped before its work began
    (a KeyboardInterrupt with a text, as processes.StartupStopped). Errors print one line on
    stderr, `prog: error: ...` once.
    """
    try:
        config, ns = parse()
    except SystemExit as exc:  # --help (0) or argparse's usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    except (ConfigError, GraphError) as err:
        print(_one_error_line(prog, err), file=sys.stderr)
        return EXIT_BAD_INPUT
    setup_logging(getattr(ns, "log_level", "INFO") or "INFO")
    with StopOnSignals() as stop:
        try:
            return int(body(config, stop) or EXIT_OK)
        except (ConfigError, GraphError) as err:
            print(_one_error_line(prog, err), file=sys.stderr)
            return EXIT_BAD_INPUT
        except LinkError as err:
            print(f"{prog}: link error: {err}", file=sys.stderr)
            return EXIT_LINK_FAILURE
        except SwarmError as err:
            print(f"{prog}: failed: {err}", file=sys.stderr)
            return EXIT_LINK_FAILURE
        except KeyboardInterrupt as err:
            if str(err):  # a stop during start-up (processes.StartupStopped): nothing ran
                print(f"{prog}: {err}", file=sys.stderr)
                return EXIT_INTERRUPTED
            return EXIT_OK  # a SIGINT before the handler was installed


def _one_error_line(prog: str, err: Exception) -> str:
    text = " ".join(str(err).split("\n"))
    prefix = f"{prog}: error: "
    return text if text.startswith(prefix) else prefix + text


MAX_SYSTEM_ID = 255  # MAVLink system ids, and so agent ids, are 1..255


def parse_id_list(text: str, flag: str) -> list[int]:
    """Ids from "3", a range "1-64" or a list "1,3,5-8" (no repeats), within 1..255.

    Raises ConfigError naming flag and the bad part.
    """
    ids: list[int] = []
    for part in str(text).split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ConfigError(f"{flag}: not an id, range A-B or list of them: {text!r}") from None
        if not 1 <= first <= last <= MAX_SYSTEM_ID:
            raise ConfigError(f"{flag}: {part.strip()!r} is not a range within "
                              f"1-{MAX_SYSTEM_ID} (got {text!r})")
        ids.extend(range(first, last + 1))
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{flag}: ids repeat in {text!r}")
    return ids


__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_INTERRUPTED",
    "MAX_SYSTEM_ID",
    "EXIT_LINK_FAILURE",
    "EXIT_OK",
    "LOG_FORMAT",
    "freeze_startup_objects",
    "OneLineParser",
    "OptionSpec",
    "parse_id_list",
    "StopOnSignals",
    "add_log_option",
    "add_model_options",
    "flag_error",
    "options_data",
    "parse_model",
    "run_plain",
    "run_process",
    "setup_logging",
]
