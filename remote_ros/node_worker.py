"""Hand frames from the executor thread to one worker thread without ever queueing them.

The executor's image callback puts each message into a `LatestSlot`; the worker takes whatever
is newest when it is free. A message that is replaced before the worker took it is dropped and
counted by the caller (``put`` says so), so the backlog is at most one message however slow the
worker is. ``poke`` wakes the worker without a message (a keyframe pair in flight is done).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

Item = TypeVar("Item")
_LOG = logging.getLogger(__name__)


class LatestSlot(Generic[Item]):
    """A single-slot mailbox: ``put`` replaces, ``take`` waits for an item, a ``poke`` or
    ``close``."""

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._item: Item | None = None
        self._poked = False
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def put(self, item: Item) -> bool:
        """Store ``item``; True when it replaced an item the worker had not taken (a drop)."""
        with self._condition:
            replaced = self._item is not None
            self._item = item
            self._condition.notify()
            return replaced

    def poke(self) -> None:
        """Make the waiting (or the next) ``take`` return, with no item if none is there."""
        with self._condition:
            self._poked = True
            self._condition.notify()

    def take(self) -> Item | None:
        """The newest item, waiting until there is one or a ``poke``; None after a poke with no
        item, and once the slot is closed (see ``closed``)."""
        with self._condition:
            while self._item is None and not self._poked and not self._closed:
                self._condition.wait()
            self._poked = False
            if self._closed:
                return None
            item, self._item = self._item, None
            return item

    def close(self) -> None:
        """Wake the worker and make every later ``take`` return None."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()


class SlotWorker(Generic[Item]):
    """One thread that calls ``handle(item)`` for each item it takes from ``slot``, and
    ``handle(None)`` after a poke that brought none.

    An exception from ``handle`` never ends the thread: it goes to ``on_error`` (default: logged
    with its traceback) and the next item is taken.
    """

    def __init__(
        self,
        slot: LatestSlot[Item],
        handle: Callable[[Item | None], None],
        name: str,
        on_error: Callable[[Exception], None] | None = None,
    ) -> None:
        self._slot = slot
        self._handle = handle
        self._on_error = on_error or _log_error
        self.errors = 0
        """Exceptions ``handle`` raised so far."""
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close the slot and wait (at most ``timeout_s``) for the frame in progress."""
        self._slot.close()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            item = self._slot.take()
            if self._slot.closed:
                return
            try:
                self._handle(item)
            except Exception as exc:
                self.errors += 1
                try:
                    self._on_error(exc)
                except Exception:  # the reporter failed too: the thread still goes on
                    _LOG.exception("SlotWorker: on_error raised while reporting %r", exc)

    @property
    def alive(self) -> bool:
        """True while the thread runs (until `stop`)."""
        return self._thread.is_alive()


def _log_error(exc: Exception) -> None:
    _LOG.error("SlotWorker: handle raised %s: %s", type(exc).__name__, exc, exc_info=exc)
