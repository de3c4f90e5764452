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

import os
import sys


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
