"""Errors raised by the simulation package (controllers, loops, hooks)."""

import signal


class SimError(Exception):
    """Root of the sim package's errors; the message names the offending value and what was expected."""


class SimConfigError(SimError):
    """A configuration dataclass was built with invalid values (e.g. negative gains).

    Attributes:
        fields: the configuration fields the message is about (a command line maps them to its
            options), empty when not given.
    """

    def __init__(self, message: str, fields: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.fields = tuple(fields)


class SimInputError(SimError):
    """A function received an array of the wrong shape, a non-finite value or an inconsistent
    model/data pair."""


class RunTerminated(BaseException):
    """The process was asked to stop (SIGTERM, SIGHUP). Like KeyboardInterrupt it derives from
    BaseException, so no `except Exception` (a solver adapter's "numerical trouble is data")
    swallows it; the loop ends with status "terminated" and its hooks close their outputs.

    Attributes:
        signal_number: the signal received.
    """

    def __init__(self, signal_number: int) -> None:
        self.signal_number = int(signal_number)
        try:
            name = signal.Signals(signal_number).name
        except ValueError:
            name = f"signal {signal_number}"
        self.signal_name = name
        super().__init__(f"terminated by {name}")
