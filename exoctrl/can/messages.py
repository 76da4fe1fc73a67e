"""The exo's CAN message set: loaded from the DBC with cantools, compiled into fast frame layouts.

The DBC (``robots/hipknee_exo/exoctrl.dbc``, documented in ``robots/hipknee_exo/CAN.md``) is the single
source of truth for ids, bit positions, scaling and reserved values. cantools parses it; the per-tick
encode/decode then runs on codecs compiled at load from cantools' signal layout (one ``struct.Struct``
per frame layout, straight-line scaling / saturation / CRC code; either byte order), because cantools' own
codec costs more than the whole per-tick budget. Tests check the compiled codecs bit for bit against
cantools' codec on random frames.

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
KINDS = ("EStop", "Command", "Feedback", "Parameter", "Heartbeat", "FootSwitch")
#: Kinds with one fixed id (no node number); ``FootSwitch`` is optional (older DBCs lack it: a host that
#: reads contact from the bus checks :meth:`MessageSet.has`).
FIXED_ID_KINDS = ("EStop", "FootSwitch")
OPTIONAL_KINDS = frozenset({"FootSwitch"})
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


def _float_bits(v: float) -> int:
    return struct.unpack("<I", struct.pack("<f", v))[0]


def _bits_float(r: int) -> float:
    return struct.unpack("<f", r.to_bytes(4, "little"))[0]


def _double_bits(v: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", v))[0]


def _bits_double(r: int) -> float:
    return struct.unpack("<d", r.to_bytes(8, "little"))[0]


def _id_state(arbitration_id: int) -> int:
    """CRC register after the two id bytes (constant per id, so cached)."""
    state = _ID_STATE.get(arbitration_id)
    if state is None:
        state = _CRC8[_CRC8[0xFF ^ (arbitration_id & 0xFF)] ^ ((arbitration_id >> 8) & 0xFF)]
        _ID_STATE[arbitration_id] = state
    return state


_ID_STATE: dict[int, int] = {}


def frame_checksum(arbitration_id: int, payload: bytes | bytearray) -> int:
    """Compute a frame's checksum byte: CRC-8/SAE-J1850 over (id low byte, id high byte) + ``payload``.

    ``payload`` is the data bytes before the checksum byte.
    """
    crc = _ID_STATE.get(arbitration_id)
    if crc is None:
        crc = _id_state(arbitration_id)
    table = _CRC8
    for byte in payload:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


class FrameError(ValueError):
    """A received frame that must not be used.

    ``reason`` is one of ``dlc``, ``checksum``, ``invalid`` (a reserved/NaN pattern or an undefined
    enumeration value).
    """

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
    byte_order: str = "little_endian"


def _bit_positions(start: int, length: int, byte_order: str) -> list[int]:
    """Return the frame bit (8 * byte + bit, bit 0 = least significant) of each raw bit, LSB first.

    In cantools' / the DBC's numbering: little-endian signals start at their LSB; big-endian (Motorola) signals at their
    MSB and run towards bit 0 of the byte, then on to bit 7 of the next byte.
    """
    if byte_order == "little_endian":
        return [start + j for j in range(length)]
    pos, p = [], start
    for _ in range(length):
        pos.append(p)
        p = p + 15 if p % 8 == 0 else p - 1
    return pos[::-1]


def _register(state: int, data: bytes) -> int:
    """Return the CRC-8 register after ``data`` from ``state`` (no final xor)."""
    for byte in data:
        state = _CRC8[state ^ byte]
    return state


# The CRC is linear: the register after a payload is the register after as many zero bytes from the id state, xor the
# register each payload byte alone would leave from 0. The compiled codecs sum per-position tables of the struct items
# they pack or unpack (a 16-bit item is one look-up), instead of a chain over the payload's bytes.
_byte_tables: dict[int, bytes] = {}
_word_tables: dict[int, bytes] = {}
_zero_tables: dict[int, bytes] = {}


def _byte_table(after: int) -> bytes:
    """``t[x]``: the register a byte ``x`` followed by ``after`` zero bytes leaves from 0."""
    t = _byte_tables.get(after)
    if t is None:
        t = _byte_tables[after] = bytes(_register(0, bytes((x,)) + bytes(after)) for x in range(256))
    return t


def _word_table(after: int) -> bytes:
    """``t[x]`` for a little-endian 16-bit ``x`` followed by ``after`` zero bytes (65536 entries)."""
    t = _word_tables.get(after)
    if t is None:
        lo, hi = _byte_table(after + 1), _byte_table(after)
        t = _word_tables[after] = bytes(lo[x & 255] ^ hi[x >> 8] for x in range(65536))
    return t


def _zero_table(n: int) -> bytes:
    """``t[state]``: the register after ``n`` zero bytes from ``state``."""
    t = _zero_tables.get(n)
    if t is None:
        t = _zero_tables[n] = bytes(_register(c, bytes(n)) for c in range(256))
    return t


_ITEM = re.compile(r"(\d*)([xBHIQbhiqfd])")
_PIECES = {1: "B", 2: "H", 4: "I", 8: "Q"}
_DIRECT = {
    (1, False): "B",
    (2, False): "H",
    (4, False): "I",
    (8, False): "Q",
    (1, True): "b",
    (2, True): "h",
    (4, True): "i",
    (8, True): "q",
}


def _to_raw(v: str, f: _Field) -> str:
    """``(v - offset) / scale`` as code, the identities (offset 0, scale 1) left out: same value, fewer steps."""
    expr = f"({v} - {f.offset!r})" if f.offset != 0 else v
    return f"{expr} / {f.scale!r}" if f.scale != 1 else expr


def _to_physical(r: str, f: _Field) -> str:
    """``r * scale + offset`` as code (a float); ``+ 0.0`` left out where it cannot change the value."""
    expr = f"{r} * {f.scale!r}"
    return f"{expr} + {f.offset!r}" if f.offset != 0 or f.scale < 0 else expr


def _split(k: int) -> list[int]:
    """Split a k-byte little-endian group into struct-sized pieces, largest first (3 -> 2 + 1, 7 -> 4 + 2 + 1)."""
    out = []
    for size in (8, 4, 2, 1):
        while k >= size:
            out.append(size)
            k -= size
    return out


class FrameLayout:
    """Encoder/decoder for one message kind, compiled from cantools' signal layout at load.

    ``encode(values, arbitration_id)`` takes physical values (missing signals are 0; out-of-range values
    saturate; NaN becomes the signal's Invalid pattern) and fills the ``Checksum`` byte;
    ``decode(data, arbitration_id)`` returns physical values or raises :class:`FrameError`. Reserved
    patterns and values outside an enumeration are rejected; the counter is returned as-is (sequence
    checks belong to the receiver).

    How it is compiled: the signals' bits (either byte order, positions as cantools defines them) are
    grouped into runs of bytes shared by signals; a run that is exactly one byte-aligned 8/16/32/64-bit
    signal is one ``struct`` item of that signal's type (``b h i q B H I Q f d``), other little-endian runs
    are one unsigned integer packed as ``struct`` pieces (``H`` + ``B`` for 3 bytes, ...) with each signal
    at its shift, big-endian runs are packed byte by byte; unused bytes are pad bytes. One precompiled
    :class:`struct.Struct` packs / unpacks the whole frame (the checksum byte apart), straight-line Python
    generated per layout does the scaling, saturation, reserved patterns and the CRC (the xor of one
    per-position table look-up per packed 8- or 16-bit item: the CRC is linear). Tests check it bit for bit
    against cantools' own codec, and the checksum against a bitwise CRC, on random frames.
    """

    def __init__(self, message) -> None:  # cantools.database.can.Message
        self.name = re.sub(r"_\d+$", "", message.name)
        self.length = int(message.length)
        fields = []
        self.checksum_bits = None
        for sig in message.signals:
            if sig.name == "Checksum":
                if sig.byte_order != "little_endian" or sig.start != 8 * (self.length - 1) or sig.length != 8:
                    raise InputError(f"DBC message {message.name}: Checksum must be the last byte")
                self.checksum_bits = sig.start
                continue
            if sig.is_float and sig.length not in (32, 64):
                raise InputError(f"DBC message {message.name} signal {sig.name}: float signals must be 32 or 64 bits")
            choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
            reserved = frozenset(k for k, v in choices.items() if v == "Invalid")
            named = frozenset(k for k, v in choices.items() if v != "Invalid")
            half = 1 << (sig.length - 1)
            lo, hi = (-half, half - 1) if sig.is_signed else (0, 2 * half - 1)
            while lo in reserved:
                lo += 1
            while hi in reserved:
                hi -= 1
            fields.append(
                _Field(
                    sig.name,
                    sig.start,
                    sig.length,
                    bool(sig.is_signed),
                    bool(sig.is_float),
                    float(sig.scale),
                    float(sig.offset),
                    lo,
                    hi,
                    reserved,
                    named or None,
                    str(sig.byte_order),
                )
            )
        self.fields: tuple[_Field, ...] = tuple(fields)
        self.signal_names = tuple(f.name for f in fields)
        self.counter_modulo = next((1 << f.length for f in fields if f.name == "Counter"), 0)
        self._plan(message.name)
        self.encode_seq = self._compile_encoder()
        self.decode_seq = self._compile_decoder()

    def encode(self, values: dict[str, float], arbitration_id: int) -> bytes:
        """Encode physical values by signal name (missing ones 0) for ``arbitration_id``; see ``encode_seq``."""
        get = values.get
        return self.encode_seq([get(name, 0.0) for name in self.signal_names], arbitration_id)

    def decode(self, data: bytes | bytearray, arbitration_id: int) -> dict[str, float]:
        """Decode a frame to physical values by signal name; :class:`FrameError` as ``decode_seq``."""
        return dict(zip(self.signal_names, self.decode_seq(data, arbitration_id)))

    # ------------------------------------------------------------------ compilation
    def _plan(self, message_name: str) -> None:
        """Byte runs, their struct items and every signal's place in them."""
        n_bytes = self.length - (1 if self.checksum_bits is not None else 0)
        spans = []
        for i, f in enumerate(self.fields):
            pos = _bit_positions(f.start, f.length, f.byte_order)
            if min(pos) < 0 or max(pos) >= 8 * n_bytes:
                raise InputError(f"DBC message {message_name} signal {f.name}: outside the frame's data bytes")
            spans.append((min(p // 8 for p in pos), max(p // 8 for p in pos), i, pos))
        spans.sort()
        groups: list[list] = []  # [first byte, last byte, [field indices]]
        for b0, b1, i, _ in spans:
            if groups and b0 <= groups[-1][1]:
                groups[-1][1] = max(groups[-1][1], b1)
                groups[-1][2].append(i)
            else:
                groups.append([b0, b1, [i]])
        fmt, items = ["<"], []  # items: (group index, kind, size): kind "direct" | "le" | "be"
        self._groups = []
        cursor = 0
        for g, (b0, b1, members) in enumerate(groups):
            if b0 > cursor:
                fmt.append(f"{b0 - cursor}x")
            cursor = b1 + 1
            k = b1 - b0 + 1
            orders = {self.fields[i].byte_order for i in members}
            if len(orders) > 1:
                raise InputError(f"DBC message {message_name}: signals of both byte orders share bytes {b0}..{b1}")
            order = orders.pop()
            shifts = {}
            for i in members:
                pos = _bit_positions(self.fields[i].start, self.fields[i].length, order)
                p0 = pos[0]
                shifts[i] = p0 - 8 * b0 if order == "little_endian" else (b1 - p0 // 8) * 8 + p0 % 8
            f = self.fields[members[0]]
            if (
                len(members) == 1
                and shifts[members[0]] == 0
                and f.length == 8 * k
                and k in _PIECES
                and (order == "little_endian" or k == 1)
            ):
                code = ("f" if k == 4 else "d") if f.is_float else _DIRECT[(k, f.signed)]
                fmt.append(code)
                items.append((g, "direct", k))
                kind = "direct"
            elif order == "little_endian":
                for size in _split(k):
                    fmt.append(_PIECES[size])
                    items.append((g, "le", size))
                kind = "le"
            else:
                fmt.append(f"{k}B")
                items.extend((g, "be", 1) for _ in range(k))
                kind = "be"
            self._groups.append((b0, b1, members, shifts, kind))
        if n_bytes > cursor:
            fmt.append(f"{n_bytes - cursor}x")
        self._format = "".join(fmt)
        self._struct = struct.Struct(self._format)
        assert self._struct.size == n_bytes, (self._format, n_bytes)
        self._items = items

    def _crc_value(
        self, items: list[str], data: str, ns: dict, arbitration_id: int | None = None, packed: bool = True
    ) -> str:
        """Generate the checksum byte's value (CRC-8 with the final xor) as an expression.

        ``items`` name the struct items' integer values in ``self._format`` order (float items are read from the
        bytes of ``data`` instead, and so are pad bytes unless ``data`` was ``packed`` here, which zeroes them); the
        per-position tables go into ``ns``. With ``arbitration_id`` the register of the zero payload after the id
        bytes is a constant of the code, else ``_Z[c]`` of a ``c`` set before (``_crc_state``).
        """
        n = self.length - 1
        terms = []
        offset, item = 0, 0
        for count, code in _ITEM.findall(self._format[1:]):
            for _ in range(int(count or 1) if code != "x" else 1):
                if code == "x":  # pad bytes: zero as packed, anything as received
                    pads = range(offset, offset + int(count or 1))
                    if not packed:
                        for b in pads:
                            ns[f"_P{n - 1 - b}"] = _byte_table(n - 1 - b)
                            terms.append(f"_P{n - 1 - b}[{data}[{b}]]")
                    offset += len(pads)
                    continue
                size = struct.calcsize(code)
                value = items[item]
                if code in "fd":  # a float: its bytes as packed
                    for b in range(offset, offset + size):
                        ns[f"_P{n - 1 - b}"] = _byte_table(n - 1 - b)
                        terms.append(f"_P{n - 1 - b}[{data}[{b}]]")
                elif size == 1:
                    ns[f"_P{n - 1 - offset}"] = _byte_table(n - 1 - offset)
                    terms.append(f"_P{n - 1 - offset}[{value if code == 'B' else f'{value} & 255'}]")
                else:  # 16-bit words, low word first
                    for w in range(size // 2):
                        after = n - offset - 2 * w - 2
                        ns[f"_W{after}"] = _word_table(after)
                        word = f"({value} >> {16 * w})" if w else value
                        full = code == "H" or (code == "I" and w == 1) or (code == "Q" and w == 3)
                        terms.append(f"_W{after}[{word}]" if full else f"_W{after}[{word} & 65535]")
                offset += size
                item += 1
        ns["_Z"] = _zero_table(n)
        zero = f"{_zero_table(n)[_id_state(arbitration_id)] ^ 255}" if arbitration_id is not None else "_Z[c] ^ 255"
        return " ^ ".join([zero, *terms])

    def _crc_state(self, indent: str) -> list[str]:
        """Set ``c``, the register after the id bytes of ``arbitration_id`` (for a codec not compiled for one id)."""
        return [
            f"{indent}c = _ID.get(arbitration_id)",
            f"{indent}if c is None:",
            f"{indent}    c = _id_state(arbitration_id)",
        ]

    def _compile_encoder(self, arbitration_id: int | None = None, order: tuple[int, ...] | None = None):
        """Compile ``encode_seq(values, arbitration_id) -> bytes``, or an encoder for one id.

        With ``arbitration_id`` and ``order`` (field indices): ``encode(*values in that order) -> bytearray``
        for that one id: the frame's own fresh buffer,
        packed in place (python-can's ``Message.data`` type, so the sender need not copy it).
        """
        ns = {
            "_pack": self._struct.pack,
            "_pack_into": self._struct.pack_into,
            "_ID": _ID_STATE,
            "_id_state": _id_state,
        }
        fixed = order is not None
        if fixed:
            lines = [f"def encode({', '.join(f'v{i}' for i in order)}):"]
        else:
            lines = ["def encode_seq(values, arbitration_id):"]
            if self.fields:
                lines.append(f"    {''.join(f'v{i}, ' for i in range(len(self.fields)))}= values")
        for i, f in enumerate(self.fields):
            if f.is_float:
                continue  # packed as it is ('f' / 'd'), or its IEEE bits below
            if f.reserved:  # NaN: the reserved "not available" pattern
                nan = f"r{i} = {min(f.reserved)}"
            else:
                ns[f"E{i}"] = ValueError(f"{self.name}.{f.name}: NaN and no Invalid pattern")
                nan = f"raise E{i}"
            lo, hi = f.raw_min, f.raw_max
            # nearest, halves away from zero; saturated inside the reserved patterns. A NaN fails both comparisons of
            # the two branches (a range starting at 0 or above needs no sign test past the saturation at lo).
            lines.append(f"    r = {_to_raw(f'v{i}', f)}")
            if lo >= 0:
                lines += [
                    f"    if r > {lo}:",
                    f"        r{i} = {hi} if r >= {hi} else int(r + 0.5)",
                    f"    elif r <= {lo}:",
                    f"        r{i} = {lo}",
                ]
            else:
                negative = f"{lo} if r <= {lo} else " + (f"{hi} if r >= {hi} else " if hi < 0 else "")
                lines += [
                    "    if r >= 0:",
                    f"        r{i} = {hi} if r >= {hi} else int(r + 0.5)",
                    "    elif r < 0:",
                    f"        r{i} = {negative}-int(0.5 - r)",
                ]
            lines += ["    else:", f"        {nan}"]
        args = []
        for g, (b0, b1, members, shifts, kind) in enumerate(self._groups):
            if kind == "direct":
                i = members[0]
                args.append(f"v{i}" if self.fields[i].is_float else f"r{i}")
                continue
            terms = []
            for i in members:
                f = self.fields[i]
                if f.is_float:
                    ns["_f2u" if f.length == 32 else "_d2u"] = _float_bits if f.length == 32 else _double_bits
                    src = f"_f2u(v{i})" if f.length == 32 else f"_d2u(v{i})"
                elif 0 <= f.raw_min and f.raw_max < 1 << f.length:
                    src = f"r{i}"  # saturated into [raw_min, raw_max]: already its own bits, no mask
                else:
                    src = f"(r{i} & {(1 << f.length) - 1})"  # a negative raw value: two's complement bits
                terms.append(f"{src} << {shifts[i]}" if shifts[i] else src)
            lines.append(f"    g{g} = {' | '.join(terms)}")
            k = b1 - b0 + 1
            if kind == "le":
                off = 0
                pieces = _split(k)
                for size in pieces:
                    mask = (1 << (8 * size)) - 1
                    if len(pieces) == 1:
                        args.append(f"g{g}")  # one piece: the group's bits fill it exactly
                    else:
                        args.append(f"(g{g} >> {8 * off}) & {mask}" if off else f"g{g} & {mask}")
                    off += size
            else:
                args.extend(f"(g{g} >> {8 * (k - 1 - j)}) & 255" for j in range(k))
        if self.checksum_bits is not None:  # each packed value by name: the checksum reads them too
            for j, a in enumerate(args):
                if not a.isidentifier():
                    lines.append(f"    a{j} = {a}")
                    args[j] = f"a{j}"
        if fixed:
            lines += [f"    payload = bytearray({self.length})", f"    _pack_into(payload, 0, {', '.join(args)})"]
            if self.checksum_bits is not None:
                lines.append(f"    payload[{self.length - 1}] = {self._crc_value(args, 'payload', ns, arbitration_id)}")
            lines.append("    return payload")
        else:
            lines.append(f"    payload = _pack({', '.join(args)})")
            if self.checksum_bits is None:
                lines.append("    return payload")
            else:
                lines += self._crc_state("    ")
                lines.append(f"    return payload + _BYTE[{self._crc_value(args, 'payload', ns)}]")
                ns["_BYTE"] = tuple(bytes((i,)) for i in range(256))
        exec("\n".join(lines), ns)
        return ns["encode" if fixed else "encode_seq"]

    def encoder(self, arbitration_id: int, order: tuple[str, ...] | None = None):
        """Compile this layout's encoder for one arbitration id, like ``encode_seq``.

        Parameters
        ----------
        arbitration_id : int
            The frame's id (the checksum covers it: its CRC state becomes a constant of the code).
        order : tuple of str, optional
            Signal names in the order the encoder takes them (default ``signal_names``).

        Returns
        -------
        callable
            ``encode(*values) -> bytearray``: the frame's data in a new buffer, the same bytes as
            ``encode_seq(values in signal order, arbitration_id)``.
        """
        names = self.signal_names if order is None else tuple(order)
        if sorted(names) != sorted(self.signal_names):
            raise InputError(f"{self.name}: order {names} must name each of {self.signal_names} once")
        return self._compile_encoder(arbitration_id, tuple(self.signal_names.index(n) for n in names))

    def decoder(self, arbitration_id: int):
        """Compile this layout's decoder for one arbitration id, like ``decode_seq``.

        Parameters
        ----------
        arbitration_id : int
            The frame's id (its CRC state becomes a constant of the code).

        Returns
        -------
        callable
            ``decode(data) -> list`` of physical values in ``signal_names`` order: the same values, and the
            same :class:`FrameError`, as ``decode_seq(data, arbitration_id)``.
        """
        return self._compile_decoder(arbitration_id)

    def _compile_decoder(self, arbitration_id: int | None = None):
        ns = {
            "FrameError": FrameError,
            "_unpack": self._struct.unpack_from,
            "_u2f": _bits_float,
            "_u2d": _bits_double,
            "isfinite": math.isfinite,
            "_ID": _ID_STATE,
            "_id_state": _id_state,
        }
        lines = [
            "def decode_seq(data):" if arbitration_id is not None else "def decode_seq(data, arbitration_id):",
            f"    if len(data) != {self.length}:",
            f"        raise FrameError('dlc', f'{self.name} needs {self.length} bytes, got {{len(data)}}')",
        ]
        names = [f"p{i}" for i in range(len(self._items))]
        if names:
            lines.append(f"    {', '.join(names)}{',' if len(names) == 1 else ''} = _unpack(data)")
        if self.checksum_bits is not None:
            if arbitration_id is None:
                lines += self._crc_state("    ")
            crc = self._crc_value(names, "data", ns, arbitration_id, packed=False)
            lines += [
                f"    if data[{self.length - 1}] != {crc}:",
                f"        raise FrameError('checksum', {self.name!r})",
            ]
        # the struct items back into per-group values
        raw_of: dict[int, str] = {}
        item = 0
        for g, (b0, b1, members, shifts, kind) in enumerate(self._groups):
            k = b1 - b0 + 1
            if kind == "direct":
                raw_of[members[0]] = f"p{item}"
                item += 1
                continue
            if kind == "le":
                terms, off = [], 0
                for size in _split(k):
                    terms.append(f"p{item} << {8 * off}" if off else f"p{item}")
                    item += 1
                    off += size
            else:
                terms = [f"p{item + j} << {8 * (k - 1 - j)}" if k - 1 - j else f"p{item + j}" for j in range(k)]
                item += k
            lines.append(f"    g{g} = {' | '.join(terms)}")
            for i in members:
                f = self.fields[i]
                shift = f"(g{g} >> {shifts[i]})" if shifts[i] else f"g{g}"
                raw_of[i] = f"{shift} & {(1 << f.length) - 1}"
        direct = {g[2][0] for g in self._groups if g[4] == "direct"}
        for i, f in enumerate(self.fields):
            bad = f"        raise FrameError('invalid', f'{self.name}.{f.name} raw {{r}}')"
            if f.is_float:
                if i in direct:
                    lines.append(f"    o{i} = r = {raw_of[i]}")
                else:
                    lines.append(f"    r = {raw_of[i]}")
                    lines.append(f"    o{i} = {'_u2f' if f.length == 32 else '_u2d'}(r)")
                lines += [f"    if not isfinite(o{i}):", bad]
                continue
            lines.append(f"    r = {raw_of[i]}")
            if f.signed and i not in direct:
                lines += [f"    if r & {1 << (f.length - 1)}:", f"        r -= {1 << f.length}"]
            if len(f.reserved) == 1:  # one reserved pattern: a comparison instead of a set look-up
                lines += [f"    if r == {next(iter(f.reserved))}:", bad]
            elif f.reserved:
                ns[f"R{i}"] = f.reserved
                lines += [f"    if r in R{i}:", bad]
            if f.allowed is not None:
                ns[f"A{i}"] = f.allowed
                lines += [f"    if r not in A{i}:", bad]
            lines.append(f"    o{i} = {_to_physical('r', f)}")
        lines.append(f"    return [{', '.join(f'o{i}' for i in range(len(self.fields)))}]")
        exec("\n".join(lines), ns)
        return ns["decode_seq"]

    def index(self, name: str) -> int:
        """Position of signal ``name`` in ``signal_names`` (for ``encode_seq`` / ``decode_seq``)."""
        return self.signal_names.index(name)

    def resolution(self, name: str) -> float:
        """Physical value of one raw step of signal ``name`` (its DBC scale), in the signal's unit."""
        return abs(next(f for f in self.fields if f.name == name).scale)

    def physical_range(self, name: str) -> tuple[float, float]:
        """Smallest and largest physical value the encoder can produce for signal ``name``."""
        f = next(f for f in self.fields if f.name == name)
        return f.raw_min * f.scale + f.offset, f.raw_max * f.scale + f.offset


def default_dbc_path() -> Path:
    """Return the path of the shipped DBC, ``robots/hipknee_exo/exoctrl.dbc``."""
    from exoctrl.robots import ROOT  # the robot assets (robots/ in a checkout, exoctrl/robots/ when installed)

    return ROOT / "hipknee_exo" / "exoctrl.dbc"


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
                    raise InputError(
                        f"{self.path}: message {msg.name}: id or layout differs from the other {kind} messages"
                    )
            else:
                self.layouts[kind], self.bases[kind] = layout, base
        missing = set(KINDS) - set(self.layouts) - OPTIONAL_KINDS
        if missing:
            raise InputError(f"{self.path}: missing message kinds {sorted(missing)}")
        for kind, order in SIGNAL_ORDER.items():
            if kind in self.layouts and self.layouts[kind].signal_names != order:
                raise InputError(
                    f"{self.path}: {kind} signals must be {order} (in this order), "
                    f"got {self.layouts[kind].signal_names}"
                )

    def has(self, kind: str) -> bool:
        """Whether the DBC defines message kind ``kind``."""
        return kind in self.layouts

    def frame_id(self, kind: str, node: int = 0) -> int:
        """Return the arbitration id of message ``kind`` for ``node`` (fixed-id kinds ignore the node)."""
        return self.bases[kind] + (0 if kind in FIXED_ID_KINDS else node)

    def classify(self, arbitration_id: int) -> tuple[str, int] | None:
        """(kind, node) of an id of this message set, or None."""
        for kind in FIXED_ID_KINDS:
            if arbitration_id == self.bases.get(kind):
                return kind, 0
        for kind, base in self.bases.items():
            node = arbitration_id - base
            if kind not in FIXED_ID_KINDS and 0 <= node <= MAX_NODE_ID and (node > 0 or kind == "Heartbeat"):
                return kind, node
        return None

    def cantools_message(self, kind: str, node: int):
        """Return the cantools message describing ``kind`` (for tools and cross-checks)."""
        return self.db.get_message_by_name(kind if kind in FIXED_ID_KINDS else f"{kind}_{node}")


#: Signal order the per-tick code relies on (``encode_seq`` / ``decode_seq``), checked when a DBC is loaded.
SIGNAL_ORDER = {
    "Command": ("Mode", "ClearFault", "Counter", "Velocity", "Damping", "TorqueFF"),
    "Feedback": (
        "Position",
        "Velocity",
        "Torque",
        "Temperature",
        "FaultWatchdog",
        "FaultEStop",
        "Rejected",
        "Clamped",
        "Counter",
    ),
    "Parameter": ("Index", "Counter", "Value"),
    "Heartbeat": ("State", "Counter"),
    "EStop": ("Source", "Reason"),
    "FootSwitch": ("ContactLeft", "ContactRight", "Counter"),
}


def _layout_key(layout: FrameLayout) -> tuple:
    return layout.length, layout.checksum_bits, layout.fields


@cache
def default_message_set() -> MessageSet:
    """Return the message set of the shipped DBC (loaded once)."""
    return MessageSet()


def velocity_tolerance(messages: MessageSet) -> float:
    """Half the Velocity steps of the Command and the Feedback frames, rad/s (``AssistConfig.velocity_tolerance``).

    The host computes a velocity error from the fed-back velocity, rounded to the Feedback step; the drive applies
    its command, rounded to the Command step, against the velocity it measures: by quantisation alone the two
    errors differ by up to half of each step.
    """
    command, feedback = messages.layouts["Command"], messages.layouts["Feedback"]
    return 0.5 * (command.resolution("Velocity") + feedback.resolution("Velocity"))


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

    @property
    def stale_after(self) -> float | None:
        """Silence (s) after which the stream resynchronises; None: never."""
        return self._stale_after

    @stale_after.setter
    def stale_after(self, value: float | None) -> None:
        self._stale_after = value
        # 1 ns slack: on a simulated clock t = k dt, a gap of exactly stale_after is not stale
        self._stale_gap = math.inf if value is None else value + 1e-9

    def check(self, counter: int, now: float) -> tuple[str, int]:
        """Judge a frame's rolling ``counter`` received at ``now`` (s); return (verdict, frames lost) (class doc)."""
        if self.previous is None or now - self.t_previous > self._stale_gap:
            self.previous, self.t_previous = counter, now
            return ("ok" if self._stale_after is None else "resync"), 0
        step = (counter - self.previous) % self.modulo
        if step == 0:
            return "duplicated", 0
        if step >= self.modulo - self.late_window:
            return "late", 0
        self.previous, self.t_previous = counter, now
        return "ok", step - 1
