"""Port files: how the stack's CAN inputs map onto a car's own bus (docs/ports.md).

The stack reads the messages of dbc/latctl.dbc (the *canonical* messages: STEER_STATUS, IMU,
WHEEL_SPEEDS, POWERTRAIN_STATUS, DRIVER_INPUT) and sends STEER_CMD and ACCEL_CMD. A port file (TOML)
says, per canonical input message, either ``"latctl"`` (an ECU on our contract sends it, unchanged)
or, per signal, the car DBC's message and signal it comes from, with the unit (checked against the
DBC's, the factor from vehicle_io.units), a sign, an optional sign bit, a value table for states; and
per car message its period, timeout and integrity scheme (vehicle_io.integrity). STEER_CMD goes to
our steering ECU (the paper's setup) or, after the safety gate, as the car's own steering message
(``[outputs.steering]``); ACCEL_CMD stays ours. The safety gate, its hard bounds (which a car
output's DBC range can only narrow), the monitors and the engage machine work unchanged on the
mapped signals.

``load_port`` checks the file against its DBCs and raises ``PortError`` with one line per problem.
vehicle_io.port_bus translates frames between the car's bus and the canonical messages.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cantools
from cantools.database.can import Database, Message, Signal

from dbc import contract_path, port_path
from vehicle_io.integrity import COUNTER_SCHEMES, Integrity
from vehicle_io.monitors import FrozenSignal
from vehicle_io.units import UNITS

LATCTL = "latctl"
"""An input message (or the outputs) left on our own contract, dbc/latctl.dbc."""
STATE_LABEL_SIGNALS = {("STEER_STATUS", "MODE"), ("POWERTRAIN_STATUS", "MODE")}
"""Canonical state signals: bound with a ``values`` table (car value -> our VAL_ label)."""
READ_SIGNALS = {
    "STEER_STATUS": ("ANGLE_RAD", "MODE"),
    "IMU": ("YAW_RATE_RADPS", "ACCEL_LONG_MPS2", "ACCEL_LAT_MPS2"),
    "WHEEL_SPEEDS": ("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS"),
    "POWERTRAIN_STATUS": ("SPEED_MPS", "MODE"),
    "DRIVER_INPUT": ("ENGAGE_BTN", "CANCEL_BTN"),
}
"""The signals the stack reads (vehicle_io.loop, .monitors, .engage): a bound message binds all of
these; its others (steering rate and torque, the powertrain's actual acceleration) are optional and
read 0 when unbound (the stack only logs them)."""
_NO_SENDER = ("XXX", "Vector__XXX")


class PortError(ValueError):
    """A port file that cannot be used; ``problems`` holds one line each."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("\n".join(problems))


@dataclass(frozen=True)
class CarMessage:
    """One car message the port reads."""

    name: str
    frame_id: int
    length_bytes: int
    period_s: float
    timeout_s: float
    """A source not heard from for this long makes its canonical message stop (vehicle_io.port_bus)."""
    integrity: Integrity
    checksum_signal: str | None
    checksum_byte: int
    counter_signal: str | None
    counter_modulus: int


@dataclass(frozen=True)
class SignalBinding:
    """One canonical signal from one car signal: value = sign * factor * raw physical value."""

    target: str
    message: str
    signal: str
    unit: str
    factor: float
    """From the car signal's unit to the stack's, sign included."""
    resolution: float
    """The car signal's step in the stack's unit (>= 0)."""
    sign_signal: str | None = None
    """A separate sign bit (Volkswagen's ``VZ``): 1 means negative."""
    values: Mapping[int, int] | None = None
    """State tables: car value -> our value (unlisted car values read as ``default``)."""
    default: int | None = None


@dataclass(frozen=True)
class InputBinding:
    """A canonical message assembled from car signals."""

    target: str
    signals: tuple[SignalBinding, ...]
    sources: tuple[str, ...]
    """The car messages it reads; the first (shortest period) paces it."""


@dataclass(frozen=True)
class SteerOutput:
    """STEER_CMD sent as the car's own steering-command message (with its counter and checksum)."""

    message: str
    angle: SignalBinding
    """ANGLE_REQ_RAD to the car's angle signal (factor: car unit -> rad)."""
    enable: tuple[str, ...]
    """One-bit signals that carry ENABLE."""
    constants: Mapping[str, float]
    """Other signals, fixed (e.g. Toyota's SETME_X1 = 1)."""
    angle_bound_rad: float
    """The largest |angle| the car's signal carries (its DBC range within its field): one more hard
    bound of the safety gate, which takes the smallest (vehicle_io.safety_gate)."""


@dataclass(frozen=True)
class Port:
    name: str
    path: Path
    description: str
    dbc: str
    """How the file names its car DBC (``opendbc:NAME``, a path, or latctl)."""
    car_db: Database | None
    messages: dict[str, CarMessage] = field(default_factory=dict)
    inputs: dict[str, InputBinding] = field(default_factory=dict)
    passthrough: tuple[str, ...] = ()
    """Canonical messages left on our contract."""
    notes: tuple[str, ...] = ()
    """What ``port check`` wants the reader to know (e.g. units the DBC leaves out)."""
    output: SteerOutput | None = None
    """None: STEER_CMD to our steering ECU (the paper's setup)."""

    @property
    def is_identity(self) -> bool:
        """Everything on our contract: the stack runs exactly as without a port."""
        return not self.inputs and self.output is None

    def cycle_times_s(self) -> dict[str, float]:
        """Period of each car-bound canonical message: that of the car message pacing it."""
        return {n: self.messages[b.sources[0]].period_s for n, b in self.inputs.items()}

    def rows(self) -> list[tuple[str, ...]]:
        """The binding as table rows (``latctl port show``)."""
        out: list[tuple[str, ...]] = [(m, "(latctl)", "", "", "", "") for m in self.passthrough]
        for b in self.inputs.values():
            for s in b.signals:
                car = self.messages[s.message]
                conv = "table" if s.values is not None else f"x {s.factor:.6g}" + (f", sign {s.sign_signal}"
                                                                                    if s.sign_signal else "")
                out.append((f"{b.target}.{s.target}", f"{s.message}.{s.signal}", s.unit or "-", conv,
                            f"{car.period_s * 1e3:g}/{car.timeout_s * 1e3:g} ms", car.integrity.scheme))
        if self.output is None:
            out.append(("STEER_CMD", "(latctl)", "", "", "", ""))
        else:
            o, car = self.output, self.messages[self.output.message]
            timing, scheme = f"{car.period_s * 1e3:g}/{car.timeout_s * 1e3:g} ms", car.integrity.scheme
            out.append(("STEER_CMD.ANGLE_REQ_RAD", f"{o.message}.{o.angle.signal}", o.angle.unit or "-",
                        f"/ {o.angle.factor:.6g}, |angle| <= {o.angle_bound_rad:.4g} rad", timing, scheme))
            out.append(("STEER_CMD.ENABLE", f"{o.message}.{'+'.join(o.enable)}", "-", "copy", timing, scheme))
        out.append(("ACCEL_CMD", "(latctl)", "", "", "", ""))
        return out


# --- loading ---------------------------------------------------------------------------------------


def field_range(sig: Signal) -> tuple[float, float]:
    """The physical values a signal's bits can carry (opendbc's DBC ranges often are not these)."""
    n = int(sig.length)
    raw = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
    ends = [r * float(sig.scale) + float(sig.offset) for r in raw]
    return min(ends), max(ends)


def resolve_port_path(ref: str | Path) -> Path:
    """A port file by path, or by the name of a shipped one (``vw-mqb`` is dbc/ports/vw-mqb.toml)."""
    p = Path(ref)
    if p.suffix == ".toml" or p.is_file():
        return p
    shipped = port_path(str(ref))
    if shipped.is_file():
        return shipped
    raise ValueError(f"port file not found: {ref}")


def load_dbc_text(ref: str, base: Path) -> tuple[str, str]:
    """(text, name) of a port's DBC: ``opendbc:NAME`` from the installed opendbc, ``latctl``, or a path."""
    if ref == LATCTL:
        return contract_path().read_text(), "latctl.dbc"
    if ref.startswith("opendbc:"):
        name = ref.split(":", 1)[1]
        try:
            import opendbc
        except ImportError:
            raise ValueError(f"DBC {ref} needs the opendbc package: pip install 'latctl[cars]' "
                             "(Python < 3.13)") from None
        generated = opendbc.get_generated_dbcs()
        if name in generated:
            return generated[name], name
        path = Path(opendbc.DBC_PATH) / f"{name}.dbc"
        if not path.is_file():
            raise ValueError(f"opendbc has no DBC named {name!r}")
        return path.read_text(), name
    path = Path(ref) if Path(ref).is_absolute() else base / ref
    if not path.is_file():
        raise ValueError(f"DBC file not found: {path}")
    return path.read_text(), path.name


def _load_db(text: str, name: str, strict: bool) -> tuple[Database, str | None]:
    """The DBC and, if it loads only non-strictly, why not strictly."""
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
        why = None
    except cantools.database.errors.Error as exc:
        why = str(exc).splitlines()[0]
        if strict:
            raise ValueError(f"DBC {name} loads only non-strictly ({why}); set strict = false in [port] to "
                             "accept it (the bound messages are then checked strictly on their own)") from None
        try:
            db = cantools.database.load_string(text, database_format="dbc", strict=False)
        except cantools.database.errors.Error as exc2:
            raise ValueError(f"cannot load DBC {name}: {str(exc2).splitlines()[0]}") from None
    if not isinstance(db, Database):
        raise ValueError(f"cannot load DBC {name}: not a CAN database")
    return db, why


def _strict_problem(msg: Message) -> str | None:
    """Why a message of a non-strictly loaded DBC would fail cantools' strict checks, or None."""
    try:
        Message(frame_id=msg.frame_id, name=msg.name, length=msg.length, signals=list(msg.signals), strict=True)
    except Exception as exc:  # noqa: BLE001 - cantools raises several kinds; each is one line here
        return str(exc).splitlines()[0]
    return None


def load_port(ref: str | Path) -> Port:
    """The port file at ``ref`` (or a shipped one by name), checked; PortError lists every problem."""
    path = resolve_port_path(ref)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read port file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return _Checker(path, raw).port()


class _Checker:
    """Builds a Port from a parsed file, collecting one line per problem."""

    def __init__(self, path: Path, raw: dict[str, Any]) -> None:
        self.path, self.raw = path, raw
        self.problems: list[str] = []
        self.notes: list[str] = []
        self.failed: set[str] = set()
        """Car messages whose problem is reported."""
        from vehicle_io.can_codec import CanCodec  # the canonical contract, loaded once

        self.canon = CanCodec()

    def fail(self, line: str) -> None:
        self.problems.append(f"{self.path.name}: {line}")

    def keys(self, where: str, table: Mapping[str, Any], allowed: set[str]) -> None:
        for k in table:
            if k not in allowed:
                self.fail(f"{where}: unknown key {k!r} (allowed: {', '.join(sorted(allowed))})")

    def port(self) -> Port:
        raw = self.raw
        self.keys("top level", raw, {"port", "messages", "inputs", "outputs"})
        head = raw.get("port", {})
        self.keys("[port]", head, {"name", "description", "dbc", "strict"})
        name = str(head.get("name", self.path.stem))
        dbc_ref = str(head.get("dbc", LATCTL))
        db: Database | None = None
        try:
            text, dbc_name = load_dbc_text(dbc_ref, self.path.parent)
            db, loose = _load_db(text, dbc_name, bool(head.get("strict", True)))
            if loose:
                self.notes.append(f"DBC {dbc_name} loads only non-strictly ({loose}); its bound messages pass "
                                  "the strict checks on their own")
        except ValueError as exc:
            self.fail(str(exc))
        inputs_raw = raw.get("inputs", {})
        passthrough, bound = [], {}
        for canon in self.canon.received_by("STACK"):
            entry = inputs_raw.get(canon)
            if entry is None:
                self.fail(f"missing input {canon}: bind it or set {canon} = \"latctl\" in [inputs]")
            elif entry == LATCTL:
                passthrough.append(canon)
            elif isinstance(entry, dict):
                if db is not None:
                    bound[canon] = entry
            else:
                self.fail(f"[inputs] {canon}: a table of signals or \"latctl\", not {entry!r}")
        for k in inputs_raw:
            if k not in self.canon.received_by("STACK"):
                known = ", ".join(self.canon.received_by("STACK"))
                self.fail(f"[inputs]: {k!r} is not a stack input (inputs: {known})")
        messages: dict[str, CarMessage] = {}
        inputs: dict[str, InputBinding] = {}
        output = None
        if db is not None:
            for canon, entry in bound.items():
                b = self._input(canon, entry, db, raw.get("messages", {}), messages)
                if b is not None:
                    inputs[canon] = b
            self._collisions(db, passthrough + list(self.canon.sent_by("STACK")))
            output = self._outputs(raw.get("outputs", {"steering": LATCTL}), db, raw.get("messages", {}), messages)
            for table in raw.get("messages", {}):  # a typo in a binding's message name shows here too
                if table not in messages and table not in self.failed and (output is None or table != output.message):
                    self.fail(f"[messages.{table}]: no input reads it")
        if self.problems:
            raise PortError(self.problems)
        return Port(name=name, path=self.path, description=str(head.get("description", "")), dbc=dbc_ref,
                    car_db=db, messages=messages, inputs=inputs, passthrough=tuple(passthrough),
                    notes=tuple(self.notes), output=output)

    # --- outputs ---------------------------------------------------------------------------------

    def _outputs(self, out: Any, db: Database | None, tables: Mapping[str, Any],
                 messages: dict[str, CarMessage]) -> SteerOutput | None:
        if out == {"steering": LATCTL}:
            return None
        if not isinstance(out, dict):
            self.fail(f"[outputs]: a table, not {out!r}")
            return None
        self.keys("[outputs]", out, {"steering"})
        steer = out.get("steering", LATCTL)
        if steer == LATCTL:
            return None
        where = "[outputs.steering]"
        if not isinstance(steer, dict):
            self.fail(f"{where}: \"latctl\" or a table {{ message, angle, enable, ... }}")
            return None
        self.keys(where, steer, {"message", "angle", "enable", "constants"})
        if db is None:
            return None
        msg_name = str(steer.get("message"))
        try:
            msg = db.get_message_by_name(msg_name)
        except KeyError:
            self.fail(f"{where}: the DBC has no message {msg_name!r}")
            return None
        others = [s for s in msg.senders if s not in _NO_SENDER]
        if others:
            self.fail(f"{where}: {msg_name} is sent by {', '.join(others)} in the DBC: the stack "
                      "would be a second sender of it (refused)")
            return None
        car = self._car_message(msg_name, db, tables, messages)
        if car is None:
            return None
        ours_s = self.canon.spec("STEER_CMD").cycle_time_s
        if abs(car.period_s - ours_s) > 1e-9:
            self.fail(f"{where}: {msg_name} goes out with every STEER_CMD: period_ms must be {ours_s * 1e3:g}")
            return None
        angle = steer.get("angle")
        if not isinstance(angle, dict) or "signal" not in angle:
            self.fail(f"{where}: angle = {{ signal, unit, ... }} (the steering-wheel angle request)")
            return None
        try:
            sig = msg.get_signal_by_name(str(angle["signal"]))
        except KeyError:
            self.fail(f"{where}: unknown signal {msg_name}.{angle['signal']}")
            return None
        binding = self._binding("STEER_CMD", "ANGLE_REQ_RAD", msg_name, sig, msg, {**angle, "message": msg_name},
                                f"{where} angle")
        if binding is None:
            return None
        enable = steer.get("enable", [])
        enable = [enable] if isinstance(enable, str) else list(enable)
        consts = steer.get("constants", {})
        sigs = {x.name: x for x in msg.signals}
        if not enable:
            self.fail(f"{where}: enable = [signals set to STEER_CMD.ENABLE]")
            return None
        for e in enable:
            if e not in sigs or sigs[e].length != 1:
                self.fail(f"{where}: enable signal {msg_name}.{e} must be one bit of the message")
                return None
        for k, v in consts.items() if isinstance(consts, dict) else ():
            if k not in sigs:
                self.fail(f"{where}: constants: unknown signal {msg_name}.{k}")
                return None
            lo, hi = field_range(sigs[k])
            if not isinstance(v, int | float) or not lo <= v <= hi:
                self.fail(f"{where}: constants: {k} = {v!r} does not fit its field [{lo:g}, {hi:g}]")
                return None
        # The car's own bound on the request: its DBC range and its field, in rad; the gate takes the smaller.
        f_lo, f_hi = field_range(sig)
        d_lo = float(sig.minimum) if sig.minimum is not None else f_lo
        d_hi = float(sig.maximum) if sig.maximum is not None else f_hi
        bound = abs(binding.factor) * min(abs(max(f_lo, d_lo)), abs(min(f_hi, d_hi)))
        return SteerOutput(car.name, binding, tuple(enable), {str(k): float(v) for k, v in dict(consts).items()},
                           bound)

    def _collisions(self, db: Database, ours: list[str]) -> None:
        """Our messages on the car's bus must not share an id with one of the car's."""
        for name in ours:
            fid = self.canon.spec(name).frame_id
            try:
                car = db.get_message_by_frame_id(fid)
            except KeyError:
                continue
            if car.name == name and car.length == self.canon.spec(name).length_bytes:
                continue  # the car's DBC includes our contract: the same message, not a collision
            self.fail(f"{name} (id 0x{fid:X}, on our contract) collides with the car's {car.name} "
                      f"(sent by {', '.join(car.senders) or 'an ECU'})")

    # --- inputs ----------------------------------------------------------------------------------

    def _car_message(self, name: str, db: Database, tables: Mapping[str, Any],
                     done: dict[str, CarMessage]) -> CarMessage | None:
        """The checked car message (None after its problem was reported: once, however many signals use it)."""
        if name in done:
            return done[name]
        if name in self.failed:
            return None
        self.failed.add(name)  # until it passes every check below
        car = self._check_message(name, db, tables)
        if car is not None:
            self.failed.discard(name)
            done[name] = car
        return car

    def _check_message(self, name: str, db: Database, tables: Mapping[str, Any]) -> CarMessage | None:
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            self.fail(f"unknown message {name!r} in the DBC")
            return None
        if msg.is_extended_frame or msg.is_fd:
            self.fail(f"{name}: only classical CAN frames with 11-bit ids are supported")
            return None
        if (why := _strict_problem(msg)) is not None:
            self.fail(f"{name} fails the DBC's strict checks: {why}")
            return None
        t = tables.get(name)
        if not isinstance(t, dict):
            self.fail(f"{name}: no [messages.{name}] table (period_ms, timeout_ms, integrity)")
            return None
        where = f"[messages.{name}]"
        self.keys(where, t, {"period_ms", "timeout_ms", "integrity", "data_ids", "counter", "checksum"})
        period, timeout = t.get("period_ms"), t.get("timeout_ms")
        if not isinstance(period, int | float) or not period > 0:
            self.fail(f"{where}: period_ms must be a number > 0")
            return None
        if msg.cycle_time and abs(msg.cycle_time - period) > 1e-9:
            self.fail(f"{where}: period mismatch: period_ms = {period:g}, the DBC's GenMsgCycleTime is "
                      f"{msg.cycle_time} ms")
            return None
        if not isinstance(timeout, int | float) or timeout < 2 * period:
            self.fail(f"{where}: timeout_ms must be at least 2 periods ({2 * period:g} ms)")
            return None
        try:
            integ = Integrity(str(t.get("integrity", "none")), tuple(int(x) for x in t.get("data_ids", ())))
        except (ValueError, TypeError) as exc:
            self.fail(f"{where}: {exc}")
            return None
        sigs = {s.name: s for s in msg.signals}
        csum_name = str(t.get("checksum", "CHECKSUM")) if integ.has_checksum else None
        ctr_name = t.get("counter", "COUNTER" if "COUNTER" in sigs else None)
        csum_byte, modulus = 0, 0
        if csum_name is not None:
            cs = sigs.get(csum_name)
            if cs is None or cs.length != 8 or cs.start % 8 != (7 if cs.byte_order == "big_endian" else 0):
                self.fail(f"{where}: checksum signal {csum_name!r} must be one whole byte of {name}")
                return None
            csum_byte = cs.start // 8
        if ctr_name is not None:
            cs = sigs.get(str(ctr_name))
            if cs is None:
                self.fail(f"{where}: {name} has no counter signal {ctr_name!r}")
                return None
            modulus = 1 << cs.length
        elif integ.scheme in COUNTER_SCHEMES:
            self.fail(f"{where}: integrity {integ.scheme} needs a counter signal")
            return None
        return CarMessage(name, msg.frame_id, msg.length, period / 1e3, timeout / 1e3, integ, csum_name, csum_byte,
                          None if ctr_name is None else str(ctr_name), modulus)

    def _input(self, canon: str, entry: dict[str, Any], db: Database, tables: Mapping[str, Any],
               messages: dict[str, CarMessage]) -> InputBinding | None:
        canon_sigs = self.canon.signal_names(canon)
        out: list[SignalBinding] = []
        n_problems = len(self.problems)
        for target in READ_SIGNALS.get(canon, ()):
            if target not in entry:
                self.fail(f"missing input {canon}.{target}: the stack reads it")
        for target, spec in entry.items():
            where = f"[inputs.{canon}] {target}"
            if target not in canon_sigs:
                self.fail(f"{where}: {canon} has no signal {target!r} (signals: {', '.join(canon_sigs)})")
                continue
            if not isinstance(spec, dict):
                self.fail(f"{where}: a table {{ message, signal, unit, ... }}")
                continue
            self.keys(where, spec, {"message", "signal", "unit", "unit_as", "sign", "sign_signal", "values", "default"})
            car = self._car_message(str(spec.get("message")), db, tables, messages)
            if car is None:
                continue
            msg = db.get_message_by_name(car.name)
            sig_name = str(spec.get("signal"))
            try:
                sig = msg.get_signal_by_name(sig_name)
            except KeyError:
                self.fail(f"{where}: unknown signal {car.name}.{sig_name}")
                continue
            b = self._binding(canon, target, car.name, sig, msg, spec, where)
            if b is not None:
                out.append(b)
        if len(self.problems) > n_problems:
            return None
        sources = sorted(dict.fromkeys(b.message for b in out), key=lambda m: messages[m].period_s)  # stable
        return InputBinding(canon, tuple(out), tuple(sources))

    def _binding(self, canon: str, target: str, car_msg: str, sig: Signal, msg: Message,
                 spec: Mapping[str, Any], where: str) -> SignalBinding | None:
        dbc_unit = sig.unit or ""
        given = spec.get("unit")
        if given is None:
            self.fail(f"{where}: give the signal's unit (the DBC says {dbc_unit!r})")
            return None
        if str(given) != dbc_unit and not (dbc_unit in ("", "None") and given == ""):
            self.fail(f"{where}: wrong unit {given!r}: {car_msg}.{sig.name} is in {dbc_unit!r} in the DBC")
            return None
        unit_name = str(spec.get("unit_as", given))
        if "unit_as" in spec:
            if dbc_unit not in ("", "None"):
                self.fail(f"{where}: unit_as is only for signals without a unit in the DBC")
                return None
            self.notes.append(f"{canon}.{target}: the DBC gives {car_msg}.{sig.name} no unit; "
                              f"the port says {unit_name}")
        want = UNITS[self.canon.db.get_message_by_name(canon).get_signal_by_name(target).unit or ""]
        have = UNITS.get(unit_name)
        if have is None:
            self.fail(f"{where}: unknown unit {unit_name!r} (known: {', '.join(repr(k) for k in UNITS)})")
            return None
        if (canon, target) in STATE_LABEL_SIGNALS:
            return self._state(canon, target, car_msg, sig, spec, where)
        if have.quantity != want.quantity:
            self.fail(f"{where}: wrong unit {unit_name!r} ({have.quantity}) for {canon}.{target} ({want.quantity})")
            return None
        sign = spec.get("sign", 1)
        if sign not in (1, -1):
            self.fail(f"{where}: sign must be 1 or -1")
            return None
        sign_signal = spec.get("sign_signal")
        if sign_signal is not None:
            try:
                bit = msg.get_signal_by_name(str(sign_signal))
            except KeyError:
                self.fail(f"{where}: unknown sign signal {car_msg}.{sign_signal}")
                return None
            if bit.length != 1:
                self.fail(f"{where}: sign signal {car_msg}.{sign_signal} must be one bit")
                return None
        factor = float(sign) * have.to_si
        if not self._range_ok(canon, target, sig, factor, sign_signal is not None, where):
            return None
        return SignalBinding(target, car_msg, sig.name, str(given), factor, abs(float(sig.scale) * factor),
                             None if sign_signal is None else str(sign_signal))

    def _range_ok(self, canon: str, target: str, sig: Signal, factor: float, signed_by_bit: bool,
                  where: str) -> bool:
        """The car signal's DBC range, in our unit, must overlap ours: a disjoint one (or one that
        only touches it) is a wrong unit, scale or sign (values outside our range are rejected frame
        by frame, vehicle_io.port_bus)."""
        if sig.minimum is None or sig.maximum is None:
            return True
        ends = [factor * float(sig.minimum), factor * float(sig.maximum)]
        if signed_by_bit:
            ends += [-e for e in ends]
        lo, hi = self.canon.signal_range(canon, target)
        if min(hi, max(ends)) - max(lo, min(ends)) <= 0:  # no overlap, or a single point (a flipped sign)
            self.fail(f"{where}: range [{min(ends):g}, {max(ends):g}] (from {sig.name}'s DBC range) does not overlap "
                      f"{canon}.{target}'s [{lo:g}, {hi:g}]")
            return False
        return True

    def _state(self, canon: str, target: str, car_msg: str, sig: Signal, spec: Mapping[str, Any],
               where: str) -> SignalBinding | None:
        table = spec.get("values")
        labels = self.canon.choices(canon, target)
        if not isinstance(table, dict) or not table:
            self.fail(f"{where}: a state needs values = {{ LABEL = [car values] }} with labels "
                      f"{', '.join(labels.values())}")
            return None
        by_label = {v: k for k, v in labels.items()}
        values: dict[int, int] = {}
        for label, cars in table.items():
            if label not in by_label:
                self.fail(f"{where}: {label!r} is not a {canon}.{target} value ({', '.join(labels.values())})")
                return None
            for c in cars if isinstance(cars, list) else [cars]:
                values[int(c)] = by_label[label]
        default = spec.get("default", "fault")
        if default not in by_label:
            self.fail(f"{where}: default {default!r} is not a {canon}.{target} value")
            return None
        return SignalBinding(target, car_msg, sig.name, str(spec.get("unit", "")), 1.0, 0.0, None, values,
                             by_label[default])


def with_car_resolution(port: Port | None, signals: tuple[FrozenSignal, ...]) -> tuple[FrozenSignal, ...]:
    """The frozen-signal checks with each car-bound signal's step as the car sends it: a coarse car
    signal repeats its value more often, which must not read as frozen (vehicle_io.monitors)."""
    if port is None:
        return signals
    steps = {(b.target, s.target): s.resolution for b in port.inputs.values() for s in b.signals}
    return tuple(replace(f, resolution=steps.get((f.message, f.signal), 0.0)) for f in signals)


def add_port_arg(parser) -> None:
    parser.add_argument("--port", metavar="PORT", help="the car's CAN through a port file (TOML, docs/ports.md) "
                        "or a shipped port by name: latctl (default), vw-mqb, toyota")


def port_from_args(args) -> Port | None:
    """The ``--port`` of a command, loaded and checked (None without one)."""
    ref = getattr(args, "port", None)
    if ref is None:
        return None
    try:
        return load_port(ref)
    except PortError as exc:  # a command's error is one line: `latctl port check` lists them one by one
        raise ValueError(f"--port {ref}: " + "; ".join(exc.problems)) from None


def check_steer_key(port: Port | None, steer_key: bytes | None) -> None:
    """A steering key needs our STEER_CMD's SecOC fields: refused with a car's own steering message."""
    if port is not None and port.output is not None and steer_key is not None:
        raise ValueError(f"--steer-key: port {port.name} sends the car's {port.output.message}, which has no "
                         "SecOC fields")
