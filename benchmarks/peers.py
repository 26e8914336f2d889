"""The baselines a user would write instead of the event-driven plant, for the benchmarks to beat.

Both run rig A's timer schedule (t_op on, t_idle off, the drive ramping at its rates) on the
project's own flow tables (:meth:`plant_model.flows.FlowModel.flows_at`: ṁ_I(f) of the gap,
ṁ_II of the outlet), with the plant's regimes: the volume below the gap fills at ṁ_I − ṁ_II,
is throttled at Ψ = 1 (in = out = ṁ_II), passes the gap's flow straight through while empty
(ṁ_I <= ṁ_II), and the gap stops when the silo is empty. Neither is the project's oracle
(:mod:`plant_model.fixed_step` is): they are what a competent user writes in an afternoon.

- :func:`plain_loop`: forward Euler at a fixed step, written directly (one Python loop, no
  per-step controller object);
- :func:`solve_ivp_peer`: :func:`scipy.integrate.solve_ivp` phase by phase (each constant
  frequency or linear ramp one call), with events for the volume filling (Ψ = 1), emptying,
  the silo emptying, the gap's opening on a ramp (its flow has a kink there) and the gap's flow
  crossing the outlet's (the regime changes). Ψ between events is monotone, so the peak is
  read at the ends of the solver's pieces; Ψ_max as an event of its own broke scipy's root
  bracketing where the Eq. 33 timer lands on Ψ_max exactly at the end of t_op (rig A, 0 s ramps:
  "f(a) and f(b) must have different signs"), so it is none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from plant_model.flows import flow_model_of
from plant_model.plant import PlantConfig


@dataclass(frozen=True)
class PeerResult:
    """What the benchmarks compare: silo-empty time, when all is discharged, peak Ψ, the work done."""

    silo_empty_time_s: float
    empty_time_s: float
    max_psi: float
    discharged_kg: float
    calls: int  # right-hand side evaluations (solve_ivp) or steps (the loop)


def _schedule(config: PlantConfig, t_op_s: float, t_idle_s: float, until_s: float):
    """The drive's frequency law as pieces (t0, t1, f0, rate): on at k·P, off at k·P + t_op, ramping."""
    drive = config.drive
    f_run = drive.frequency_hz
    up = f_run / drive.ramp_up_s if drive.ramp_up_s > 0 else math.inf
    down = f_run / drive.ramp_down_s if drive.ramp_down_s > 0 else math.inf
    pieces, t, f, k = [], 0.0, 0.0, 0
    while t < until_s:
        for target, rate, length in ((f_run, up, t_op_s), (0.0, down, t_idle_s)):
            end = t + length
            if math.isinf(rate):
                f = target
            else:
                ramp = min(abs(target - f) / rate, length)
                if ramp > 0:
                    sign = 1.0 if target > f else -1.0
                    pieces.append((t, t + ramp, f, sign * rate))
                    f = f + sign * rate * ramp
                t = t + ramp
            if end > t:
                pieces.append((t, end, f, 0.0))
            t = end
        k += 1
    return pieces


def solve_ivp_peer(
    config: PlantConfig, t_op_s: float, t_idle_s: float, *, rtol: float = 1e-10, method: str = "RK45"
) -> PeerResult:
    """The run by :func:`scipy.integrate.solve_ivp` with events, phase by phase (see the module)."""
    flows = flow_model_of(config)
    capacity = flows.capacity_kg
    q_out_nominal = flows.flows_at(config.drive.frequency_hz)[1]
    f_open = flows.gap_open_hz
    state = np.array([config.fill_mass_kg, 0.0, 0.0])  # silo, volume below the gap, discharged
    silo_empty = math.nan
    max_psi = 0.0
    calls = 0
    horizon = 20.0 * config.fill_mass_kg / q_out_nominal
    for t0, t1, f0, rate in _schedule(config, t_op_s, t_idle_s, horizon):
        t = t0
        while t1 - t > 1e-12 * t1:  # a piece shorter than the clock's resolution: none (LSODA refuses it)
            f_at = f0 + rate * (t - t0)
            q_in0 = flows.flows_at(f_at)[0] if state[0] > 0 else 0.0
            full = state[1] >= capacity * (1 - 1e-12) and q_in0 >= q_out_nominal
            empty = state[1] <= capacity * 1e-12 and q_in0 <= q_out_nominal

            def rhs(tt, y, t0=t0, f0=f0, rate=rate, full=full, empty=empty):
                nonlocal calls
                calls += 1
                q_in = flows.flows_at(max(f0 + rate * (tt - t0), 0.0))[0] if y[0] > 0 else 0.0
                q_out = q_out_nominal
                if full:
                    q_in = q_out = min(q_in, q_out)
                elif empty:
                    q_out = q_in = min(q_in, q_out)
                return [-q_in, q_in - q_out, q_out]

            def filled(tt, y):
                return y[1] - capacity

            def drained(tt, y):
                return y[1]

            def silo_out(tt, y):
                return y[0]

            def opening(tt, y, t0=t0, f0=f0, rate=rate):
                return f0 + rate * (tt - t0) - f_open

            def balance(tt, y, t0=t0, f0=f0, rate=rate):
                return flows.flows_at(max(f0 + rate * (tt - t0), 0.0))[0] - q_out_nominal

            filled.terminal = drained.terminal = silo_out.terminal = True
            filled.direction, drained.direction, silo_out.direction = 1, -1, -1
            opening.terminal = balance.terminal = True
            events = []
            if not full:
                events.append(filled)
            if not empty:
                events.append(drained)
            if state[0] > 0:
                events.append(silo_out)
            if rate != 0.0:  # the gap's flow rises with f: a crossing lies inside where the ends differ
                f_lo, f_hi = sorted((f_at, f0 + rate * (t1 - t0)))
                if f_lo < f_open < f_hi:
                    events.append(opening)
                ends = [flows.flows_at(max(x, 0.0))[0] - q_out_nominal for x in (f_lo, f_hi)]
                if ends[0] < 0.0 < ends[1]:
                    events.append(balance)
            sol = solve_ivp(rhs, (t, t1), state, method=method, rtol=rtol, atol=1e-9, events=events)
            if sol.status == -1:
                raise RuntimeError(f"solve_ivp ({method}) failed at t = {t!r} s: {sol.message}")
            state = sol.y[:, -1].copy()
            state[1] = min(max(state[1], 0.0), capacity)
            state[0] = max(state[0], 0.0)
            max_psi = max(max_psi, float(np.max(sol.y[1])) / capacity)
            t_next = float(sol.t[-1])
            if sol.status == 1:  # a terminal event: the regime changes, the phase goes on
                hit = [i for i, te in enumerate(sol.t_events) if len(te) and events[i].terminal]
                if any(events[i] is silo_out for i in hit):
                    silo_empty = t_next
                    state[0] = 0.0
                if any(events[i] is filled for i in hit):
                    state[1] = capacity
                if any(events[i] is drained for i in hit):
                    state[1] = 0.0
                t_next = max(t_next, math.nextafter(t, math.inf))
            t = t_next
            if state[0] <= 0 and state[1] <= 0:
                return PeerResult(silo_empty, t, max_psi, float(state[2]), calls)
    return PeerResult(silo_empty, math.nan, max_psi, float(state[2]), calls)


def plain_loop(config: PlantConfig, t_op_s: float, t_idle_s: float, *, dt_s: float = 1e-3) -> PeerResult:
    """Forward Euler at ``dt_s``, written directly (see the module)."""
    flows = flow_model_of(config)
    capacity = flows.capacity_kg
    drive = config.drive
    f_run = drive.frequency_hz
    up = f_run / drive.ramp_up_s * dt_s if drive.ramp_up_s > 0 else math.inf
    down = f_run / drive.ramp_down_s * dt_s if drive.ramp_down_s > 0 else math.inf
    q_out_nominal = flows.flows_at(f_run)[1]
    period = t_op_s + t_idle_s
    silo, hopper, out = config.fill_mass_kg, 0.0, 0.0
    f = 0.0
    silo_empty = math.nan
    max_psi = 0.0
    steps = 0
    t = 0.0
    flows_at = flows.flows_at
    q_run = flows_at(f_run)[0]
    while silo > 0.0 or hopper > 0.0:
        on = (t % period) < t_op_s
        f = min(f + up, f_run) if on else max(f - down, 0.0)
        q_in = (q_run if f == f_run else flows_at(f)[0] if f > 0.0 else 0.0) if silo > 0.0 else 0.0
        q_in = min(q_in * dt_s, silo)
        q_out = min(q_out_nominal * dt_s, hopper + q_in)
        hopper += q_in - q_out
        if hopper > capacity:  # throttled: the gap passes what the volume has room for
            q_in -= hopper - capacity
            hopper = capacity
        silo -= q_in
        out += q_out
        if silo <= 0.0 and math.isnan(silo_empty):
            silo_empty = t + dt_s
        max_psi = max(max_psi, hopper / capacity)
        steps += 1
        t = steps * dt_s
    return PeerResult(silo_empty, t, max_psi, out, steps)
