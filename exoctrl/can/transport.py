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
        for lst in self.listeners:
            if hasattr(lst, "set_time"):
                lst.set_time(t)
        n = 0
        recv = self.bus.recv
        while (msg := recv(timeout=0)) is not None:
            n += 1
            for lst in self.listeners:
                lst.on_message_received(msg)
        return n


class BusLog:
    """Every frame on the bus into a python-can log file (``.asc`` or ``.blf``, chosen by suffix).

    It opens its own bus instance with the same configuration, which on ``virtual`` and ``socketcan``
    receives every frame sent by the other instances on the channel (host and drives alike). Call
    ``poll(t)`` each tick in synchronous mode, or ``start()`` for a notifier thread. The file is written
    beside ``path`` under a temporary name and renamed onto ``path`` by ``close()`` (or the context
    manager), so a reader never sees a half-written log; call ``close()`` in a ``finally`` to keep what an
    interrupted run logged.
    """

    def __init__(self, bus_config: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".asc", ".blf"):
            raise InputError(f"{self.path}: CAN log must end in .asc or .blf")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._partial = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.bus = open_bus(bus_config)
        self.writer = can.Logger(str(self._partial))
        self._dispatch = SyncDispatcher(self.bus, [self.writer])
        self._notifier: can.Notifier | None = None

    def poll(self, t: float) -> int:
        return self._dispatch.poll(t)

    def start(self) -> None:
        self._notifier = can.Notifier(self.bus, [self.writer])

    def close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
        else:
            self.poll(0.0)
        self.writer.stop()
        self.bus.shutdown()
        os.replace(self._partial, self.path)

    def __enter__(self) -> BusLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
