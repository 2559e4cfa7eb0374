"""Scenario files: the conditions of a greeter run in TOML, parsed into the harness's own configs.

    scenario = load_scenario("crowd")                      # a shipped file, scenarios/conditions/crowd.toml
    scenario = load_scenario("my/conditions.toml")         # any file
    scenario.trial, scenario.world, scenario.faults         # TrialConfig, WorldConfig, named faults

A file has up to six sections, every one optional (docs/scenarios.md has each field, its unit and
its default): ``[protocol]`` (values of the greeter's own flags), ``[placement]`` (where the
participant stands and whether they walk in), ``[timing]``, ``[world]`` (scene variant, lighting,
``[[world.props]]``), ``[[bystanders]]`` (other people, placed per trial) and ``[faults.NAME]``
(the fault campaign's faults, by name, with their parameters). Angles are degrees in the file and
radians in the configs. Every problem is one ``ScenarioError`` line naming the file and the field;
unknown keys are refused with the known ones.

The override rule: a flag given on the command line wins over the file's ``[protocol]`` value;
the file wins over the flag's default. ``explicit_options`` tells which flags were given.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

from scenarios.faults.plan import FAULTS
from scenarios.trial import BystanderConfig, ProtocolError, TrialConfig
from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.types import ALL_CLASSES
from sim.scene import AVATAR_KINDS, PROP_KINDS, VARIANTS, PropSpec
from sim.sensors import NOISE_MODELS
from sim.world import WorldConfig

SHIPPED_PACKAGE = "scenarios.conditions"
SHIPPED_LABEL = "scenarios/conditions"      # how errors name a shipped file, installed or not
PROTOCOL_KEYS = ("participants", "trials", "gestures", "seed", "sensing", "pool")   # GreeterConfig fields
MAX_BYSTANDERS = 8
_REQUIRED = object()


class ScenarioError(ProtocolError):
    """A scenario file that cannot be used: one line, ``FILE: FIELD: problem``."""


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file: its conditions as the harness's configs."""

    name: str                         # the file's stem
    source: str                       # the file as errors name it
    description: str                  # the file's header comment
    protocol: dict[str, Any] = field(default_factory=dict)   # greeter flag values the file sets (PROTOCOL_KEYS)
    trial: TrialConfig = field(default_factory=TrialConfig)
    world: WorldConfig = field(default_factory=WorldConfig)  # its sensing is the run's --sensing
    faults: dict[str, dict[str, Any]] = field(default_factory=dict)   # fault name -> parameters (FaultPlan.params)

    @property
    def summary(self) -> str:
        """The header comment's first sentence, without a leading ``NAME:``."""
        text = " ".join(self.description.split())
        text = text.removeprefix(f"{self.name}:").strip()
        end = re.search(r"\.(\s|$)", text)
        return text[:end.start() + 1] if end else text


# --- where files are --------------------------------------------------------------------------------


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped in ``scenarios/conditions/``, sorted."""
    return sorted(p.name[:-5] for p in resources.files(SHIPPED_PACKAGE).iterdir() if p.name.endswith(".toml"))


def is_shipped_name(name: str) -> bool:
    """Whether ``name`` is a bare name (no folder, no .toml), which names a shipped file."""
    return "/" not in name and "\\" not in name and not name.endswith(".toml")


def _read(name_or_path: str) -> tuple[str, str]:
    """(label for errors, text) of a shipped name or a file path."""
    if is_shipped_name(name_or_path):
        if name_or_path not in shipped_scenarios():
            raise ScenarioError(f"{name_or_path}: no shipped scenario of that name; shipped: "
                                f"{', '.join(shipped_scenarios())} (or give a path to a .toml file)")
        label = f"{SHIPPED_LABEL}/{name_or_path}.toml"
        data = resources.files(SHIPPED_PACKAGE).joinpath(f"{name_or_path}.toml").read_bytes()
    else:
        label, path = name_or_path, Path(name_or_path)
        if not path.is_file():
            raise ScenarioError(f"{label}: no such file (shipped scenarios: {', '.join(shipped_scenarios())})")
        try:
            data = path.read_bytes()
        except OSError as e:
            raise ScenarioError(f"{label}: cannot be read: {e.strerror or e}") from None
    try:
        return label, data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{label}: not UTF-8 text (byte {e.start})") from None


def _header(text: str) -> str:
    """The comment lines at the top of the file (after any blank lines), without their '#'."""
    lines = []
    for line in text.lstrip().splitlines():
        if not line.startswith("#"):
            break
        lines.append(line[1:].strip())
    return "\n".join(lines).strip()


def _parse_toml(label: str, text: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        message = str(e)
        where = re.search(r"\s*\(at line (\d+), column (\d+)\)$", message)
        if where:
            reason = message[:where.start()]
            raise ScenarioError(f"{label}: line {where.group(1)}: invalid TOML: {reason} (column {where.group(2)})") from None
        end = re.search(r"\s*\(at end of document\)$", message)
        reason = message[:end.start()] if end else message
        raise ScenarioError(f"{label}: line {max(1, len(text.splitlines()))}: invalid TOML: {reason} "
                            "(at the end of the file)") from None


# --- typed reads, each error naming the file and the field -----------------------------------------------


def _show(value: Any) -> str:
    """A value as the file spells it."""
    return json.dumps(value, default=str)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


class _Table:
    """One table of the file: refuses unknown keys, reads typed values."""

    def __init__(self, label: str, prefix: str, data: Any, known: Sequence[str]):
        self.label, self.prefix = label, prefix
        if not isinstance(data, dict):
            raise self.error(None, f"expected a table, got {_show(data)}")
        self.data = data
        unknown = [k for k in data if k not in known]
        if unknown:
            raise self.error(unknown[0], f"unknown key; known: {', '.join(known)}")

    def name(self, key: str | None) -> str:
        """The field's full name (``section.key``)."""
        if key is None:
            return self.prefix
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str | None, message: str) -> ScenarioError:
        """The one-line error of a field."""
        return ScenarioError(f"{self.label}: {self.name(key)}: {message}")

    def get(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise self.error(key, "missing (required)")
        return default

    def number(self, key: str, default: Any, lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> float:
        """A number in [lo, hi] (or (lo, hi] with ``lo_open``)."""
        value = self.get(key, default)
        if not _is_number(value) or not math.isfinite(value):
            raise self.error(key, f"expected a number{' in ' + unit if unit else ''}, got {_show(value)}")
        self._check_bounds(key, value, lo, hi, lo_open, unit)
        return float(value)

    def _check_bounds(self, key: str, value: float, lo: float, hi: float, lo_open: bool, unit: str) -> None:
        if value < lo or value > hi or (lo_open and value == lo):
            low = f"> {lo:g}" if lo_open else f">= {lo:g}"
            raise self.error(key, f"{_show(value)} is out of range: must be {low} and <= {hi:g}{' ' + unit if unit else ''}")

    def integer(self, key: str, default: Any, lo: int, hi: int) -> int:
        """An integer in [lo, hi]."""
        value = self.get(key, default)
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.error(key, f"expected an integer, got {_show(value)}")
        if not lo <= value <= hi:
            raise self.error(key, f"{value} is out of range: must be >= {lo} and <= {hi}")
        return value

    def boolean(self, key: str, default: Any) -> bool:
        """true or false."""
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {_show(value)}")
        return value

    def choice(self, key: str, default: Any, choices: Sequence[str]) -> str:
        """One of ``choices``."""
        value = self.get(key, default)
        if not isinstance(value, str) or value not in choices:
            raise self.error(key, f"{_show(value)} is not one of {', '.join(choices)}")
        return value

    def names(self, key: str, default: Any, choices: Sequence[str]) -> tuple[str, ...]:
        """A non-empty list of distinct names from ``choices``."""
        value = self.get(key, default)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise self.error(key, f"expected a non-empty list of names, got {_show(value)}")
        unknown = [v for v in value if v not in choices]
        if unknown:
            raise self.error(key, f"unknown {_show(unknown[0])}; known: {', '.join(choices)}")
        if len(set(value)) != len(value):
            raise self.error(key, f"{_show(value)} names one twice")
        return tuple(value)

    def span(self, key: str, default: Any, lo: float, hi: float, *, lo_open: bool = False, unit: str = "",
             single: bool = True) -> tuple[float, float]:
        """[low, high] with low <= high, both in the bounds; a single number x (when ``single``) means [x, x]."""
        value = self.get(key, default)
        if single and _is_number(value):
            value = [value, value]
        what = "a number or [low, high]" if single else "[start, end]"
        if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) and math.isfinite(v) for v in value)):
            raise self.error(key, f"expected {what}{' in ' + unit if unit else ''}, got {_show(value)}")
        if value[0] > value[1] or (not single and value[0] == value[1]):
            raise self.error(key, f"{_show(value)} must be increasing")
        for v in value:
            self._check_bounds(key, v, lo, hi, lo_open, unit)
        return float(value[0]), float(value[1])

    def table_list(self, key: str) -> list:
        """An array of tables (``[[key]]``), empty when absent."""
        value = self.get(key, [])
        if not isinstance(value, list):
            raise self.error(key, f"expected an array of tables ([[{self.name(key)}]]), got {_show(value)}")
        return value


def _degrees(span: tuple[float, float]) -> tuple[float, float]:
    return math.radians(span[0]), math.radians(span[1])


# --- sections ---------------------------------------------------------------------------------------

SECTIONS = ("protocol", "placement", "timing", "world", "bystanders", "faults")
_DEFAULT_TRIAL = TrialConfig()


def _protocol(label: str, data: Any) -> dict[str, Any]:
    t = _Table(label, "protocol", data, PROTOCOL_KEYS)
    readers = {
        "participants": lambda: t.integer("participants", _REQUIRED, 1, 1000),
        "trials": lambda: t.integer("trials", _REQUIRED, 1, 1000),
        "gestures": lambda: t.names("gestures", _REQUIRED, ALL_CLASSES),
        "seed": lambda: t.integer("seed", _REQUIRED, 0, 2**63 - 1),
        "sensing": lambda: t.choice("sensing", _REQUIRED, ("rendered", "ground-truth")),
        "pool": lambda: t.choice("pool", _REQUIRED, ("live", "lab", "adapt")),
    }
    return {key: readers[key]() for key in PROTOCOL_KEYS if key in t.data}


def _bystanders(label: str, top: _Table) -> tuple[BystanderConfig, ...]:
    out: list[BystanderConfig] = []
    for k, entry in enumerate(top.table_list("bystanders")):
        t = _Table(label, f"bystanders[{k}]", entry, ("count", "distance_m", "bearing_deg", "facing_deg", "activity"))
        count = t.integer("count", 1, 1, MAX_BYSTANDERS)
        one = BystanderConfig(
            distance_range_m=t.span("distance_m", _REQUIRED, SOCIAL_DISTANCE_M, 30.0, lo_open=True, unit="m"),
            bearing_range_rad=_degrees(t.span("bearing_deg", 0.0, -180.0, 180.0, unit="deg")),
            facing_range_rad=_degrees(t.span("facing_deg", 0.0, -180.0, 180.0, unit="deg")),
            activity=t.choice("activity", "idle", ("idle", *ALL_CLASSES)))
        out += [one] * count
    if len(out) > MAX_BYSTANDERS:
        raise top.error("bystanders", f"{len(out)} people in all (counts added up); at most {MAX_BYSTANDERS}")
    return tuple(out)


def _trial(label: str, top: _Table, placement: Any, timing: Any) -> TrialConfig:
    p = _Table(label, "placement", placement, ("distance_m", "bearing_deg", "facing_deg", "walk_in"))
    t = _Table(label, "timing", timing, ("lead_in_s", "decision_timeout_s", "action_timeout_s", "settle_s",
                                         "max_duration_s"))
    d = _DEFAULT_TRIAL
    return TrialConfig(
        distance_range_m=p.span("distance_m", list(d.distance_range_m), SOCIAL_DISTANCE_M, 30.0, lo_open=True, unit="m"),
        bearing_range_rad=_degrees(p.span("bearing_deg", 0.0, -180.0, 180.0, unit="deg")),
        facing_range_rad=_degrees(p.span("facing_deg", 0.0, -180.0, 180.0, unit="deg")),
        walk_in=p.boolean("walk_in", d.walk_in),
        bystanders=_bystanders(label, top),
        lead_in_range_s=t.span("lead_in_s", list(d.lead_in_range_s), 0.0, 60.0, unit="s"),
        decision_timeout_s=t.number("decision_timeout_s", d.decision_timeout_s, 0.0, 60.0, lo_open=True, unit="s"),
        action_timeout_s=t.number("action_timeout_s", d.action_timeout_s, 0.0, 120.0, lo_open=True, unit="s"),
        settle_s=t.number("settle_s", d.settle_s, 0.0, 10.0, unit="s"),
        max_duration_s=t.number("max_duration_s", d.max_duration_s, 0.0, 600.0, lo_open=True, unit="s"),
    )


def _world(label: str, data: Any, people: int) -> WorldConfig:
    w = _Table(label, "world", data, ("variant", "light_scale", "light_jitter", "walk_speed_m_s", "avatar", "noise_model",
                                      "props"))
    d = WorldConfig()
    props = []
    for k, entry in enumerate(w.table_list("props")):
        t = _Table(label, f"world.props[{k}]", entry, ("kind", "x_m", "y_m", "yaw_deg"))
        props.append(PropSpec(kind=t.choice("kind", _REQUIRED, PROP_KINDS), x=t.number("x_m", _REQUIRED, -30.0, 30.0, unit="m"),
                              y=t.number("y_m", _REQUIRED, -30.0, 30.0, unit="m"),
                              yaw=math.radians(t.number("yaw_deg", 0.0, -180.0, 180.0, unit="deg"))))
    return WorldConfig(variant=w.choice("variant", d.variant, VARIANTS), props=tuple(props),
                       # Intensity is drawn in [1 - j, 1 + j]; above 0.9 a light could go dark or negative.
                       light_scale=w.number("light_scale", d.light_scale, 0.05, 3.0),
                       light_jitter=w.number("light_jitter", d.light_jitter, 0.0, 0.9),
                       walk_speed=w.number("walk_speed_m_s", d.walk_speed, 0.0, 3.0, lo_open=True, unit="m/s"),
                       avatar=w.choice("avatar", d.avatar, AVATAR_KINDS),
                       noise_model=w.choice("noise_model", d.noise_model, NOISE_MODELS),
                       max_people=max(d.max_people, people))   # avatar slots up front: no recompiling mid-run


# What each fault's injector reads (scenarios/faults/injectors.py): parameter -> (kind, low, high, unit).
# "span" is [start, end] seconds on the trial clock; "side" is -1 (right) or 1 (left).
_P = ("number", 0.0, 1.0, "")
_SPAN = ("span", 0.0, 600.0, "s")
FAULT_PARAMETERS: dict[str, dict[str, tuple]] = {
    "dropped_frames": {"p": _P},
    "late_frames": {"p": _P},
    "frozen_camera": {"span": _SPAN},
    "detector_misses": {"span": _SPAN, "p": _P},
    "ghost_detections": {"p": _P, "x": ("number", 0.0, 0.82, "of the image width")},
    "track_switch": {"at_s": ("number", 0.0, 600.0, "s")},
    "zero_confidence": {"span": _SPAN},
    "depth_dropout": {"span": _SPAN},
    "depth_spike": {"p": _P, "offset_m": ("number", -10.0, 10.0, "m")},
    "odometry_drift": {"xy_m_per_s": ("number", 0.0, 1.0, "m/s"), "yaw_rad_per_s": ("number", -1.0, 1.0, "rad/s")},
    "perception_stall": {"span": _SPAN},
    "person_leaves": {"speed_m_s": ("open", 0.0, 3.0, "m/s"), "side": ("side",)},
    "crossing_person": {"distance_m": ("number", 0.3, 30.0, "m"), "speed_m_s": ("open", 0.0, 3.0, "m/s"),
                        "start_s": ("number", 0.0, 600.0, "s")},
    "person_approaches": {"speed_m_s": ("open", 0.0, 3.0, "m/s"), "after_stroke_s": ("number", -30.0, 30.0, "s"),
                          "walk_s": ("open", 0.0, 60.0, "s")},
}
FULL_WORLD_FAULTS = tuple(name for name, modes in FAULTS.items() if "full" in modes)


def _faults(label: str, data: Any) -> dict[str, dict[str, Any]]:
    top = _Table(label, "faults", data, FULL_WORLD_FAULTS)
    out: dict[str, dict[str, Any]] = {}
    for name, entry in top.data.items():
        schema = FAULT_PARAMETERS[name]
        t = _Table(label, f"faults.{name}", entry, tuple(schema))
        params: dict[str, Any] = {}
        for key, (kind, *bounds) in schema.items():
            if kind == "span":
                params[key] = list(t.span(key, _REQUIRED, bounds[0], bounds[1], unit=bounds[2], single=False))
            elif kind == "side":
                side = t.get(key, _REQUIRED)
                if side not in (-1, 1) or isinstance(side, bool):
                    raise t.error(key, f"expected -1 (to the participant's right) or 1 (to their left), got {_show(side)}")
                params[key] = int(side)
            else:
                params[key] = t.number(key, _REQUIRED, bounds[0], bounds[1], lo_open=kind == "open", unit=bounds[2])
        out[name] = params
    return out


def parse_scenario(text: str, label: str = "<scenario>", name: str | None = None) -> Scenario:
    """The Scenario a TOML text describes; ``label`` names it in errors."""
    data = _parse_toml(label, text)
    top = _Table(label, "", data, SECTIONS)
    faults = _faults(label, data.get("faults", {}))
    try:
        trial = _trial(label, top, data.get("placement", {}), data.get("timing", {}))
        world = _world(label, data.get("world", {}), 1 + len(trial.bystanders) + ("crossing_person" in faults))
    except ValueError as e:   # a config's own check (they are meant to be caught by the reads above)
        if isinstance(e, ScenarioError):
            raise
        raise ScenarioError(f"{label}: {e}") from None
    stem = name if name is not None else Path(label).name.removesuffix(".toml")
    return Scenario(name=stem, source=label, description=_header(text), protocol=_protocol(label, data.get("protocol", {})),
                    trial=trial, world=world, faults=faults)


def load_scenario(name_or_path: str) -> Scenario:
    """The scenario of a shipped name (``crowd``) or a .toml file path."""
    label, text = _read(name_or_path)
    return parse_scenario(text, label, name_or_path if is_shipped_name(name_or_path) else None)


# --- the override rule ------------------------------------------------------------------------------

_UNSET = object()


def explicit_options(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> tuple[argparse.Namespace, frozenset[str]]:
    """(parsed arguments, destinations the command line gave): a flag given wins over a scenario's value."""
    dests = vars(parser.parse_args([]))
    # argparse fills in a default only for a destination the namespace lacks, so a sentinel left
    # in place marks a flag that was not given (also when it was given with its default value).
    args = parser.parse_args(argv, namespace=argparse.Namespace(**{d: _UNSET for d in dests}))
    given = frozenset(d for d, v in vars(args).items() if v is not _UNSET)
    for d in dests:
        if getattr(args, d) is _UNSET:
            setattr(args, d, dests[d])
    return args, given
