"""What the sub-commands share: exit statuses and the parsing of time options."""

from __future__ import annotations

from pulsectl.errors import OptionError, QuantityError
from pulsectl.units import parse_quantity

#: Exit status of an expected error (bad input, missing file).
EXIT_ERROR = 2
#: Exit status after Ctrl-C or SIGTERM, as a shell reports SIGINT.
EXIT_INTERRUPTED = 130


def time_option(flag: str, text: str | None) -> float | None:
    """The seconds of a time option such as ``--until 2h``; a one-line :class:`OptionError` naming the flag.

    >>> time_option("--until", "10min")
    600.0
    >>> time_option("--until", "0 s")
    Traceback (most recent call last):
    ...
    pulsectl.errors.OptionError: --until must be > 0 s, got "0 s"
    """
    if text is None:
        return None
    try:
        seconds = parse_quantity(text, "time")
    except QuantityError as exc:
        raise OptionError(f"{flag} {exc.reason}") from exc
    if not seconds > 0.0:
        raise OptionError(f'{flag} must be > 0 s, got "{text}"')
    return seconds
