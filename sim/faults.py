"""Fault injection in the simulator node: what can go wrong on the bus, in the sensors, in the GNSS
receiver, in the actuators and in the car, scheduled by time or by distance and reproducible by seed.

A fault is written ``KIND[:key=value,...]@START[+DURATION]`` (``latctl sim --fault``, ``latctl demo
--fault``; ``--faults FILE`` reads a TOML or JSON list of the same). START is a time on the node's
clock (``12s`` or ``12``) or a distance along the trajectory (``350m``; on a closed circuit the
distance driven, laps included); DURATION likewise (``2s``, ``40m``); without it the fault lasts to
the end of the run. Examples::

    can_loss:msg=IMU,p=30@12s+2s     30 % of the IMU frames lost for 2 s from t = 12 s
    gnss_outage@350m+0.8s            no NMEA for 0.8 s from 350 m on
    rtk_degraded:quality=float@20s   GGA quality 5 (RTK float) from t = 20 s to the end
    gnss_jump:m=1.5,dir=left@4s      every fix 1.5 m left of the car's heading from t = 4 s

``FAULT_KINDS`` lists every kind with its parameters and defaults (``latctl sim --help`` prints it).
CAN faults act where the node meets the bus: frames the node sends (sensors, ECU status) and the
command frames it receives; ``msg=all`` (the default) means every frame in both directions. The
GNSS faults act on the NMEA writer, the actuator and vehicle faults on the ECUs and on the vehicle
model (its parameters and the ``variants`` arrays, replaced in place). The injector decides which
faults are active and what they do; each seam of the node (sim.node) applies its own: the CAN front
end and the GNSS output call the hooks below, the ECUs and the plant take ``ecu_faults`` and
``plant_faults``.

Randomness (which frames are lost or corrupted, delays, garbage) comes from one numpy Generator per
fault, seeded from the node's seed and the fault's index, so a run is reproducible and adding a
fault does not change the draws of the others. Every start and end is recorded by the injector as
a ``FaultEvent`` (node time, distance), so tests and the stack's log can be compared.

Choices where the issue is silent: a delayed frame is released on the node's 10 ms tick (delays are
quantised to it) and frames keep their relative order only without jitter (``can_batch`` keeps it);
a corrupted frame has one payload byte (0..6) XORed with a non-zero value, which the CRC-8 always detects (a burst of at
most 8 bits); counter skips apply to the node's own messages only (it numbers them); frozen
signals hold the value of the first frame sent after the start; while ``can_silence`` is active
nothing is sent or received (garbage included). ``steer_hijack`` is a second node sending STEER_CMD
(an attacker or a second stack): one frame per 10 ms tick, counter = the last STEER_CMD counter the
node has seen + 1, a valid CRC, ENABLE=1; with the stack's frames interleaved four of every five
frames continue the sequence, inside the receiver's 2-in-10 error window, so the unkeyed E2E check
alone lets it steer (the EPS's one-sender rule does not: sim.steering_ecu). It has no steering key:
FRESHNESS continues the last one seen (+1), MAC is a random guess, so an EPS with the key
(``--steer-key``) rejects its frames by MAC. Its frames go onto the bus and to the node's own EPS as
received frames. GNSS receiver faults: ``gnss_stuck`` re-sends the
last epoch written before it started, byte for byte (same UTC, position, RTK fixed; nothing if no
epoch was written yet), at the receiver's rate; ``gnss_jump`` shifts the reported position (a
step: wrong ambiguity, reference-station change) north by default, or east/south/west, or
left/right of the heading the receiver measures at each epoch; ``gnss_time_back`` writes every UTC
stamp s earlier while active (a receiver clock reset; the stamps jump forward again at its end).
"""

from __future__ import annotations

import heapq
import json
import math
import re
import threading
import tomllib
from collections import Counter, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from vehicle_io.nmea import FixQuality

ALL = "all"
UNKNOWN_ID = "<unknown>"
"""Message key of garbage frames whose id is not in the DBC (as vehicle_io.can_store counts them)."""
_FAULT_STREAM = 0xFA17
"""Spawn key of the fault RNGs (separate from the sensor noise stream of the same seed)."""
_TIME_EPS_S = 1e-9


# --- specification ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trigger:
    """A point or a length on the node's clock (``unit="s"``) or along the trajectory (``"m"``)."""

    value: float
    unit: str

    def __str__(self) -> str:
        return f"{self.value:g}{self.unit}"


@dataclass(frozen=True)
class Param:
    kind: str
    """percent, float, positive, nonneg, skip, msg, signal, quality, ecu, ids."""
    default: Any
    help: str
    high: float = math.inf
    """Largest value accepted (numeric kinds), for the reason ``why``."""
    why: str = ""


MAX_CAN_FRAMES_PER_S = 1e6 / 47
"""What a CAN bus can carry [frames/s], ~21277: the shortest classic frame (11-bit id, no data) is 44
bits plus 3 of intermission, 47 bit times, on a 1 Mbit/s bus (CAN's highest classic bit rate).
More garbage than that is no bus fault (rate=1e9 asked numpy for 1.9 GB per tick)."""
COUNTER_MODULUS = 16
"""The DBC's COUNTER signals are 4 bits: a skip of 16 (or any multiple) wraps to no skip at all."""
MAX_NMEA_GARBAGE_BYTES = 11520
"""One second of a 115200 baud 8N1 serial line (vehicle_io.gnss_serial's default rate): more bytes
than that per epoch cannot reach the receiver's port."""


@dataclass(frozen=True)
class KindSpec:
    help: str
    params: Mapping[str, Param] = field(default_factory=dict)


_MSG = Param("msg", ALL, "DBC message name or all")
FAULT_KINDS: dict[str, KindSpec] = {
    "can_loss": KindSpec("frames lost", {"p": Param("percent", 100.0, "% of the frames"), "msg": _MSG}),
    "can_delay": KindSpec("frames delayed (released on the 10 ms tick)", {
        "ms": Param("nonneg", 50.0, "delay [ms]"), "jitter": Param("nonneg", 0.0, "extra uniform 0..jitter [ms]"),
        "msg": _MSG}),
    "can_batch": KindSpec("frames held and released together every ms, in order (a gateway forwarding in "
                          "batches)", {"ms": Param("positive", 80.0, "batch period [ms]"), "msg": _MSG}),
    "can_corrupt": KindSpec("one payload byte flipped: bad checksum", {
        "p": Param("percent", 100.0, "% of the frames"), "msg": _MSG}),
    "can_counter_skip": KindSpec("COUNTER jumps (the node's own messages)", {
        "p": Param("percent", 100.0, "% of the frames"),
        "by": Param("skip", 1, f"counts skipped, 1..{COUNTER_MODULUS - 1} (4-bit counter; 15 repeats it)"),
        "msg": _MSG}),
    "can_silence": KindSpec("bus silent: nothing sent or received"),
    "can_garbage": KindSpec("random frames onto the bus", {
        "rate": Param("positive", 1000.0, "frames per second", MAX_CAN_FRAMES_PER_S,
                      "the most a 1 Mbit/s CAN bus carries: 47-bit shortest frames"),
        "ids": Param("ids", "any", "any (11-bit ids) or dbc (the DBC's ids)")}),
    "freeze": KindSpec("a signal held at its value", {"signal": Param("signal", None, "MESSAGE.SIGNAL")}),
    "imu_bias": KindSpec("IMU bias step", {
        "yaw": Param("float", 0.01, "yaw rate [rad/s]"), "ax": Param("float", 0.0, "long. accel [m/s^2]"),
        "ay": Param("float", 0.0, "lat. accel [m/s^2]")}),
    "gnss_outage": KindSpec("no NMEA output"),
    "gnss_stuck": KindSpec("the receiver repeats its last epoch's sentences verbatim (same UTC, position, "
                           "quality)"),
    "gnss_jump": KindSpec("position step of the reported fixes", {
        "m": Param("positive", None, "step [m], at most 10000"),
        "dir": Param("direction", "north", "north, east, south, west, or left/right of the heading")}),
    "gnss_time_back": KindSpec("UTC stamps s seconds early (receiver clock reset)", {
        "s": Param("positive", None, "step back [s], at most 86400")}),
    "rtk_degraded": KindSpec("RTK fix degraded (GGA quality)", {
        "quality": Param("quality", int(FixQuality.RTK_FLOAT), "float (5), single (1), dgps (2), none (0) or 0..8"),
        "sigma": Param("nonneg", 0.0, "extra white position noise [m]")}),
    "nmea_garbage": KindSpec("random bytes (ending in CR LF) before the epoch's sentences", {
        "bytes": Param("positive", 64.0, "bytes per epoch", MAX_NMEA_GARBAGE_BYTES,
                       "one second of a 115200 baud serial line"),
        "p": Param("percent", 100.0, "% of the epochs")}),
    "nmea_checksum": KindSpec("NMEA sentences with a wrong checksum", {
        "p": Param("percent", 100.0, "% of the sentences")}),
    "actuator_fault": KindSpec("ECU fault", {"ecu": Param("ecu", "steering", "steering, powertrain or both")}),
    "actuator_saturation": KindSpec("achievable steering angle or rate clipped", {
        "angle": Param("positive", math.inf, "max |steering-wheel angle| [rad]"),
        "rate": Param("positive", math.inf, "max steering-wheel rate [rad/s]")}),
    "override": KindSpec("driver override (the driver takes the wheel)"),
    "steer_hijack": KindSpec("a second sender of STEER_CMD: every 10 ms tick a frame with ENABLE=1 that continues "
                             "the last counter seen, valid CRC, steering from the wheel's angle to angle= at rate=", {
        "angle": Param("float", 3.0, "target steering-wheel angle [rad], within the DBC range"),
        "rate": Param("positive", 2.0, "steering-wheel rate towards it [rad/s]")}),
    "friction": KindSpec("friction coefficient", {"mu": Param("positive", 0.5, "mu")}),
    "mass": KindSpec("sudden mass change", {
        "kg": Param("positive", math.nan, "new mass [kg]"), "add_kg": Param("float", 0.0, "added mass [kg]")}),
}
"""Every fault kind: what it does and its parameters (name -> Param with its default)."""

_QUALITIES = {"float": FixQuality.RTK_FLOAT, "single": FixQuality.GPS, "gps": FixQuality.GPS,
              "dgps": FixQuality.DGPS, "none": FixQuality.INVALID, "invalid": FixQuality.INVALID,
              "fixed": FixQuality.RTK_FIXED}
_ECUS = ("steering", "powertrain", "both")
ECU_FAULTS = frozenset({"override", "actuator_fault"})
"""Kinds the ECUs apply (sim.node.ecus)."""
PLANT_FAULTS = frozenset({"actuator_saturation", "friction", "mass"})
"""Kinds the vehicle applies (sim.node.plant)."""
_CAN_TX = frozenset({"can_loss", "can_delay", "can_batch", "can_corrupt", "can_counter_skip", "can_silence"})
_CAN_RX = frozenset({"can_loss", "can_delay", "can_batch", "can_corrupt", "can_silence"})
_SIGNAL = frozenset({"freeze", "imu_bias", "can_counter_skip"})
_GNSS = frozenset({"gnss_outage", "rtk_degraded", "nmea_garbage", "nmea_checksum", "gnss_stuck", "gnss_jump",
                   "gnss_time_back"})
_DIRECTIONS = ("north", "east", "south", "west", "left", "right")
_MAX_PARAM = {("gnss_jump", "m"): 10_000.0, ("gnss_time_back", "s"): 86_400.0}
"""Upper bounds of parameters (a 1e9 m jump leaves the globe: lat/lon no receiver writes)."""
HIJACK = "steer_hijack"


def fault_help() -> str:
    """The syntax and every kind with its parameters (for ``--help`` epilogs)."""
    lines = ["faults: --fault KIND[:key=value,...]@START[+DURATION] (repeatable), START/DURATION as a time",
             "(12s) or a distance along the trajectory (350m); no DURATION: to the end. --faults FILE: a TOML",
             "([[fault]] kind=, start=, duration=, params) or JSON list of the same (strings or objects). Kinds:"]
    for name, k in FAULT_KINDS.items():
        lines.append(f"  {name}: {k.help}")
        if k.params:
            lines.append("      " + "; ".join(f"{p}={_default_text(v)} ({v.help})" for p, v in k.params.items()))
    lines.append("  e.g. --fault can_loss:msg=IMU,p=30@12s+2s --fault gnss_outage@350m+0.8s "
                 "--fault rtk_degraded:quality=float@20s")
    return "\n".join(lines)


def _default_text(p: Param) -> str:
    v = p.default
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "..."
    return _fmt(v)


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


@dataclass(frozen=True)
class FaultSpec:
    """One scheduled fault (see the module docstring); ``params`` has every parameter of its kind."""

    kind: str
    params: Mapping[str, Any]
    start: Trigger
    duration: Trigger | None = None

    @property
    def text(self) -> str:
        """The canonical ``KIND[:k=v,...]@START[+DURATION]`` form (parses back to an equal spec)."""
        defaults = FAULT_KINDS[self.kind].params
        given = [f"{k}={_fmt(v)}" for k, v in self.params.items()
                 if not (isinstance(v, float) and math.isnan(v)) and v != defaults[k].default]
        dur = f"+{self.duration}" if self.duration is not None else ""
        return f"{self.kind}{':' + ','.join(given) if given else ''}@{self.start}{dur}"

    def __str__(self) -> str:
        return self.text


_TRIGGER_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|m)?\s*$")


def _trigger(text: str, what: str, where: str) -> Trigger:
    m = _TRIGGER_RE.match(text)
    if not m:
        raise ValueError(f"{where}: {what} {text!r} is not a time (12s) or a distance (350m)")
    value = float(m.group(1))
    if not math.isfinite(value):
        raise ValueError(f"{where}: {what} must be finite")
    return Trigger(value, m.group(2) or "s")


def _param_value(p: Param, key: str, raw: str, where: str, messages: Iterable[str] | None) -> Any:
    raw = raw.strip()
    if p.kind in ("percent", "float", "positive", "nonneg"):
        text = raw[:-1] if p.kind == "percent" and raw.endswith("%") else raw
        text = text[:-2] if key in ("ms", "jitter") and text.endswith("ms") else text
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"{where}: {key}={raw!r} is not a number") from None
        ok = {"percent": 0.0 <= v <= 100.0, "float": math.isfinite(v), "positive": v > 0 and math.isfinite(v),
              "nonneg": v >= 0 and math.isfinite(v)}[p.kind]
        if not ok:
            rule = {"percent": "in 0..100", "float": "finite", "positive": "> 0", "nonneg": ">= 0"}[p.kind]
            raise ValueError(f"{where}: {key} must be {rule}, not {raw}")
        if v > p.high:
            raise ValueError(f"{where}: {key} must be <= {p.high:.6g} ({p.why}), not {raw}")
        return v
    if p.kind == "skip":
        try:
            v = float(raw)  # 2.0 from a TOML file is a whole number too
        except ValueError:
            v = math.nan
        n = int(v) if v.is_integer() else None
        if n is None or not 1 <= n < COUNTER_MODULUS:
            why = (f"a skip of {n} wraps the 4-bit counter to no skip" if n is not None and n > 0
                   and n % COUNTER_MODULUS == 0 else "the counter has 4 bits")
            raise ValueError(f"{where}: {key} must be a whole number in 1..{COUNTER_MODULUS - 1} ({why}), not {raw}")
        return n
    if p.kind == "msg":
        if raw.lower() == ALL:
            return ALL
        known = tuple(messages) if messages is not None else None
        if known is not None and raw not in known:
            raise ValueError(f"{where}: unknown CAN message {raw!r} (DBC has {', '.join(known)} or all)")
        return raw
    if p.kind == "signal":
        if raw.count(".") != 1 or not all(raw.split(".")):
            raise ValueError(f"{where}: signal must be MESSAGE.SIGNAL, e.g. IMU.YAW_RATE_RADPS, not {raw!r}")
        return raw
    if p.kind == "quality":
        if raw.lower() in _QUALITIES:
            return int(_QUALITIES[raw.lower()])
        try:
            q = int(raw)
        except ValueError:
            raise ValueError(f"{where}: quality {raw!r}: use float, single, dgps, none or 0..8") from None
        if not 0 <= q <= 8:
            raise ValueError(f"{where}: quality must be in 0..8, not {q}")
        return q
    if p.kind == "direction":
        if raw.lower() not in _DIRECTIONS:
            raise ValueError(f"{where}: dir must be {', '.join(_DIRECTIONS)}, not {raw!r}")
        return raw.lower()
    if p.kind == "ecu":
        if raw not in _ECUS:
            raise ValueError(f"{where}: ecu must be steering, powertrain or both, not {raw!r}")
        return raw
    if raw not in ("any", "dbc"):  # ids
        raise ValueError(f"{where}: ids must be any or dbc, not {raw!r}")
    return raw


def parse_fault(text: str, messages: Iterable[str] | None = None) -> FaultSpec:
    """A FaultSpec from ``KIND[:key=value,...]@START[+DURATION]``; ValueError (one line) if malformed.

    ``messages``: the DBC's message names, to check ``msg=`` (unchecked when None).
    """
    where = f"fault {text!r}"
    if not isinstance(text, str) or "@" not in text:
        raise ValueError(f"{where}: expected KIND[:key=value,...]@START[+DURATION], e.g. can_loss:msg=IMU@12s+2s")
    head, _, when = text.rpartition("@")
    kind, _, plist = head.partition(":")
    kind = kind.strip()
    if kind not in FAULT_KINDS:
        raise ValueError(f"{where}: unknown kind {kind!r} (kinds: {', '.join(FAULT_KINDS)})")
    spec = FAULT_KINDS[kind]
    msgs = tuple(messages) if messages is not None else None
    params: dict[str, Any] = {k: p.default for k, p in spec.params.items()}
    seen = set()
    for item in (plist.split(",") if plist.strip() else ()):
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or key not in spec.params:
            allowed = ", ".join(spec.params) or "none"
            raise ValueError(f"{where}: bad parameter {item.strip()!r} for {kind} (parameters: {allowed})")
        if key in seen:
            raise ValueError(f"{where}: parameter {key} given twice")
        seen.add(key)
        params[key] = _param_value(spec.params[key], key, raw, where, msgs)
    missing = [k for k, v in params.items() if v is None]
    if missing:
        raise ValueError(f"{where}: {kind} needs {', '.join(f'{k}=' for k in missing)}")
    for key, v in params.items():
        top = _MAX_PARAM.get((kind, key))
        if top is not None and v > top:
            raise ValueError(f"{where}: {key} must be at most {top:g}, not {_fmt(v)}")
    if kind == "actuator_saturation" and math.isinf(params["angle"]) and math.isinf(params["rate"]):
        raise ValueError(f"{where}: actuator_saturation needs angle= and/or rate=")
    if kind == "mass" and math.isnan(params["kg"]) and params["add_kg"] == 0.0:
        raise ValueError(f"{where}: mass needs kg= (new mass) or add_kg= (change)")
    start_text, plus, dur_text = when.partition("+")
    start = _trigger(start_text, "START", where)
    duration = _trigger(dur_text, "DURATION", where) if plus else None
    return FaultSpec(kind, params, start, duration)


def fault_from_mapping(entry: Mapping[str, Any], messages: Iterable[str] | None = None) -> FaultSpec:
    """A FaultSpec from a table ``{kind, start, duration?, <params>}`` (TOML/JSON files)."""
    if not isinstance(entry, Mapping) or "kind" not in entry or "start" not in entry:
        raise ValueError(f"fault entry {dict(entry) if isinstance(entry, Mapping) else entry!r}: "
                         "needs kind and start")
    params = {k: v for k, v in entry.items() if k not in ("kind", "start", "duration")}
    for k, v in params.items():
        if isinstance(v, dict | list) or any(c in str(v) for c in ",@="):
            raise ValueError(f"fault entry {entry['kind']!r}: parameter {k} has a bad value {v!r}")
    text = str(entry["kind"])
    if params:
        text += ":" + ",".join(f"{k}={v}" for k, v in params.items())
    text += f"@{entry['start']}"
    if entry.get("duration") is not None:
        text += f"+{entry['duration']}"
    return parse_fault(text, messages)


def load_faults(path: str | Path, messages: Iterable[str] | None = None) -> list[FaultSpec]:
    """Faults from a TOML file (``[[fault]]`` tables) or a JSON file (a list of strings or tables)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"--faults {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ValueError(f"--faults {path}: not a text file") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--faults {path}: bad JSON ({exc.msg} at line {exc.lineno})") from None
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"--faults {path}: bad TOML ({str(exc).splitlines()[0]})") from None
    if isinstance(data, dict):
        data = data.get("fault", data.get("faults"))
    if not isinstance(data, list):
        raise ValueError(f"--faults {path}: expected a list of faults ([[fault]] tables or a JSON list)")
    out = []
    for entry in data:
        out.append(parse_fault(entry, messages) if isinstance(entry, str) else fault_from_mapping(entry, messages))
    return out


# --- run time ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultEvent:
    """A fault starting or ending in the node."""

    t_s: float
    """Node clock [s]."""
    dist_m: float
    """Distance along the trajectory at that time (laps included) [m]."""
    index: int
    kind: str
    phase: str
    """``start`` or ``end``."""
    text: str


@dataclass(frozen=True)
class OverrideEdge:
    """A driver override starting (for ``duration_s``; inf: until its end edge) or ending."""

    start: bool
    duration_s: float = math.inf


@dataclass(frozen=True)
class EcuFaults:
    """What the active faults make the ECUs do (``FaultInjector.ecu_faults``)."""

    overrides: tuple[OverrideEdge, ...]
    """Override edges of this step, in order; an end only when no override stays active."""
    steering: bool
    """The EPS is faulty (``actuator_fault`` with ecu steering or both)."""
    powertrain: bool


@dataclass(frozen=True)
class PlantFaults:
    """What the active faults make of the vehicle (``FaultInjector.plant_faults``); None: nominal."""

    friction: float | None = None
    """Friction coefficient mu."""
    mass_kg: float | None = None
    """The new mass [kg] (NaN: the nominal one, changed by ``add_mass_kg``)."""
    add_mass_kg: float = 0.0
    max_sw_angle_rad: float | None = None
    """Achievable |steering-wheel angle| (the tighter of this and the vehicle's) [rad]."""
    max_sw_rate_radps: float | None = None


@dataclass
class _Fault:
    index: int
    spec: FaultSpec
    rng: np.random.Generator
    state: str = "pending"
    t_start: float = math.nan
    d_start: float = math.nan
    frozen: dict[str, float] = field(default_factory=dict)
    garbage_debt: float = 0.0
    hijack_rad: float = math.nan
    """steer_hijack: the angle of its latest frame (NaN before the first)."""

    def applies(self, name: str | None) -> bool:
        msg = self.spec.params.get("msg", ALL)
        return msg == ALL or msg == name

    def hit(self) -> bool:
        p = self.spec.params.get("p", 100.0)
        return p >= 100.0 or (p > 0.0 and self.rng.random() * 100.0 < p)


class FaultInjector:
    """The node's active faults and their effects (see the module docstring).

    ``codec`` names the messages; ``tx_messages`` are those the node sends (sensors, ECU status),
    ``rx_messages`` those it receives (the stack's commands). All hooks are called from the node's
    thread; ``add`` may be called from any thread.
    """

    def __init__(self, codec, seed: int | None, tx_messages: Iterable[str], rx_messages: Iterable[str],
                 tick_s: float) -> None:
        self.codec = codec
        self.tick_s = float(tick_s)
        self.tx_messages = tuple(tx_messages)
        self.rx_messages = tuple(rx_messages)
        self._base = np.random.SeedSequence(seed)
        self._lock = threading.Lock()
        self._faults: list[_Fault] = []
        self._pending: list[_Fault] = []
        self._active: list[_Fault] = []
        self.events: list[FaultEvent] = []
        self.frames: Counter[tuple[str, str]] = Counter()
        """(kind, message) -> frames affected: lost, delayed, corrupted, skipped, frozen, biased."""
        self.nmea_counts: Counter[str] = Counter()
        """kind -> epochs or sentences affected."""
        self.garbage_sent = 0
        self.hijack_sent = 0
        """steer_hijack frames made (each onto the bus, when published, and to the node's EPS)."""
        self.corrupted: deque[tuple[float, str, bytes, bytes]] = deque(maxlen=10_000)
        """The latest corrupted frames: (node time, message, original payload, sent payload)."""
        self._tx_delay: list[tuple[float, int, can.Message]] = []
        self._rx_delay: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self._ids = np.array([codec.spec(n).frame_id for n in codec.message_names])
        self._names = {codec.spec(n).frame_id: n for n in codec.message_names}
        self._refresh()

    # --- schedule ---------------------------------------------------------------------------------

    def add(self, spec: FaultSpec) -> None:
        """Schedule ``spec`` (checked against the DBC; ValueError with one line if it cannot apply)."""
        self._validate(spec)
        with self._lock:
            i = len(self._faults)
            ss = np.random.SeedSequence(self._base.entropy, spawn_key=(_FAULT_STREAM, i))
            f = _Fault(i, spec, np.random.default_rng(ss))
            self._faults.append(f)
            self._pending.append(f)

    def _validate(self, spec: FaultSpec) -> None:
        where = f"fault {spec.text!r}"
        msg = spec.params.get("msg", ALL)
        names = self.codec.message_names
        if msg != ALL and msg not in names:
            raise ValueError(f"{where}: unknown CAN message {msg!r} (DBC has {', '.join(names)} or all)")
        if spec.kind == "can_counter_skip" and msg != ALL and msg not in self.tx_messages:
            raise ValueError(f"{where}: counter skips apply to the node's messages ({', '.join(self.tx_messages)})")
        if spec.kind == HIJACK:
            sig = self.codec.db.get_message_by_name("STEER_CMD").get_signal_by_name("ANGLE_REQ_RAD")
            if not sig.minimum <= spec.params["angle"] <= sig.maximum:
                raise ValueError(f"{where}: angle must be within the DBC range [{sig.minimum:g}, {sig.maximum:g}] rad")
        if spec.kind == "freeze":
            m, _, s = spec.params["signal"].partition(".")
            if m not in self.tx_messages:
                raise ValueError(f"{where}: frozen signals belong to the node's messages "
                                 f"({', '.join(self.tx_messages)})")
            if s not in self.codec.signal_names(m):
                raise ValueError(f"{where}: {m} has no signal {s!r} ({', '.join(self.codec.signal_names(m))})")

    @property
    def faults(self) -> list[FaultSpec]:
        return [f.spec for f in self._faults]

    @property
    def idle(self) -> bool:
        """Nothing pending or active and no frame in flight: the node's hooks can be skipped."""
        return not (self._pending or self._active or self._tx_delay or self._rx_delay)

    def step(self, t_s: float, dist_m: float) -> list[FaultEvent]:
        """Start and end the faults due at node time ``t_s`` and distance ``dist_m``; the events.
        Each seam of the node applies its own: the CAN and GNSS hooks below read the active faults,
        ``ecu_faults`` and ``plant_faults`` say what the ECUs and the vehicle are to do."""
        if not self._pending and not self._active:
            return []
        out: list[FaultEvent] = []
        with self._lock:
            pending = list(self._pending)
        for f in pending:
            trig = f.spec.start
            if (t_s if trig.unit == "s" else dist_m) + _TIME_EPS_S >= trig.value:
                with self._lock:
                    self._pending.remove(f)
                f.state, f.t_start, f.d_start = "active", t_s, dist_m
                self._active.append(f)
                out.append(self._event(f, "start", t_s, dist_m))
        for f in list(self._active):
            dur = f.spec.duration
            if dur is None:
                continue
            elapsed = t_s - f.t_start if dur.unit == "s" else dist_m - f.d_start
            if elapsed + _TIME_EPS_S >= dur.value:
                f.state = "done"
                self._active.remove(f)
                out.append(self._event(f, "end", t_s, dist_m))
        if out:
            self._refresh()
        return out

    def _event(self, f: _Fault, phase: str, t_s: float, dist_m: float) -> FaultEvent:
        ev = FaultEvent(float(t_s), float(dist_m), f.index, f.spec.kind, phase, f.spec.text)
        self.events.append(ev)
        return ev

    def _refresh(self) -> None:
        act = self._active
        self.silent = any(f.spec.kind == "can_silence" for f in act)
        self.tx_faults = [f for f in act if f.spec.kind in _CAN_TX]
        self.rx_faults = [f for f in act if f.spec.kind in _CAN_RX]
        self.signal_faults = [f for f in act if f.spec.kind in _SIGNAL]
        self.gnss_faults = [f for f in act if f.spec.kind in _GNSS]
        self.garbage_faults = [f for f in act if f.spec.kind == "can_garbage"]
        self.hijack_faults = [f for f in act if f.spec.kind == HIJACK]
        self.tx_active = bool(self.tx_faults or self.signal_faults or self._tx_delay)
        self.rx_active = bool(self.rx_faults or self._rx_delay)

    # --- ECUs and vehicle -----------------------------------------------------------------------

    def ecu_faults(self, events: Iterable[FaultEvent]) -> EcuFaults:
        """What the ECUs are to do after ``events`` (of one ``step``): the driver-override edges
        among them, in order, and which ECUs are faulty now."""
        act = [f for f in self._active if f.spec.kind == "actuator_fault"]
        overriding = any(f.spec.kind == "override" for f in self._active)
        edges = []
        for ev in events:  # override: edges (the ECU keeps its own timer)
            if ev.kind != "override":
                continue
            if ev.phase == "start":
                d = self._faults[ev.index].spec.duration
                edges.append(OverrideEdge(True, d.value if d is not None and d.unit == "s" else math.inf))
            elif not overriding:
                edges.append(OverrideEdge(False))
        return EcuFaults(tuple(edges), any(f.spec.params["ecu"] in ("steering", "both") for f in act),
                         any(f.spec.params["ecu"] in ("powertrain", "both") for f in act))

    def plant_faults(self) -> PlantFaults:
        """The vehicle's friction, mass and achievable steering under the active faults (the latest
        friction and mass fault win; saturation: the tightest of the active ones)."""
        by_kind = {k: [f for f in self._active if f.spec.kind == k] for k in PLANT_FAULTS}
        fr, ms, sat = by_kind["friction"], by_kind["mass"], by_kind["actuator_saturation"]
        q = ms[-1].spec.params if ms else None
        return PlantFaults(
            friction=fr[-1].spec.params["mu"] if fr else None,
            mass_kg=None if q is None else q["kg"], add_mass_kg=0.0 if q is None else q["add_kg"],
            max_sw_angle_rad=min(f.spec.params["angle"] for f in sat) if sat else None,
            max_sw_rate_radps=min(f.spec.params["rate"] for f in sat) if sat else None)

    # --- CAN: the node's frames -------------------------------------------------------------------

    def sensor_signals(self, name: str, signals: dict[str, float]) -> tuple[dict[str, float], int]:
        """Signals of a frame the node is about to send, with frozen values and biases; and the
        number of counts its COUNTER skips."""
        skip = 0
        for f in self.signal_faults:
            k = f.spec.kind
            if k == "freeze":
                m, _, s = f.spec.params["signal"].partition(".")
                if m == name:
                    signals = dict(signals)
                    signals[s] = f.frozen.setdefault(s, signals[s])
                    self.frames[(k, name)] += 1
            elif k == "imu_bias" and name == "IMU":
                q = f.spec.params
                signals = dict(signals)
                signals["YAW_RATE_RADPS"] += q["yaw"]
                signals["ACCEL_LONG_MPS2"] += q["ax"]
                signals["ACCEL_LAT_MPS2"] += q["ay"]
                self.frames[(k, name)] += 1
            elif k == "can_counter_skip" and f.applies(name) and f.hit():
                skip += int(f.spec.params["by"])
                self.frames[(k, name)] += 1
        return signals, skip

    def transmit(self, t_s: float, name: str, msg: can.Message) -> can.Message | None:
        """A frame the node sends now: the frame to put on the bus (maybe corrupted), or None (lost,
        or held back: ``due_tx`` releases it)."""
        return self._filter(t_s, name, msg, self.tx_faults, self._tx_delay)

    def receive(self, t_s: float, name: str | None, msg: can.Message) -> can.Message | None:
        """A frame the node received now: the frame to use, or None (lost, or held: ``due_rx``)."""
        return self._filter(t_s, name, msg, self.rx_faults, self._rx_delay)

    def _filter(self, t_s, name, msg, faults, queue) -> can.Message | None:
        delay = batch = 0.0
        for f in faults:
            k = f.spec.kind
            if k == "can_silence":
                self.frames[(k, name)] += 1
                return None
            if not f.applies(name):
                continue
            if k == "can_loss" and f.hit():
                self.frames[(k, name)] += 1
                return None
            if k == "can_corrupt" and f.hit():
                msg = self._corrupt(t_s, name, msg, f.rng)
                self.frames[(k, name)] += 1
            elif k == "can_delay":
                q = f.spec.params
                delay += 1e-3 * (q["ms"] + (f.rng.uniform(0.0, q["jitter"]) if q["jitter"] > 0 else 0.0))
                self.frames[(k, name)] += 1
            elif k == "can_batch":
                batch = max(batch, 1e-3 * f.spec.params["ms"])
                self.frames[(k, name)] += 1
        if batch > 0.0:  # queued even when due now: released after the frames held before it, in order
            delay = math.ceil((t_s + delay) / batch - 1e-6) * batch - t_s
        if delay > 0.0 or batch > 0.0:
            self._seq += 1
            heapq.heappush(queue, (t_s + delay, self._seq, msg))
            self._refresh_flags()
            return None
        return msg

    def _refresh_flags(self) -> None:
        self.tx_active = bool(self.tx_faults or self.signal_faults or self._tx_delay)
        self.rx_active = bool(self.rx_faults or self._rx_delay)

    def _corrupt(self, t_s: float, name: str | None, msg: can.Message, rng: np.random.Generator) -> can.Message:
        data = bytearray(msg.data)
        if not data:
            return msg
        spec = self.codec.spec(name) if name is not None else None
        last = spec.checksum_byte if spec is not None and spec.checksum_byte > 0 else len(data)
        i = int(rng.integers(0, last))
        data[i] ^= int(rng.integers(1, 256))
        out = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id, data=bytes(data),
                          timestamp=msg.timestamp)
        self.corrupted.append((float(t_s), name or "", bytes(msg.data), bytes(data)))
        return out

    def due_tx(self, t_s: float) -> list[can.Message]:
        return self._due(self._tx_delay, t_s)

    def due_rx(self, t_s: float) -> list[can.Message]:
        return self._due(self._rx_delay, t_s)

    def _due(self, queue, t_s: float) -> list[can.Message]:
        out = []
        while queue and queue[0][0] <= t_s + _TIME_EPS_S:
            out.append(heapq.heappop(queue)[2])
        if out:
            self._refresh_flags()
        return out

    def garbage(self, t_s: float) -> list[can.Message]:
        """Random frames to put on the bus this tick (``can_garbage``), none while the bus is silent."""
        out: list[can.Message] = []
        for f in self.garbage_faults:
            q = f.spec.params
            f.garbage_debt += q["rate"] * self.tick_s
            n = int(f.garbage_debt)
            f.garbage_debt -= n
            if self.silent or n == 0:
                continue
            rng = f.rng
            ids = (self._ids[rng.integers(0, len(self._ids), n)] if q["ids"] == "dbc"
                   else rng.integers(0, 0x800, n))
            lengths = rng.integers(0, 9, n)
            payload = rng.integers(0, 256, (n, 8), dtype=np.uint8)
            for fid, ln, data in zip(ids.tolist(), lengths.tolist(), payload, strict=True):
                out.append(can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(data[:ln])))
                self.frames[("can_garbage", self._names.get(fid, UNKNOWN_ID))] += 1
        self.garbage_sent += len(out)
        return out

    def hijack(self, sw_angle_rad: float, last_counter: int | None,
               last_freshness: int | None = None) -> list[can.Message]:
        """This tick's frames of the second STEER_CMD sender (``steer_hijack``), none while the bus is
        silent: ENABLE=1, COUNTER = ``last_counter`` (the last one seen on the bus) + 1, a valid
        checksum, the angle moving from the wheel's (``sw_angle_rad`` at its first frame) towards
        ``angle`` at ``rate``. Without the key it cannot make the MAC: FRESHNESS continues
        ``last_freshness`` (+1 mod 256), MAC is a random guess (right with probability 2^-24)."""
        out: list[can.Message] = []
        if self.silent:
            return out
        counter = 0 if last_counter is None else last_counter + 1
        fresh = 0 if last_freshness is None else last_freshness + 1
        for f in self.hijack_faults:
            q = f.spec.params
            a = sw_angle_rad if math.isnan(f.hijack_rad) else f.hijack_rad
            step = q["rate"] * self.tick_s
            f.hijack_rad = a + min(max(q["angle"] - a, -step), step)
            guess = int(f.rng.integers(0, 1 << 24))
            out.append(self.codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": f.hijack_rad, "ENABLE": 1, "FRESHNESS":
                                                       fresh % 256, "MAC": guess}, counter, clip=True))
            self.frames[(HIJACK, "STEER_CMD")] += 1
            counter += 1
            fresh += 1
        self.hijack_sent += len(out)
        return out

    # --- GNSS ---------------------------------------------------------------------------------------

    def gnss_quality(self, default: int) -> tuple[int, float]:
        """(GGA fix quality, extra position noise sigma [m]) of this epoch."""
        q, sigma = default, 0.0
        for f in self.gnss_faults:
            if f.spec.kind == "rtk_degraded":
                q, sigma = int(f.spec.params["quality"]), max(sigma, f.spec.params["sigma"])
        return q, sigma

    def gnss_noise(self, sigma_m: float) -> tuple[float, float]:
        rng = next(f.rng for f in self.gnss_faults if f.spec.kind == "rtk_degraded")
        e, n = rng.normal(0.0, sigma_m, 2)
        return float(e), float(n)

    @property
    def gnss_stuck(self) -> bool:
        """The receiver repeats its last epoch (``gnss_stuck`` active)."""
        return any(f.spec.kind == "gnss_stuck" for f in self.gnss_faults)

    def gnss_shift(self, psi_rad: float) -> tuple[float, float, float]:
        """(East, North offset of the reported position [m], seconds the UTC stamp is early) of
        this epoch; ``psi_rad`` is the ENU heading the receiver measures (for dir=left/right)."""
        de = dn = back = 0.0
        for f in self.gnss_faults:
            q = f.spec.params
            if f.spec.kind == "gnss_jump":
                ang = {"east": 0.0, "north": 0.5 * math.pi, "west": math.pi, "south": -0.5 * math.pi,
                       "left": psi_rad + 0.5 * math.pi, "right": psi_rad - 0.5 * math.pi}[q["dir"]]
                de += q["m"] * math.cos(ang)
                dn += q["m"] * math.sin(ang)
            elif f.spec.kind == "gnss_time_back":
                back += q["s"]
        return de, dn, back

    def nmea(self, data: bytes) -> bytes | None:
        """The epoch's NMEA bytes as written (None: nothing, during an outage)."""
        for f in self.gnss_faults:
            k = f.spec.kind
            if k == "gnss_outage":
                self.nmea_counts[k] += 1
                return None
            if k == "nmea_checksum":
                lines = data.split(b"\r\n")
                for i, ln in enumerate(lines):
                    star = ln.rfind(b"*")
                    if ln.startswith(b"$") and star > 0 and len(ln) >= star + 3 and f.hit():
                        good = int(ln[star + 1:star + 3], 16)
                        bad = (good + int(f.rng.integers(1, 256))) % 256
                        lines[i] = ln[:star + 1] + f"{bad:02X}".encode()
                        self.nmea_counts[k] += 1
                data = b"\r\n".join(lines)
            elif k == "nmea_garbage" and f.hit():
                # Line noise between sentences: its own line(s), so the epoch's sentences survive.
                junk = f.rng.integers(0, 256, int(f.spec.params["bytes"]), dtype=np.uint8).tobytes()
                data = junk + b"\r\n" + data
                self.nmea_counts[k] += 1
        return data


# --- command line ------------------------------------------------------------------------------------


def add_fault_args(parser) -> None:
    """``--fault SPEC`` (repeatable) and ``--faults FILE`` on an argparse parser (its epilog: ``fault_help``)."""
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault: KIND[:key=value,...]@START[+DURATION], repeatable (kinds below)")
    parser.add_argument("--faults", type=Path, metavar="FILE", help="faults from a TOML or JSON file")


def faults_from_args(args, messages: Iterable[str] | None = None) -> list[FaultSpec]:
    """The faults of ``--faults FILE`` then ``--fault SPEC...`` (ValueError with one line if malformed)."""
    out = load_faults(args.faults, messages) if getattr(args, "faults", None) is not None else []
    out += [parse_fault(text, messages) for text in getattr(args, "fault", None) or ()]
    return out
