"""Thin layer over python-can: open a bus from its own configuration terms, dispatch frames to listeners
either in real time (``can.Notifier``) or synchronously on a simulated clock, and log every frame.

Two ways to run the same listener objects (:class:`~exoctrl.can.host.JointBus`, the drive nodes of
``sim.drives``, ``can.Logger``):

- real time: ``can.Notifier(bus, listeners)`` calls ``on_message_received`` from its thread;
- simulation: :class:`SyncDispatcher` ``poll(t)`` drains ``bus.recv(timeout=0)`` and calls the listeners
  in the caller's thread, with ``t`` as the receive time, so a run is reproducible for a seed.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import can
import numpy as np

from exoctrl.errors import InputError


def open_bus(config: Mapping[str, Any]) -> can.BusABC:
    """``can.Bus(**config)``; a bad interface or channel becomes an :class:`InputError` naming it."""
    config = dict(config)
    if "interface" not in config:
        raise InputError("can.bus: 'interface' is required (python-can's term, e.g. 'virtual', 'socketcan')")
    try:
        return can.Bus(**config)
    except (can.CanInterfaceNotImplementedError, can.CanInitializationError, ImportError, OSError, TypeError,
            ValueError) as exc:
        raise InputError(f"can.bus: cannot open interface {config.get('interface')!r} channel "
                         f"{config.get('channel')!r}: {exc}") from exc


class ClockedListener(can.Listener):
    """A listener that knows the receive time of the frame it is handed: ``now()`` is the simulated
    time in synchronous mode and the ``clock`` callable (default ``time.time``) in real time."""

    def __init__(self, clock: Callable[[], float] | None = None) -> None:
        self._clock = clock or time.time
        self._sync_time: float | None = None

    def now(self) -> float:
        return self._sync_time if self._sync_time is not None else self._clock()

    def set_time(self, t: float) -> None:
        """Synchronous mode: frames handed over from now on were received at ``t``."""
        self._sync_time = t


class SyncDispatcher:
    """Deterministic reception: ``poll(t)`` hands every frame waiting on ``bus`` to each listener, in
    arrival order, with receive time ``t`` (listeners with a ``set_time`` method are told ``t`` first).
    Returns the number of frames."""

    def __init__(self, bus: can.BusABC, listeners: Iterable[can.Listener]) -> None:
        self.bus = bus
        self.listeners = list(listeners)

    def poll(self, t: float) -> int:
        listeners = self.listeners
        for lst in listeners:
            if hasattr(lst, "set_time"):
                lst.set_time(t)
        n = 0
        recv = self.bus.recv
        if len(listeners) == 1:  # the usual case: one node array or one host per bus
            handle = listeners[0].on_message_received
            while (msg := recv(timeout=0)) is not None:
                n += 1
                handle(msg)
            return n
        while (msg := recv(timeout=0)) is not None:
            n += 1
            for lst in listeners:
                lst.on_message_received(msg)
        return n


#: Frames per chunk of a :class:`BusLog` (about 7 s of the 1 kHz traffic; 4.9 MB of arrays).
LOG_CHUNK = 1 << 16

# flag bits of a recorded frame
_EXT, _RTR, _ERR, _FD, _BRS, _ESI, _RX = 1, 2, 4, 8, 16, 32, 64


class BusLog:
    """Every frame on the bus into a python-can log file (``.asc`` or ``.blf``, chosen by suffix), off the
    hot path.

    It opens its own bus instance with the same configuration, which on ``exoctrl-sim``, ``virtual`` and
    ``socketcan`` receives every frame sent by the other instances on the channel (host and drives alike).
    ``poll(t)`` (each tick, synchronous mode) or a notifier thread (``start()``) only appends each frame's
    fields to preallocated arrays (``LOG_CHUNK`` frames); when a chunk is full, and at ``close()``, the
    chunk is written with python-can's own writer (``can.Logger``: ``ASCWriter`` / ``BLFWriter``), one
    :class:`can.Message` per frame rebuilt from the arrays, so the file holds exactly what writing frame
    by frame would have written. The file is written beside ``path`` under a temporary name and renamed
    onto ``path`` by ``close()`` (or the context manager), so a reader never sees a half-written log;
    call ``close()`` in a ``finally`` to keep what an interrupted run logged.
    """

    def __init__(self, bus_config: Mapping[str, Any], path: str | os.PathLike[str], chunk: int = LOG_CHUNK) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".asc", ".blf"):
            raise InputError(f"{self.path}: CAN log must end in .asc or .blf")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._partial = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.bus = open_bus(bus_config)
        self.writer = can.Logger(str(self._partial))
        self._notifier: can.Notifier | None = None
        self.chunk = int(chunk)
        self._ts = np.empty(self.chunk)
        self._id = np.empty(self.chunk, dtype=np.uint32)
        self._flags = np.empty(self.chunk, dtype=np.uint8)
        self._dlc = np.empty(self.chunk, dtype=np.uint8)
        self._data = np.zeros((self.chunk, 64), dtype=np.uint8)
        self._len = np.empty(self.chunk, dtype=np.uint8)  # bytes of data (a remote frame has a DLC, no data)
        self._mv = memoryview(self._data).cast("B")
        self._n = 0
        self._channel: Any = None
        self.frames = 0  # frames logged so far
        self._closed = False

    def poll(self, t: float) -> int:
        """Record every frame waiting on the log's bus (``t`` is not used: frames keep their timestamps)."""
        recv = self.bus.recv
        record = self._record
        n = 0
        while (msg := recv(timeout=0)) is not None:
            record(msg)
            n += 1
        return n

    def _record(self, msg: can.Message) -> None:
        i = self._n
        if i == self.chunk:
            self._flush()
            i = 0
        self._ts[i] = msg.timestamp
        self._id[i] = msg.arbitration_id
        self._flags[i] = (msg.is_extended_id | msg.is_remote_frame << 1 | msg.is_error_frame << 2 | msg.is_fd << 3
                          | msg.bitrate_switch << 4 | msg.error_state_indicator << 5 | msg.is_rx << 6)
        self._dlc[i] = msg.dlc
        data = msg.data
        k = len(data)
        self._len[i] = k
        if k:
            o = i << 6
            self._mv[o:o + k] = data
        if self._channel is None:
            self._channel = msg.channel
        self._n = i + 1
        self.frames += 1

    on_message_received = _record  # as a listener of a notifier thread

    def _flush(self) -> None:
        """Write the recorded chunk with python-can's writer and start a new one."""
        n = self._n
        self._n = 0
        if n == 0:
            return
        write = self.writer.on_message_received
        channel = self._channel
        data = self._data
        for i, (ts, aid, flags, dlc, k) in enumerate(zip(self._ts[:n].tolist(), self._id[:n].tolist(),
                                                        self._flags[:n].tolist(), self._dlc[:n].tolist(),
                                                        self._len[:n].tolist())):
            write(can.Message(timestamp=ts, arbitration_id=aid, is_extended_id=bool(flags & _EXT),
                              is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR), channel=channel,
                              dlc=dlc, data=data[i, :k].tobytes() if k else None, is_fd=bool(flags & _FD),
                              is_rx=bool(flags & _RX), bitrate_switch=bool(flags & _BRS),
                              error_state_indicator=bool(flags & _ESI)))

    def start(self) -> None:
        self._notifier = can.Notifier(self.bus, [self])

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._notifier is not None:
            self._notifier.stop()
        else:
            self.poll(0.0)
        self._flush()
        self.writer.stop()
        self.bus.shutdown()
        os.replace(self._partial, self.path)

    def __enter__(self) -> BusLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
