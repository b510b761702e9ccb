"""Arguments and helpers shared by the commands (nothing heavy is imported here).

The choices of ``--model``, ``--library``, ``--controller``, ``--signal`` come
from the registries, which import nothing heavy either.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from sindyc_ev.errors import UsageError

__all__ = [
    "add_output",
    "add_system",
    "add_params",
    "system_of",
    "params_of",
    "record_params",
    "parse_pairs",
    "parse_limits",
    "print_line",
    "check_seed",
    "check_positive",
    "check_scenario_args",
    "check_prediction",
    "check_size",
    "check_surrogate_size",
    "check_plan_samples",
    "MAX_TRACK_STEPS",
    "MAX_SURROGATE_FEATURES",
    "MAX_SCENARIOS",
    "MAX_PLAN_SAMPLES",
    "solver_share",
]

#: Most closed-loop steps of ``track`` (reference span / controller step): 100 000. A step takes
#: milliseconds to tens of milliseconds (NMPC), so this is up to about half an hour; a reference
#: 10⁷ s long, or sampled every 10⁻⁶ s, asked for 10⁷ steps and ran without end.
MAX_TRACK_STEPS = 100_000
#: Most library features of a loaded surrogate: 5 000. sindyc-ev's richest library (poly3 on the
#: thermal model) has a few hundred; every prediction builds an expression per feature and a
#: surrogate with 10⁵ of them ran for minutes before the first step.
MAX_SURROGATE_FEATURES = 5_000
#: Most scenarios of ``campaign``: 10 000 (each scenario is one closed loop per controller;
#: ``--scenarios 1000000`` drew scenarios and ran for hours).
MAX_SCENARIOS = 10_000
#: Most samples of a cycle the full-trip planner solves (``plan``, and the plan of ``mpc`` /
#: ``compare``): 20 000, 10 times the longest regulatory cycle (1874 s); the planner's problem
#: grows with the samples and a 200 000-row cycle ran past minutes.
MAX_PLAN_SAMPLES = 20_000


def check_size(value, limit, flag: str, what: str, args) -> None:
    """Refuse ``value`` above the safety bound ``limit`` (naming both, and ``flag``) unless
    ``--no-limits`` was given."""
    if value > limit and not getattr(args, "no_limits", False):
        raise UsageError(
            f"{flag}: {value:,.0f} {what} is above the safety bound {limit:,} (memory and time grow "
            "with it); pass --no-limits to go beyond it"
        )


def check_surrogate_size(path, flag: str, args) -> None:
    """Refuse a surrogate file with more than :data:`MAX_SURROGATE_FEATURES` library features
    before it is built (a file that does not read is left to the surrogate's own loader)."""
    from sindyc_ev.errors import SindycEvError
    from sindyc_ev.safe_load import read_json

    try:
        data = read_json(path, "surrogate file")
    except SindycEvError:
        return
    if not isinstance(data, dict):
        return
    coef, lib = data.get("coefficients"), data.get("library")
    counts = [len(row) for row in coef if isinstance(row, list)] if isinstance(coef, list) else []
    names = lib.get("feature_names") if isinstance(lib, dict) else None
    if isinstance(names, list):
        counts.append(len(names))
    if counts:
        check_size(max(counts), MAX_SURROGATE_FEATURES, f"{flag} {path}", "library features", args)


def check_plan_samples(cycle, flag: str, args) -> None:
    """Refuse a cycle of more than :data:`MAX_PLAN_SAMPLES` samples for the full-trip planner."""
    check_size(
        len(cycle),
        MAX_PLAN_SAMPLES,
        f"{flag} {getattr(cycle, 'name', '')}".rstrip(),
        "cycle samples for the full-trip planner",
        args,
    )


def add_no_plots(p: argparse.ArgumentParser) -> None:
    """``--no-plots``: the command's figures are not drawn (nor matplotlib loaded)."""
    p.add_argument(
        "--no-plots",
        action="store_true",
        help="write no figures (matplotlib is not loaded; about half a second less): for scripted and batch runs",
    )


def add_output(p: argparse.ArgumentParser, *, required: bool = True, default: Path | None = None) -> None:
    """``--out DIR`` and ``--force``."""
    p.add_argument(
        "--out",
        required=required and default is None,
        type=Path,
        default=default,
        help="output folder" + (f" (default {default})" if default is not None else ""),
    )
    p.add_argument("--force", action="store_true", help="replace an existing output folder")


def add_system(
    p: argparse.ArgumentParser, *, vehicle: bool = False, default: str | None = "general", what: str = "system"
) -> None:
    """``--model NAME`` (a registered system) or ``--system FILE.py:NAME`` (a user's System)."""
    from sindyc_ev.systems import SYSTEMS

    names = SYSTEMS.names("vehicle") if vehicle else SYSTEMS.names()
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--model", choices=names, default=None, help=f"registered {what}" + (f" (default {default})" if default else "")
    )
    g.add_argument(
        "--system", default=None, metavar="FILE.py:NAME", help="a System defined in a Python file (see the README)"
    )
    p.set_defaults(_default_model=default, _vehicle=vehicle)
    add_params(p)


def add_params(p: argparse.ArgumentParser) -> None:
    """``--vehicle NAME``, ``--params FILE.toml`` and ``--set SECTION.KEY=VALUE`` (repeatable)."""
    g = p.add_argument_group("parameters (applied in this order, each over the one before)")
    g.add_argument(
        "--vehicle",
        default=None,
        metavar="NAME",
        help="an EPA-tested vehicle as the base parameters (road-load coefficients, test weight, "
        'calibrated powertrain), e.g. "Tesla Model 3 Long Range AWD"; matched loosely, '
        "`sindyc-ev list vehicles` lists them",
    )
    g.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="parameter file: the [vehicle], [battery], [thermal], [rbatt], [smoothing], "
        "[powertrain] sections of `sindyc-ev config --default` (a run folder's params.toml "
        "or config.toml works too); for a non-vehicle system, a [params] table",
    )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        dest="settings",
        metavar="SECTION.KEY=VALUE",
        help="set one parameter, e.g. --set vehicle.mass_kg=1600 (repeatable; for a non-vehicle "
        "system --set params.KEY=VALUE)",
    )


def params_of(args, system=None):
    """The parameters ``--vehicle`` / ``--params`` / ``--set`` describe for ``system``
    (``None`` when none of them is given: the system's own)."""
    vehicle, path, settings = (
        getattr(args, "vehicle", None),
        getattr(args, "params", None),
        list(getattr(args, "settings", None) or []),
    )
    if vehicle is None and path is None and not settings:
        return None
    from sindyc_ev.ev.params import EVParams

    if system is None or isinstance(system.params, EVParams):
        from sindyc_ev.ev.config import load_params

        base = None
        if vehicle is not None:
            from sindyc_ev.ev.epa import vehicle_params

            base = vehicle_params(vehicle)
        return load_params(path, settings, base=base)
    return _dict_params(system, path, settings, vehicle)


def _dict_params(system, path, settings, vehicle) -> dict:
    """Parameters of a non-vehicle system (a dict): a ``[params]`` table and ``--set params.KEY=VALUE``."""
    from sindyc_ev.ev.config import _read_toml, parse_settings

    if vehicle is not None:
        raise UsageError(f"--vehicle gives a vehicle's parameters; {system.name} is not one of the EV models")
    data = dict(system.params)
    layers = []
    if path is not None:
        table = _read_toml(path, "parameter file")
        unknown = sorted(set(table) - {"params"})
        if unknown:
            raise UsageError(
                f"{path}: a parameter file of {system.name} holds one [params] table, got section(s) {unknown}"
            )
        layers.append((str(path), table.get("params", {})))
    sets = parse_settings(settings)
    if sets:
        unknown = sorted(set(sets) - {"params"})
        if unknown:
            raise UsageError(f"--set on {system.name} takes params.KEY=VALUE, got section(s) {unknown}")
        layers.append(("--set", sets["params"]))
    for source, table in layers:
        for key, value in table.items():
            if key not in data:
                raise UsageError(
                    f"{source}: {system.name} has no parameter {key!r}; its parameters: "
                    f"{', '.join(sorted(data)) or 'none'}"
                )
            old = data[key]
            numeric = isinstance(old, (int, float)) and not isinstance(old, bool)
            if numeric and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise UsageError(f"{source}: parameter {key} of {system.name} must be a number, got {value!r}")
            data[key] = float(value) if numeric and isinstance(old, float) else value
    return data


def system_of(args, params=None):
    """The System named by ``--model`` / ``--system`` with the parameters of ``--vehicle`` /
    ``--params`` / ``--set`` (checked to be a vehicle where one is needed)."""
    from sindyc_ev.systems import resolve_system

    system = resolve_system(args.model, args.system, params, default=args._default_model)
    if params is None:
        chosen = params_of(args, system)
        if chosen is not None:
            system = system.replace_params(chosen)
    if getattr(args, "_vehicle", False):
        from sindyc_ev.ev.roles import VehicleSignals

        VehicleSignals.of(system)
    return system


def system_dt(system, dt, flag: str = "--dt", default: float | None = 1.0):
    """The step a command runs ``system`` at: ``dt`` (the flag's value), else a discrete system's own
    ``dt_s``, else ``default``; a discrete system refuses any other step (its map steps ``dt_s`` only)."""
    from sindyc_ev.errors import UsageError

    own = getattr(system, "dt_s", None) if getattr(system, "kind", "continuous") == "discrete" else None
    if own is None:
        return default if dt is None else dt
    if dt is not None and abs(float(dt) - own) > 1e-9 * own:
        raise UsageError(
            f"{flag} {float(dt):g}: {system.name} is a discrete system whose map steps {own:g} s; "
            f"leave {flag} out or give {flag} {own:g}"
        )
    return own


def record_params(folder: Path, system) -> str:
    """Write the parameters a run used into its folder: ``params.toml`` for the EV models (read back
    with ``--params``), ``params.json`` otherwise; returns the file name."""
    from sindyc_ev.ev.params import EVParams
    from sindyc_ev.io import atomic_write_text, write_json

    if isinstance(system.params, EVParams):
        from sindyc_ev.ev.config import params_toml

        atomic_write_text(Path(folder) / "params.toml", params_toml(system.params))
        return "params.toml"
    write_json(Path(folder) / "params.json", {"system": system.name, "params": system.params_dict()})
    return "params.json"


def parse_pairs(text: str | None, flag: str, example: str = "v_mps=0.05,soc_pct=0.001") -> dict:
    """``"a=1,b=2"`` → ``{"a": 1.0, "b": 2.0}`` (a clear error otherwise)."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        name = name.strip()
        try:
            if not sep or not name:
                raise ValueError
            out[name] = float(value)
        except ValueError:
            raise UsageError(f"{flag} expects NAME=VALUE pairs, e.g. {example}; got {item[:40]!r}") from None
    return out


def parse_noise(text: str | None, system) -> dict | None:
    """``--noise v_mps=0.05,...`` → ``{state: std}`` (None if empty), checked against the states:
    every name a state of ``system``, every standard deviation a finite number >= 0."""
    noise = parse_pairs(text, "--noise") or None
    unknown = sorted(set(noise or {}) - set(system.state_names))
    if unknown:
        raise UsageError(f"--noise names unknown state(s) {unknown}; states: {', '.join(system.state_names)}")
    bad = {k: v for k, v in (noise or {}).items() if not (math.isfinite(v) and v >= 0)}
    if bad:
        name, value = next(iter(bad.items()))
        raise UsageError(
            f"--noise {name}={value:g}: a noise level is a standard deviation, a finite number >= 0 "
            f"in the state's unit, e.g. --noise {name}=0.05"
        )
    return noise


def check_seed(value, flag: str) -> None:
    """Refuse a negative seed (numpy's generators take none) naming ``flag``."""
    if value is not None and value < 0:
        raise UsageError(
            f"{flag} must be an integer >= 0 (numpy's random generators take no negative seed), got {value}"
        )


def check_positive(value, flag: str, what: str, *, maximum: float | None = None, lift: str = "") -> None:
    """Refuse ``value`` of ``flag`` unless it is a finite number > 0 (and at most ``maximum``).

    ``what`` says what the flag means ("the length of each training run in s"); ``lift`` names
    the way to lift ``maximum`` (e.g. ``"--no-limits"``), said in the message. ``None`` passes
    (the flag was not given): 0 never stands for "the default".
    """
    if value is None:
        return
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{flag} is {what}, a finite number > 0 (leave the flag out for the default), got {value:g}")
    if maximum is not None and value > maximum:
        raise UsageError(
            f"{flag} {value:g} is above the safety bound {maximum:g} ({what}; memory and time grow "
            f"with it)" + (f"; pass {lift} to go beyond it" if lift else "")
        )


def check_scenario_args(args) -> None:
    """The checks of ``mpc`` and ``compare``'s own numbers, before any work: ``--road-deviation`` a
    finite number >= 0, ``--duration`` at least :data:`sindyc_ev.ev.cycles.MIN_PLAN_DURATION_S`
    when given, the seeds >= 0, ``--prediction`` (:func:`check_prediction`). (``--noise`` is checked
    against the plant by :func:`parse_noise`.)"""
    from sindyc_ev.ev.cycles import MIN_PLAN_DURATION_S

    dev = getattr(args, "road_deviation", None)
    if dev is not None and not (math.isfinite(dev) and dev >= 0):
        raise UsageError(
            f"--road-deviation is the bound of the road's perturbation in m/s, a finite number >= 0 "
            f"(0: the nominal road's speeds), got {dev:g}"
        )
    duration = getattr(args, "duration", None)
    check_positive(duration, "--duration", "the seconds of the cycle driven")
    if duration is not None and duration < MIN_PLAN_DURATION_S:
        raise UsageError(
            f"--duration {duration:g} s is too short for a plan: at least {MIN_PLAN_DURATION_S:g} s "
            "(the controllers' default horizon); leave it out to drive the whole cycle"
        )
    for dest, flag in (("seed", "--seed"), ("road_seed", "--road-seed"), ("noise_seed", "--noise-seed")):
        check_seed(getattr(args, dest, None), flag)
    horizon = getattr(args, "horizon", None)
    if horizon is not None:
        from sindyc_ev.ev.config import MAX_HORIZON_STEPS

        if horizon < 1:
            raise UsageError(f"--horizon is the number of prediction steps, an integer >= 1, got {horizon}")
        if horizon > MAX_HORIZON_STEPS and not getattr(args, "no_limits", False):
            raise UsageError(
                f"--horizon {horizon} is above the safety bound {MAX_HORIZON_STEPS} steps (each step "
                "adds variables to every solve: memory and time grow with it); pass --no-limits "
                "to go beyond it"
            )
    check_prediction(getattr(args, "prediction", None), args)


def check_prediction(spec, args=None) -> None:
    """``--prediction``: ``true``, a registered library, or a surrogate file that loads (read and
    checked now, before any planning); anything else names the registered libraries."""
    from sindyc_ev.identification.libraries import LIBRARIES

    if spec is None or spec == "true" or spec in LIBRARIES:
        return
    path = Path(spec)
    if not (path.suffix or len(path.parts) > 1 or os.path.exists(path)):
        raise UsageError(
            f"--prediction {spec[:40]!r} is neither 'true', a registered library "
            f"({', '.join(LIBRARIES.names())}) nor a surrogate file (a path such as run/surrogate.json)"
        )
    from sindyc_ev.identification.export import load_surrogate

    check_surrogate_size(path, "--prediction", args)
    load_surrogate(path)


def parse_x0(text: str | None, system, example: str):
    """``--x0 x_m=0.5`` → the system's default state with the named states replaced."""
    x0 = system.default_x0()
    for name, value in parse_pairs(text, "--x0", example).items():
        x0[system.states.index(system.states.resolve(name))] = value
    return x0


def check_x0_in_bounds(x0, system, flag: str = "--x0") -> None:
    """Refuse an initial state that is not finite or lies outside ``system``'s state bounds: a run
    from there is not a result (the first sample is already outside)."""
    for name, value in zip(system.state_names, x0):
        lo, hi = system.state_bounds.get(name, (None, None)) if system.state_bounds else (None, None)
        lo, hi = -math.inf if lo is None else lo, math.inf if hi is None else hi
        if not (math.isfinite(value) and lo <= value <= hi):
            raise UsageError(
                f"{flag} {name}={value:g} is outside its bounds [{lo:g}, {hi:g}] (or not finite); "
                f"give an initial state inside them, e.g. {flag} {name}={min(max(0.0, lo), hi):g}"
            )


def parse_limits(text: str | None, flag: str = "--limits") -> dict:
    """``"predator=10:,x_m=-1:1"`` → ``{"predator": (10, None), "x_m": (-1, 1)}``."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            if not sep or not sep2 or not name.strip():
                raise ValueError
            low, high = (float(lo) if lo.strip() else None, float(hi) if hi.strip() else None)
        except ValueError:
            raise UsageError(
                f"{flag} expects NAME=LOWER:UPPER pairs (either side may be empty), e.g. predator=10: ; got {item!r}"
            ) from None
        if any(v is not None and not math.isfinite(v) for v in (low, high)):
            raise UsageError(
                f"{flag}: the limits of {name.strip()!r} must be finite numbers (leave a side empty "
                f"for no limit), got {item!r}"
            )
        if low is not None and high is not None and not low < high:
            raise UsageError(
                f"{flag}: the lower limit of {name.strip()!r} must be below the upper one, got "
                f"{item!r} (write LOWER:UPPER, e.g. {name.strip()}={min(low, high):g}:{max(low, high):g})"
            )
        out[name.strip()] = (low, high)
    return out


def solver_share(metrics: dict) -> str:
    """``" (solver 1.00 ms)"``: the median time inside the solver's solve call of a run's metrics, or ``""``;
    ``" (solver 1.00 ms, NLP functions 0.25 ms)"`` where the metrics also hold the time in the NLP's functions."""
    med = (metrics.get("solver_time_ms") or {}).get("median")
    fn = (metrics.get("function_time_ms") or {}).get("median")
    if med is None:
        return ""
    return f" (solver {med:.2f} ms)" if fn is None else f" (solver {med:.2f} ms, NLP functions {fn:.2f} ms)"


def print_line(text: str) -> None:
    """One summary line on standard output."""
    print(text, flush=True)


def show_progress(args) -> bool:
    """Progress bars only on a terminal: ``--no-progress`` turns them off, and so does a stderr that
    is a file or a pipe (a log would otherwise hold every frame of every bar)."""
    import sys

    return not getattr(args, "no_progress", False) and sys.stderr.isatty()


def add_stops(p) -> None:
    """``--stops creep|hold``: what the speed band allows where the cycle stands still."""
    from sindyc_ev.ev.planner_settings import STOP_MODES

    p.add_argument(
        "--stops",
        choices=STOP_MODES,
        default="creep",
        help="creep: the thesis's band (eq. 28), the car may roll at up to 1.5 m/s through a stop; "
        "hold: v = 0 wherever the cycle stands still (default creep)",
    )


#: Options whose value names a file or folder a command reads, besides the ``type=Path`` ones
#: (``--system FILE.py:NAME``, a cycle or prediction that may be a CSV or JSON path).
_PATH_TEXT_OPTIONS = ("system", "cycle", "prediction")


def input_paths(args: argparse.Namespace) -> list[Path]:
    """Every file or folder named by ``args`` that the command reads (everything but ``--out``)."""
    found: list[Path] = []
    for name, value in vars(args).items():
        if name == "out" or name.startswith("_"):
            continue
        values = value if isinstance(value, (list, tuple)) else [value]
        for v in values:
            if isinstance(v, Path):
                found.append(v)
            elif name in _PATH_TEXT_OPTIONS and isinstance(v, str) and v:
                candidate = Path(v.rsplit(":", 1)[0] if name == "system" and ":" in v else v)
                if candidate.suffix or len(candidate.parts) > 1:
                    found.append(candidate)
    return found


def check_inputs_outside_output(args: argparse.Namespace) -> None:
    """Refuse an ``--out`` that is, holds or lies inside a file or folder this command reads:
    replacing it (``--force``) would delete the command's own input."""
    out = getattr(args, "out", None)
    if not isinstance(out, Path):
        return
    target = out.resolve()
    for path in input_paths(args):
        try:
            src = path.resolve()
        except (OSError, RuntimeError):
            continue
        if src == target or target in src.parents:
            raise UsageError(
                f"--out {out} holds {path}, which this command reads: "
                f"{'--force would delete it; ' if getattr(args, 'force', False) else ''}"
                "choose another output folder"
            )
        if src.is_dir() and src in target.parents:
            raise UsageError(
                f"--out {out} is inside {path}, which this command reads; choose an output folder outside it"
            )
