"""Errors that the CLI turns into one clear line and a non-zero exit."""


_CONTROL = {i: "?" for i in [*range(0, 32), 127] if i != 9}
_CONTROL.update({10: " ", 13: " "})


def one_line(message) -> str:
    """message on one line of printable text: newlines become spaces, other control characters
    (a terminal escape in a tensor name, say) '?'."""
    return str(message).translate(_CONTROL).strip()


class DDNDError(Exception):
    """A user-facing failure: bad input, a failed check, a model that does not fit.

    The message is one line saying what went wrong, where, and what to do.
    ``exit_code`` is the process exit status the CLI uses (2 by default; 3 when a
    model does not fit its target; 4 when a verification threshold fails).
    """

    exit_code = 2

    def __init__(self, message: str, exit_code: int | None = None):
        super().__init__(one_line(message))
        if exit_code is not None:
            self.exit_code = exit_code


class DoesNotFit(DDNDError):
    """The network does not fit the target's memory."""

    exit_code = 3


class CheckFailed(DDNDError):
    """A parity or accuracy check failed its threshold."""

    exit_code = 4
