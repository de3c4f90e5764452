"""The vehicles' physics stepped in compiled code: the plant (kernel.eom_hybrid) and the
onboard PIDs (pid_kernel.pid) as one continuous system, classic fixed-step RK4.

Used by the compiled engine (sim/compiled_vehicles.py) and hwsim (hwsim/physics.py).
With ``hybrid`` set, cables go slack and jerk taut exactly as on the Drake engine
(model/hybrid.py), but the switching instants are found here: a step across which a
witness changes sign (a taut cable's tension reaching zero, a slack cable's |r_i| reaching
1) is bisected to within BISECT_S, the physics advanced to just past it, the switch made
(switches.switch), and the step's remainder flown on.
"""

import functools
from math import ceil

import numpy as np

from ..common import jit
from . import kernel, pid_kernel, switches

# The bisection stops when the switching instant is known to this, s.
BISECT_S = 1e-9


def _rates(x, integ, cmd, motors, taut, env, prm, pp, n, k_stab, dx, dinteg, tm, tension,
           work):
    """d/dt of plant and PIDs; motors (n, 0 or 1) gates each drone (0: disarmed)."""
    npos = 7 + 7 * n
    pid(x, cmd, integ, pp, n, 7 + 3 * n, npos + 6 + 3 * n, tm, dinteg)
    for k in range(4 * n):
        tm[k] = tm[k] * motors[k // 4]
    eom_hybrid(x, tm, taut, env, prm, n, True, k_stab, dx, tension, work)


def _rk4(x, integ, k1x, k1i, h, cmd, motors, taut, env, prm, pp, n, k_stab, kx, ki, yx, yi,
         tm, tension, work, out_x, out_i):
    """One RK4 step of size h from (x, integ), whose rates (k1x, k1i) are given."""
    size, m = len(x), len(integ)
    for j in range(size):
        kx[0, j] = k1x[j]
    for j in range(m):
        ki[0, j] = k1i[j]
    for s in range(1, 4):
        c = 0.5 * h if s < 3 else h
        for j in range(size):
            yx[j] = x[j] + c * kx[s - 1, j]
        for j in range(m):
            yi[j] = integ[j] + c * ki[s - 1, j]
        _rates(yx, yi, cmd, motors, taut, env, prm, pp, n, k_stab, kx[s], ki[s], tm,
               tension, work)
    for j in range(size):
        out_x[j] = x[j] + h / 6.0 * (kx[0, j] + 2.0 * kx[1, j] + 2.0 * kx[2, j] + kx[3, j])
    for j in range(m):
        out_i[j] = integ[j] + h / 6.0 * (ki[0, j] + 2.0 * ki[1, j] + 2.0 * ki[2, j] + ki[3, j])


def _fired(x, tension, taut, n):
    """True where a cable's mode must switch at state x (with its tensions)."""
    out = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if taut[i] > 0.5:
            out[i] = tension[i] <= 0.0
        else:
            # At its length with its ends separating (a cable just slackened sits at its
            # length too, its ends closing).
            rx, ry, rz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
            k = 13 + 7 * n + 3 * i
            out[i] = (rx * rx + ry * ry + rz * rz >= 1.0
                      and rx * x[k] + ry * x[k + 1] + rz * x[k + 2] > 0.0)
    return out


def _switch(x, cmd, motors, integ, taut, env, prm, pp, n, k_stab, fired, t, jerks, dx,
            dinteg, tm, tension, work):
    """switches.switch under the thrusts and moments the PIDs give at x (a switch moves no
    quad attitude or rate, so they hold across it)."""
    _rates(x, integ, cmd, motors, taut, env, prm, pp, n, k_stab, dx, dinteg, tm, tension,
           work)
    switch(x, tm, taut, env, prm, n, True, k_stab, fired, t, jerks, dx, tension, work)


def _fly(x, integ, cmd, span, h_max, motors, taut, env, prm, pp, n, k_stab, hybrid, slack,
         jerks, t0, tension, work):
    """Advance by ``span`` s under one command (see step_vehicles)."""
    if span <= 0.0:
        return
    size, m = len(x), len(integ)
    tm = np.empty(4 * n)
    k1x, k1i = np.empty(size), np.empty(m)
    kx, ki = np.empty((4, size)), np.empty((4, m))
    yx, yi = np.empty(size), np.empty(m)
    x1, i1 = np.empty(size), np.empty(m)
    nx, ni = np.empty(size), np.empty(m)
    t1 = np.empty(n)
    h_nom = span / int(ceil(span / h_max - 1e-9))
    t = 0.0
    have_k1 = False     # a hybrid step's end rates are the next step's first stage
    while t < span - 1e-12:
        h = min(h_nom, span - t)
        if not have_k1:
            _rates(x, integ, cmd, motors, taut, env, prm, pp, n, k_stab, k1x, k1i, tm,
                   tension, work)
        have_k1 = False
        if not hybrid:
            for i in range(n):
                slack[i] = slack[i] + h if tension[i] < 0.0 else 0.0
        _rk4(x, integ, k1x, k1i, h, cmd, motors, taut, env, prm, pp, n, k_stab, kx, ki, yx,
             yi, tm, tension, work, x1, i1)
        if hybrid:
            _rates(x1, i1, cmd, motors, taut, env, prm, pp, n, k_stab, nx, ni, tm, t1, work)
            fired = _fired(x1, t1, taut, n)
            if fired.any():
                lo, hi = 0.0, h
                while hi - lo > BISECT_S:
                    mid = 0.5 * (lo + hi)
                    _rk4(x, integ, k1x, k1i, mid, cmd, motors, taut, env, prm, pp, n, k_stab,
                         kx, ki, yx, yi, tm, tension, work, x1, i1)
                    _rates(x1, i1, cmd, motors, taut, env, prm, pp, n, k_stab, nx, ni, tm,
                           t1, work)
                    if _fired(x1, t1, taut, n).any():
                        hi = mid
                    else:
                        lo = mid
                _rk4(x, integ, k1x, k1i, hi, cmd, motors, taut, env, prm, pp, n, k_stab, kx,
                     ki, yx, yi, tm, tension, work, x1, i1)
                _rates(x1, i1, cmd, motors, taut, env, prm, pp, n, k_stab, nx, ni, tm, t1,
                       work)
                fired = _fired(x1, t1, taut, n)
                h = hi
            for i in range(n):
                slack[i] = slack[i] + h if taut[i] < 0.5 else 0.0
            for j in range(size):
                x[j] = x1[j]
            for j in range(m):
                integ[j] = i1[j]
            if fired.any():
                _switch(x, cmd, motors, integ, taut, env, prm, pp, n, k_stab, fired,
                        t0 + t + h, jerks, nx, ni, tm, tension, work)
            else:
                for j in range(size):
                    k1x[j] = nx[j]
                for j in range(m):
                    k1i[j] = ni[j]
                have_k1 = True
        else:
            for j in range(size):
                x[j] = x1[j]
            for j in range(m):
                integ[j] = i1[j]
        t += h


def step_vehicles(x, integ, cmd_old, cmd_new, t_switch, period, h_max, motors, taut, env,
                  prm, pp, n, k_stab, hybrid, slack, jerks, t0, tension):
    """Advance the vehicles' physics by ``period`` s, in place.

    x: plant state (StateLayout, quad attitudes; slack cables' slots as kernel.eom_hybrid
    says); integ: the PIDs' integrals (rad s); cmd_old holds until ``t_switch`` s into the
    period, cmd_new after it (the command link's zero-order hold; the switch is a step
    boundary). Steps are at most h_max s. motors (n): 1 where a drone's motors run, 0 where
    off (its PID still integrates, as a firmware's does). taut (n, in/out): the cable modes;
    env: the floor (kernel.ENV_SIZE). hybrid: let cables switch (else they stay taut, and a
    negative tension only counts as slack time for the crash rules). slack (n, s): how long
    each cable has been slack; jerks (switches.JERK_FIELDS n): per cable [count, largest
    impulse (N s), time of the last (s), impulse of the last (N s)], t0 the time at the period's start (s); tension (n, N): at the end.
    """
    work = np.empty(work_size(n))
    _fly(x, integ, cmd_old, t_switch, h_max, motors, taut, env, prm, pp, n, k_stab, hybrid,
         slack, jerks, t0, tension, work)
    _fly(x, integ, cmd_new, period - t_switch, h_max, motors, taut, env, prm, pp, n, k_stab,
         hybrid, slack, jerks, t0 + t_switch, tension, work)
    size, m = len(x), len(integ)
    _rates(x, integ, cmd_new, motors, taut, env, prm, pp, n, k_stab, np.empty(size),
           np.empty(m), np.empty(4 * n), tension, work)


@functools.cache
def compiled_step():
    """step_vehicles compiled by numba for float64 arrays, with eom, the switches and the
    PID compiled into it; its disk cache is dropped whenever kernel.py, pid_kernel.py or
    this file changes (common/jit.py)."""
    helpers = (*kernel.HELPERS, switches._slots, switches.slacken, switches.retension,
               switches.settle, switches.at_length_and_separating, switches.switch,
               pid_kernel.pid, _rates,
               _rk4, _fired, _switch, _fly, kernel.work_size)
    # x, integ, cmd_old, cmd_new, t_switch, period, h_max, motors, taut, env, prm, pp, n,
    # k_stab, hybrid, slack, jerks, t0, tension
    return jit.compiled(step_vehicles, helpers,
                        sources=(kernel.__file__, pid_kernel.__file__, switches.__file__),
                        signature=jit.signature(
                            "void", "rw rw ro ro f8 f8 f8 ro rw ro ro ro i8 f8 b1 rw rw f8 rw"))
