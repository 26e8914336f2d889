"""Pulse controller and simulator for vibrating hoppers discharging cohesive powder (Tomas & Kache 2012)."""

__version__ = "0.1.0"
