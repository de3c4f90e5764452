"""Realtime scheduling for the loops that run on the wall clock.

The ground station's link loop, hwsim's loop and the bridges' loops keep absolute
deadlines at 100 Hz and more. Under the OS's ordinary scheduling they share the cores
with whatever else runs: with two CPU-bound processes beside a rehearsal on a 2-core
machine the ground's ticks ran up to 45 ms late (132 deadlines missed in a 10 s flight);
under ``SCHED_FIFO`` at a low priority, with the same two processes, at most 1.7 ms
(docs/hardware.md, "Realtime scheduling"). Every such loop therefore asks for it, for
the loop only (start-up and writing the outputs stay ordinary), and carries on at
ordinary priority, saying so once, where the OS refuses (it needs root, CAP_SYS_NICE or
an ``rtprio`` limit, see ``ulimit -r``).

The loops sleep between deadlines, so a FIFO priority takes no CPU from anyone while they
wait; Linux's RT throttling (``kernel.sched_rt_runtime_us``, 95 % by default) bounds what a
runaway loop could take.
"""

import heapq
import math
import os
import sys
import time

import numpy as np


class RealtimePriority:
    """``with RealtimePriority(priority, who):`` runs the block under SCHED_FIFO at
    ``priority`` (1..99; 0: ordinary scheduling, nothing is asked) for this thread and the
    threads it starts inside the block; ``granted`` says whether the OS agreed."""

    def __init__(self, priority, who, stream=sys.stderr):
        if not (isinstance(priority, int) and 0 <= priority <= 99):
            raise ValueError(f"realtime_priority: expected an integer in 0..99, got {priority!r}")
        self.priority, self.who, self.stream = priority, who, stream
        self.granted = False
        self._before = None

    def __enter__(self):
        if self.priority == 0 or not hasattr(os, "sched_setscheduler"):
            return self
        try:
            self._before = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            self.granted = True
        except OSError as e:       # PermissionError without the privilege
            if self.stream is not None:
                print(f"{self.who}: realtime scheduling (SCHED_FIFO {self.priority}) refused "
                      f"({e.strerror}); the loop runs at ordinary priority and may miss "
                      "deadlines on a busy machine (docs/hardware.md, 'Realtime scheduling')",
                      file=self.stream, flush=True)
        return self

    def __exit__(self, *exc):
        if self._before is not None and self.granted:
            policy, param = self._before
            os.sched_setscheduler(0, policy, param)
            self._before = None
        return False


class DeadlineAccount:
    """The account of a loop on absolute deadlines (the ground's link, hwsim, a bridge):
    how late each tick started and, for a tick more than a period late (a missed deadline),
    whose doing it was. An overrun is a miss after the loop's own process had computed for
    more than a period since the tick before: the code was too slow. Any other miss found
    the process waiting for the CPU (another process, the hypervisor): the machine's.

    ``tick(lateness)`` at the top of each tick (lateness in s, >= 0 when late);
    ``summary()`` for the run's JSON."""

    def __init__(self, period, clock_cpu=time.process_time, worst=5):
        self.period = period
        self.lateness = []           # per tick, s
        self.misses = self.overruns = 0
        self.max_lateness = 0.0
        self._cpu_clock, self._cpu = clock_cpu, None
        self._keep = worst
        self._worst = []             # (lateness, unix time, CPU s since the tick before)

    def tick(self, lateness):
        cpu = self._cpu_clock()
        busy = math.nan if self._cpu is None else cpu - self._cpu
        self._cpu = cpu
        self.lateness.append(lateness)
        self.max_lateness = max(self.max_lateness, lateness)
        if lateness > self.period:
            self.misses += 1
            if busy > self.period:
                self.overruns += 1
        if len(self._worst) < self._keep or lateness > self._worst[0][0]:
            heapq.heappush(self._worst, (lateness, time.time(), busy))
            if len(self._worst) > self._keep:
                heapq.heappop(self._worst)

    def summary(self):
        """Counts and the worst ticks (latest first by lateness), JSON-ready."""
        lat = self.lateness
        return dict(ticks=len(lat), deadline_misses=self.misses, overruns=self.overruns,
                    max_lateness_s=self.max_lateness,
                    lateness_p99_s=float(np.percentile(lat, 99)) if lat else None,
                    worst_ticks=[dict(unix_s=u, lateness_s=late,
                                      cpu_s=None if math.isnan(cpu) else cpu)
                                 for late, u, cpu in sorted(self._worst, reverse=True)])
