"""The calibration's one error: bad ``--fit``, ``--data`` or a fit that cannot go on."""

from __future__ import annotations

from pulsectl.errors import PulsectlError, one_line


class CalibrationError(PulsectlError, ValueError):
    """Bad ``--fit``, ``--data`` or a fit that cannot go on; one line naming the file or option."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


__all__ = ["CalibrationError"]
