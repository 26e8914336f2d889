"""Errors of the physical model.

Every error of :mod:`plant_model` derives from :class:`ModelError`, which is also a
:class:`ValueError`, so callers may catch either.
"""

from __future__ import annotations


class ModelError(ValueError):
    """Base of the errors raised by :mod:`plant_model`."""


class NoArchFreeOutletError(ModelError):
    """Eq. 6 has a non-positive denominator: no outlet is wide enough to be arch-free.

    Happens when the flow factor is so large, or the friction angles such, that
    ``1 - sin φ_st·sin φ_i - (sin φ_st - sin φ_i)(2 ff - 1) <= 0``.
    """
