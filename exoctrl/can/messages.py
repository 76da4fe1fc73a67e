"""The exo's CAN message set: loaded from the DBC with cantools, compiled into fast frame layouts.

The DBC (``robots/hipknee_exo/exoctrl.dbc``, documented in ``robots/hipknee_exo/CAN.md``) is the single
source of truth for ids, bit positions, scaling and reserved values. cantools parses it; the per-tick
encode/decode then runs on a layout compiled from cantools' signal objects (integer shifts, no dict
look-ups inside cantools), because cantools' own codec costs more than the whole per-tick budget.
Tests check the compiled layout against cantools' codec on random frames.

Frame integrity (AUTOSAR E2E profile 1 style):
- ``Checksum`` = CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final xor 0xFF; check value of b"123456789" is
  0x4B) over the arbitration id (two bytes, low byte first) followed by data bytes 0..DLC-2. Including the
  id means a frame copied onto another node's id fails the check.
- ``Counter`` = rolling counter per sender and message kind, +1 (mod 2**bits) per frame.
- Signal values listed as ``Invalid`` in the DBC's value tables are reserved "NaN" patterns: the encoder
  never produces them (it saturates one step inside), the decoder rejects a frame carrying one.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from exoctrl.errors import InputError

#: Message kinds and the role of the node number n in their ids (``base + n``).
KINDS = ("EStop", "Command", "Feedback", "Parameter", "Heartbeat")
MAX_NODE_ID = 15


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, final xor 0xFF."""
    table = _CRC8
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def frame_checksum(arbitration_id: int, payload: bytes | bytearray) -> int:
    """Checksum byte of a frame: CRC-8/SAE-J1850 over (id low byte, id high byte) + ``payload``
    (the data bytes before the checksum byte)."""
    crc = _CRC8[0xFF ^ (arbitration_id & 0xFF)]
    crc = _CRC8[crc ^ ((arbitration_id >> 8) & 0xFF)]
    return crc8_j1850(payload, crc)


class FrameError(ValueError):
    """A received frame that must not be used; ``reason`` is one of ``dlc``, ``checksum``, ``invalid``
    (a reserved/NaN pattern or an undefined enumeration value)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class _Field:
    name: str
    start: int
    length: int
    signed: bool
    is_float: bool
    scale: float
    offset: float
    raw_min: int  # encoder saturation range, reserved values excluded
    raw_max: int
    reserved: frozenset[int]
    allowed: frozenset[int] | None  # enumerations: only these raw values are valid


class FrameLayout:
    """Encoder/decoder for one message kind, compiled from a cantools message (little-endian signals).

    ``encode(values, arbitration_id)`` takes physical values (missing signals are 0; out-of-range values
    saturate; NaN becomes the signal's Invalid pattern) and fills the ``Checksum`` byte; ``decode(data, arbitration_id)`` returns physical values or raises
    :class:`FrameError`. Reserved patterns and values outside an enumeration are rejected; the counter is
    returned as-is (sequence checks belong to the receiver).
    """

    def __init__(self, message) -> None:  # cantools.database.can.Message
        self.name = re.sub(r"_\d+$", "", message.name)
        self.length = int(message.length)
        fields = []
        self.checksum_bits = None
        for sig in message.signals:
            if sig.byte_order != "little_endian":
                raise InputError(f"DBC message {message.name} signal {sig.name}: only little-endian signals supported")
            if sig.name == "Checksum":
                if sig.start != 8 * (self.length - 1) or sig.length != 8:
                    raise InputError(f"DBC message {message.name}: Checksum must be the last byte")
                self.checksum_bits = sig.start
                continue
            choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
            reserved = frozenset(k for k, v in choices.items() if v == "Invalid")
            named = frozenset(k for k, v in choices.items() if v != "Invalid")
            lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
            while lo in reserved:
                lo += 1
            while hi in reserved:
                hi -= 1
            fields.append(_Field(sig.name, sig.start, sig.length, bool(sig.is_signed), bool(sig.is_float),
                                 float(sig.scale), float(sig.offset), lo, hi, reserved, named or None))
        self.fields: tuple[_Field, ...] = tuple(fields)
        self.signal_names = tuple(f.name for f in fields)
        self.counter_modulo = next((1 << f.length for f in fields if f.name == "Counter"), 0)
        # flat tuples for the per-tick loops
        self._enc = tuple((f.name, f.start, (1 << f.length) - 1, f.offset, f.scale, f.raw_min, f.raw_max,
                           min(f.reserved) if f.reserved else None, f.is_float) for f in fields)
        self._dec = tuple((f.name, f.start, (1 << f.length) - 1, (1 << (f.length - 1)) if f.signed else 0,
                           1 << f.length, f.scale, f.offset, f.reserved, f.allowed, f.is_float) for f in fields)

    def encode(self, values: dict[str, float], arbitration_id: int) -> bytes:
        raw = 0
        get = values.get
        for name, start, mask, offset, scale, lo, hi, nan_raw, is_float in self._enc:
            v = get(name, 0.0)
            if is_float:
                r = struct.unpack("<I", struct.pack("<f", v))[0]
            elif v != v:  # NaN: the reserved "not available" pattern where the DBC defines one
                if nan_raw is None:
                    raise ValueError(f"{self.name}.{name}: NaN and no Invalid pattern")
                r = nan_raw
            else:
                r = (v - offset) / scale
                # nearest, halves away from zero; saturate inside the reserved patterns
                r = lo if r <= lo else hi if r >= hi else int(r + 0.5) if r >= 0 else -int(0.5 - r)
            raw |= (r & mask) << start
        if self.checksum_bits is None:
            return raw.to_bytes(self.length, "little")
        payload = raw.to_bytes(self.length - 1, "little")
        return payload + bytes((frame_checksum(arbitration_id, payload),))

    def decode(self, data: bytes | bytearray, arbitration_id: int) -> dict[str, float]:
        if len(data) != self.length:
            raise FrameError("dlc", f"{self.name} needs {self.length} bytes, got {len(data)}")
        if self.checksum_bits is not None and data[-1] != frame_checksum(arbitration_id, data[:-1]):
            raise FrameError("checksum", self.name)
        raw = int.from_bytes(data, "little")
        out = {}
        for name, start, mask, sign, span, scale, offset, reserved, allowed, is_float in self._dec:
            r = (raw >> start) & mask
            if is_float:
                v = struct.unpack("<f", r.to_bytes(4, "little"))[0]
                if not math.isfinite(v):
                    raise FrameError("invalid", f"{self.name}.{name} not finite")
                out[name] = v
                continue
            if sign and r & sign:
                r -= span
            if (reserved and r in reserved) or (allowed is not None and r not in allowed):
                raise FrameError("invalid", f"{self.name}.{name} raw {r}")
            out[name] = r * scale + offset
        return out

    def physical_range(self, name: str) -> tuple[float, float]:
        """Smallest and largest physical value the encoder can produce for signal ``name``."""
        f = next(f for f in self.fields if f.name == name)
        return f.raw_min * f.scale + f.offset, f.raw_max * f.scale + f.offset


def default_dbc_path() -> Path:
    # robots/ is installed beside exoctrl/ (a top-level package of this distribution)
    return Path(__file__).resolve().parents[2] / "robots" / "hipknee_exo" / "exoctrl.dbc"


class MessageSet:
    """The message kinds of a DBC: layouts per kind and ids ``base + node``.

    Every message must be named ``Kind_<n>`` (``EStop`` alone); all messages of one kind must share one
    layout and satisfy ``id = base + n``, so node ids other than the DBC's examples (1..4) use the same
    layouts. Raises :class:`InputError` naming the message otherwise.
    """

    def __init__(self, path: str | Path | None = None) -> None:
        import cantools

        self.path = Path(path) if path is not None else default_dbc_path()
        try:
            self.db = cantools.database.load_file(str(self.path))
        except FileNotFoundError:
            raise
        except Exception as exc:  # cantools raises several parser exception types
            raise InputError(f"{self.path}: cannot parse DBC: {exc}") from exc
        self.layouts: dict[str, FrameLayout] = {}
        self.bases: dict[str, int] = {}
        for msg in self.db.messages:
            m = re.fullmatch(r"([A-Za-z]+)(?:_(\d+))?", msg.name)
            if not m or m.group(1) not in KINDS:
                raise InputError(f"{self.path}: message {msg.name}: unknown kind (expected one of {KINDS})")
            kind, node = m.group(1), int(m.group(2) or 0)
            layout = FrameLayout(msg)
            base = msg.frame_id - node
            if kind in self.layouts:
                if base != self.bases[kind] or _layout_key(layout) != _layout_key(self.layouts[kind]):
                    raise InputError(f"{self.path}: message {msg.name}: id or layout differs from other {kind} messages")
            else:
                self.layouts[kind], self.bases[kind] = layout, base
        missing = set(KINDS) - set(self.layouts)
        if missing:
            raise InputError(f"{self.path}: missing message kinds {sorted(missing)}")

    def frame_id(self, kind: str, node: int = 0) -> int:
        return self.bases[kind] + (0 if kind == "EStop" else node)

    def classify(self, arbitration_id: int) -> tuple[str, int] | None:
        """(kind, node) of an id of this message set, or None."""
        if arbitration_id == self.bases["EStop"]:
            return "EStop", 0
        for kind, base in self.bases.items():
            node = arbitration_id - base
            if kind != "EStop" and 0 <= node <= MAX_NODE_ID and (node > 0 or kind == "Heartbeat"):
                return kind, node
        return None

    def cantools_message(self, kind: str, node: int):
        """The cantools message describing ``kind`` (for tools and cross-checks)."""
        return self.db.get_message_by_name(kind if kind == "EStop" else f"{kind}_{node}")


def _layout_key(layout: FrameLayout) -> tuple:
    return layout.length, layout.checksum_bits, layout.fields


@cache
def default_message_set() -> MessageSet:
    return MessageSet()


class Sequence:
    """Rolling-counter check of one frame stream (one sender, one message kind).

    ``check(counter, now)`` returns (verdict, frames lost before this one), the verdict being:
    - "ok": the counter moved on by 1..modulo-1-late_window (the frames in between were lost);
    - "duplicated": the same counter again (a repeated frame, e.g. a stuck sender);
    - "late": up to ``late_window`` steps behind (an older frame after a newer one: reordered);
    - "resync": the stream was silent for longer than ``stale_after`` s (or this is its first frame):
      the counter is taken as the new reference but the frame is NOT to be used, so only a frame that
      continues the sequence is ever applied. A 4-bit counter cannot tell how many frames a long
      silence lost, and a sender stuck on one frame must never be applied again after a timeout.
      ``stale_after=None`` (sporadic streams such as parameters) applies the first frame too.
    """

    def __init__(self, modulo: int, stale_after: float | None, late_window: int = 3) -> None:
        self.modulo, self.stale_after, self.late_window = modulo, stale_after, late_window
        self.previous: int | None = None
        self.t_previous = -math.inf

    def check(self, counter: int, now: float) -> tuple[str, int]:
        # 1 ns slack: on a simulated clock t = k dt, a gap of exactly stale_after is not stale
        stale = self.stale_after is not None and now - self.t_previous > self.stale_after + 1e-9
        if self.previous is None or stale:
            self.previous, self.t_previous = counter, now
            return ("ok" if self.stale_after is None else "resync"), 0
        step = (counter - self.previous) % self.modulo
        if step == 0:
            return "duplicated", 0
        if step >= self.modulo - self.late_window:
            return "late", 0
        self.previous, self.t_previous = counter, now
        return "ok", step - 1
