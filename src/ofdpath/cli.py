"""Command line: argument parsing, progress and exit codes. No geometry here.

Each command lives in ``ofdpath.commands.<name>`` and provides ``register(subparsers)``, which
adds its parser and sets ``func`` (called with the parsed namespace, returns an exit code).
Options shared by several commands are added by the ``add_*_options`` helpers below so that
every command spells them the same way.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tomllib

from ofdpath import __version__
from ofdpath.config import PlanConfig, ToolConfig, parse_tool
from ofdpath.errors import ConfigError, OfdpathError
from ofdpath.surface.intake import INTAKE_OPTIONS, TOOL_SIDES, UNITS_MM, load_mesh

#: Defaults of the intake options: those of :func:`~ofdpath.surface.intake.load_mesh`.
INTAKE_DEFAULTS = {dest: load_mesh.__kwdefaults__[kw] for kw, dest in INTAKE_OPTIONS.items()}

# Order of appearance in `ofdpath --help`.
COMMANDS = ["demo", "plan", "batch", "compare", "field", "detect", "detect_bench", "verify", "inspect"]


def add_mesh_options(p: argparse.ArgumentParser) -> None:
    """Intake options: units, scale, tool side, component and hole handling."""
    d = INTAKE_DEFAULTS
    g = p.add_argument_group("mesh intake")
    g.add_argument("--units", choices=list(UNITS_MM), default=d["units"],
                   help=f"unit of the file's coordinates (default: {d['units']})")
    g.add_argument("--scale", type=float, default=d["scale"], metavar="F",
                   help=f"multiply coordinates by F after the unit conversion (default: {d['scale']:g})")
    g.add_argument("--fit", type=float, default=d["fit"], metavar="MM",
                   help="scale so that the largest extent is MM millimetres (overrides --units and --scale)")
    g.add_argument("--tool-side", choices=list(TOOL_SIDES), default=d["tool_side"],
                   help="side of the file's coordinates the tool comes from; it becomes +Z of the "
                        f"part (default: {d['tool_side']})")
    g.add_argument("--largest-component", action="store_true", default=d["largest_component"],
                   help="keep the largest connected component instead of refusing several")
    g.add_argument("--fill-holes", action="store_true", default=d["fill_holes"],
                   help="close the inner boundary loops (holes) before planning")


class Several(argparse.Action):
    """An option given once per value (``--tool ball:2 --tool bullnose:5:1``): the values in
    order, a list. The command line's values replace a config file's (which sets the default)
    instead of adding to them, as every other option's do."""

    def __call__(self, parser, namespace, values, option_string=None):
        cur = getattr(namespace, self.dest, None)
        if cur is None or cur is self.default:
            cur = []
        setattr(namespace, self.dest, [*cur, values])


def add_tool_options(p: argparse.ArgumentParser, *, several: bool = False) -> None:
    """Cutter and tolerance options (mm, mm/s); ``several``: ``--tool`` may be repeated (a
    list, ``compare``)."""
    t = ToolConfig
    g = p.add_argument_group("tool")
    if several:
        g.add_argument("--tool", default=None, metavar="SHAPE:R[:RC]", action=Several,
                       help="the cutter: ball:R, bullnose:R:RC (corner radius RC < R) or "
                            f"flat:R, radii in mm (default: a ball of --tool-radius, "
                            f"ball:{t.radius_mm:g}); repeat it to compare cutters, one row each")
    else:
        g.add_argument("--tool", default=None, metavar="SHAPE:R[:RC]",
                       help="the cutter: ball:R, bullnose:R:RC (corner radius RC < R) or "
                            "flat:R, radii in mm (default: a ball of --tool-radius, "
                            f"ball:{t.radius_mm:g})")
    g.add_argument("--tool-radius", type=float, default=None, metavar="MM",
                   help=f"ball radius r in mm (default: {t.radius_mm:g}); another cutter: --tool")
    g.add_argument("--tool-lead", default=None, metavar="MIN[:MAX]",
                   help="lead range in degrees of a flat or bull-nose cutter in the feed "
                        f"direction (default: {t.lead_min_deg:g}:{t.lead_max_deg:g})")
    g.add_argument("--scallop", type=float, default=t.scallop_mm, metavar="MM",
                   help=f"maximum scallop height h in mm (default: {t.scallop_mm:g})")
    g.add_argument("--feed", type=float, default=t.feed_mm_s, metavar="MM_S",
                   help=f"programmed feed F0 in mm/s (default: {t.feed_mm_s:g})")
    g.add_argument("--shank-diameter", type=float, default=t.shank_diameter_mm, metavar="MM",
                   help="shank diameter in mm (default: the ball's, 2 r)")
    g.add_argument("--shank-length", type=float, default=t.shank_length_mm, metavar="MM",
                   help=f"shank length above the ball centre in mm (default: {t.shank_length_mm:g})")
    g.add_argument("--holder-diameter", type=float, default=t.holder_diameter_mm, metavar="MM",
                   help=f"tool holder diameter in mm (default: {t.holder_diameter_mm:g})")
    g.add_argument("--holder-length", type=float, default=t.holder_length_mm, metavar="MM",
                   help=f"tool holder length in mm (default: {t.holder_length_mm:g})")


def add_machine_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("machine")
    g.add_argument("--machine", default=PlanConfig.machine, metavar="NAME|FILE.toml",
                   help=f"built-in machine name or a machine TOML file (default: {PlanConfig.machine})")


def tool_config(args: argparse.Namespace) -> ToolConfig:
    """Build the checked :class:`~ofdpath.config.ToolConfig` from parsed options."""
    shape, radius, corner = "ball", ToolConfig.radius_mm, None
    spec = getattr(args, "tool", None)
    if spec is not None:
        shape, radius, corner = parse_tool(spec)
        if args.tool_radius is not None and args.tool_radius != radius:
            raise ConfigError(f"--tool {spec} and --tool-radius {args.tool_radius:g}: give one "
                              "of them")
    elif args.tool_radius is not None:
        radius = args.tool_radius
    lead = {}
    if getattr(args, "tool_lead", None) is not None:
        parts = str(args.tool_lead).split(":")
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            raise ConfigError(f"--tool-lead: {args.tool_lead!r}: expected MIN[:MAX] in degrees") from None
        if len(vals) not in (1, 2):
            raise ConfigError(f"--tool-lead: {args.tool_lead!r}: expected MIN[:MAX] in degrees")
        lead = {"lead_min_deg": vals[0],
                "lead_max_deg": vals[1] if len(vals) == 2 else max(vals[0], ToolConfig.lead_max_deg)}
    return ToolConfig(radius_mm=radius, scallop_mm=args.scallop, feed_mm_s=args.feed,
                      shank_diameter_mm=args.shank_diameter, shank_length_mm=args.shank_length,
                      holder_diameter_mm=args.holder_diameter,
                      holder_length_mm=args.holder_length, shape=shape,
                      corner_radius_mm=corner, **lead)


def intake_kwargs(args: argparse.Namespace) -> dict:
    """Keywords of :func:`ofdpath.surface.intake.load_mesh` from the intake options of ``args``."""
    return {kw: getattr(args, dest) for kw, dest in INTAKE_OPTIONS.items()}


def load_mesh_from_args(args: argparse.Namespace, path: str):
    """Load and validate a mesh with the intake options of ``args``."""
    return load_mesh(path, **intake_kwargs(args))


#: The exit codes of every command (``ofdpath --help`` and the README's table list them).
EXIT_CODES = {
    0: "done (verify: the program passes)",
    1: "internal error: one line, --debug shows the traceback (batch: a part had one)",
    2: "bad input: one line on stderr naming the file or option, nothing written "
       "(plan: also no program passed its simulation; batch: a part had bad input)",
    3: "verify only: the program fails the verdict, or too few samples were judged for one",
    130: "interrupted (SIGINT): nothing half-written (batch keeps the finished parts)",
    141: "the reader of stdout went away (a closed pipe)",
    143: "terminated (SIGTERM): as SIGINT",
}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ofdpath",
        description="5-axis finishing toolpaths on triangular meshes. Units: mm, s, degrees.",
        epilog="exit codes:\n" + "\n".join(f"  {k:<4} {v}" for k, v in EXIT_CODES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"ofdpath {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    # By name, not at the top: COMMANDS is the registry (and the --help order), and each
    # command module imports this one for the add_*_options helpers (a cycle at the top).
    for name in COMMANDS:
        importlib.import_module(f"ofdpath.commands.{name}").register(sub)
    return parser


def _config_file(argv: list[str]) -> str | None:
    """The ``--config`` file of ``argv``; one only (a second would silently lose to the first,
    or override it: the order would be a guess)."""
    found: list[str] = []
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            found.append(argv[i + 1])
        elif a.startswith("--config="):
            found.append(a.split("=", 1)[1])
    if len(found) > 1:
        raise ConfigError(f"--config: given {len(found)} times ({', '.join(found)}); "
                          "give one file")
    return found[0] if found else None


def _toml_kind(value: object) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), type(value).__name__)


def _config_value(action: argparse.Action, value: object, where: str) -> object:
    """``value`` of a config key checked as the command line checks the option's text: a flag
    takes only true / false, a float option numbers, an int option integers, any other option
    a string (through the option's own type), and a list only where the option takes several
    values. Raises :class:`ConfigError` with ``where`` (the file and key)."""
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {_toml_kind(value)} {value!r}")
        return value    # the key is the option's dest: its value, whichever way it stores
    several = isinstance(action, Several)
    if not isinstance(action, (argparse._StoreAction, Several)):
        raise ConfigError(f"{where}: not an option a config file can set")
    many = action.nargs in ("+", "*") or isinstance(action.nargs, int) or several
    if isinstance(value, list):
        if not many:
            raise ConfigError(f"{where} takes one value, got a list {value!r}")
        if action.nargs == "+" and not value:
            raise ConfigError(f"{where} takes at least one value, got an empty list")
        items = value
    else:
        items = [value]     # one value, also for an option that takes several (as on the line)

    def one(v: object) -> object:
        if action.type is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{where} must be a number, got {_toml_kind(v)} {v!r}")
            v = float(v)
        elif action.type is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{where} must be an integer, got {_toml_kind(v)} {v!r}")
        else:
            if not isinstance(v, str):
                raise ConfigError(f"{where} must be a string, got {_toml_kind(v)} {v!r}")
            if action.type is not None:
                try:
                    v = action.type(v)
                except (TypeError, ValueError, argparse.ArgumentTypeError):
                    raise ConfigError(f"{where} = {v!r} is not valid") from None
        if action.choices is not None and v not in action.choices:
            raise ConfigError(f"{where} must be one of {', '.join(map(str, action.choices))}, "
                              f"got {v!r}")
        return v

    if several and not items:
        raise ConfigError(f"{where} takes at least one value, got an empty list")
    out = [one(v) for v in items]
    return out if many else out[0]


def apply_config_file(parser: argparse.ArgumentParser, argv: list[str], path: str) -> None:
    """Make the values of a TOML file the defaults of the chosen command (the CLI overrides).

    Keys are option names with dashes or underscores (``tool-radius = 1.5``); tables are
    flattened, so ``[tool] radius = 1.5`` is ``tool-radius``. Values are checked as the command
    line checks the option (:func:`_config_value`): ``no-verify = true`` (a TOML boolean, not
    a string), numbers for number options, integers for integer options, strings for the
    others, a list only for an option that takes several values. One ``--config`` only.
    """
    where_file = f"--config {path}"
    if os.path.exists(path) and not os.path.isfile(path):
        raise ConfigError(f"{where_file}: not a regular file")   # a named pipe would block
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{where_file}: file not found") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{where_file}: not a UTF-8 text file") from None
    except OSError as exc:
        raise ConfigError(f"{where_file}: cannot read ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where_file}: invalid TOML ({str(exc).splitlines()[0]})") from None
    flat: dict[str, object] = {}
    shown: dict[str, str] = {}

    def walk(d: dict, prefix: str) -> None:
        for k, v in d.items():
            key = f"{prefix}{k}".replace("-", "_")
            if isinstance(v, dict):
                walk(v, key + "_")
            else:
                flat[key] = v
                shown[key] = key.replace("_", "-")

    walk(data, "")
    sub_action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    command = next((a for a in argv if a in sub_action.choices), None)
    if command is None:
        return
    sp = sub_action.choices[command]
    dests = {a.dest: a for a in sp._actions if a.option_strings}
    for key, value in flat.items():
        if key not in dests or key in ("help", "config"):
            raise ConfigError(f"{where_file}: unknown option {shown[key]!r} for '{command}'")
        flat[key] = _config_value(dests[key], value, f"{where_file}: {shown[key]}")
    sp.set_defaults(**flat)


#: Options whose values may start with a dash (``--tool-side -z``), which argparse would
#: otherwise read as an option of their own.
_DASH_VALUES = ("--tool-side",)


def join_dash_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in _DASH_VALUES and i + 1 < len(argv) and argv[i + 1][:1] == "-" \
                and len(argv[i + 1]) == 2:
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


class _Parser(argparse.ArgumentParser):
    """Usage mistakes end in one line, as every other bad input does (``--help`` shows the
    usage)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` runs (staging directories
    are removed, nothing half-written stays). Not an ``Exception``: no handler of a part's
    failure may take it for one."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    """Run the command line; SIGTERM ends it as SIGINT does (exit 143, nothing written)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _main(argv)
    except Terminated:
        print("ofdpath: terminated", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, old)


def _main(argv: list[str] | None = None) -> int:
    argv = join_dash_values(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    try:
        cfg = _config_file(argv)
        if cfg is not None:
            apply_config_file(parser, argv, cfg)
    except OfdpathError as exc:
        print(f"ofdpath: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return exc.exit_code
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except OfdpathError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"ofdpath: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("ofdpath: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (`ofdpath ... | head`): stop quietly, as cat does.
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 141
    except Exception as exc:  # internal error: exit 1, traceback only with --debug
        if args.debug:
            raise
        print(f"ofdpath: internal error: {type(exc).__name__}: {exc} (rerun with --debug)",
              file=sys.stderr)
        return 1
