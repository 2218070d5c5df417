"""How a driver (a script that starts processes: ``scripts/run``, ``scripts/reproduce``, the
bench) ends on SIGINT or SIGTERM: through its ``finally`` blocks, which stop what it started."""

from __future__ import annotations

import signal
import threading


class SignalEnd:
    """The first SIGINT raises KeyboardInterrupt, the first SIGTERM SystemExit(128 + its
    number); later ones are ignored, so that they cannot cut the stopping short.

    The exception raised inside a call of a C extension (the ROS client library taking a
    message) can come out of it as another one (pybind11's RuntimeError "Unable to convert
    call argument"): ``signum`` (the signal that came, None: none) tells the driver that a
    signal ended it, whatever it caught.

    ``install()`` sets the handlers for good; ``with SignalEnd() as ending:`` sets them for
    the block and puts the earlier ones back after it (a driver called in a process that
    goes on, a test's); outside the main thread, where Python cannot set handlers, the
    block leaves them alone."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._earlier: dict = {}

    def install(self) -> SignalEnd:
        for number in self.SIGNALS:
            signal.signal(number, self._on_signal)
        return self

    def __enter__(self) -> SignalEnd:
        if threading.current_thread() is threading.main_thread():
            self._earlier = {number: signal.getsignal(number) for number in self.SIGNALS}
            self.install()
        return self

    def __exit__(self, *exc) -> None:
        for number, handler in self._earlier.items():
            signal.signal(number, handler)
        self._earlier = {}

    @property
    def status(self) -> int:
        """The exit status for the signal that came: 128 + its number."""
        return 128 + self.signum

    @property
    def name(self) -> str:
        """The signal's name (SIGINT, SIGTERM)."""
        return signal.Signals(self.signum).name

    def _on_signal(self, signum: int, frame) -> None:
        for number in self.SIGNALS:
            signal.signal(number, signal.SIG_IGN)
        self.signum = signum
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)
