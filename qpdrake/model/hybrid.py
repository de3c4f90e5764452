"""Slack and taut cables on PayloadQuadsPlant, switched by Drake's witness functions.

Each cable is taut (today's reduced dynamics, its slots q_i and omega_i) or slack (its quad
flies free; the slots hold r_i = (attachment_i - x_i) / l_i and r_i', docs/dynamics.md,
"Slack cables and the floor"). Drake isolates the switching instants:

- a taut cable whose tension T_i falls through zero goes slack (switches.slacken: positions
  and velocities carry on);
- a slack cable whose |r_i| reaches 1 while its ends separate jerks taut
  (switches.retension: inelastic impulses on every cable that is taut or jerking, so a
  jerk can slacken other cables);
- after either, switches.settle picks the modes of the cables at their length: taut
  exactly where they must pull (a cable pulled straight back hangs on slack).

The plant's discrete state holds the modes (``cable_taut``, 1 taut / 0 slack) and each
cable's jerks so far (``cable_jerks``: count, largest impulse N s, time of the last, s).
"""

import numpy as np
from pydrake.systems.framework import (BasicVector, UnrestrictedUpdateEvent,
                                       WitnessFunctionDirection)

from . import kernel, switches


class HybridCables:
    """The modes, jerk records, witness functions and switching events of one plant."""

    def __init__(self, plant):
        self.plant = plant
        n = self.n = plant.n
        self._taut = plant.DeclareDiscreteState(BasicVector(np.ones(n)))
        self._jerks = plant.DeclareDiscreteState(BasicVector(np.zeros(switches.JERK_FIELDS * n)))
        # 1.0 per taut cable, 0.0 per slack one.
        plant.DeclareStateOutputPort("cable_taut", self._taut)
        # Per cable: [jerks so far, largest impulse (N s), time of the last jerk (s), impulse
        # of the last (N s)] (switches.JERK_FIELDS).
        plant.DeclareStateOutputPort("cable_jerks", self._jerks)
        self._q = plant.layout["q"].start
        self._tension_witness, self._length_witness = [], []
        if not plant._is_float:
            return          # AutoDiffXd copies linearize one mode; they never switch
        switches.compiled()     # compiled or loaded now, not at the first switch in flight
        # The output port's cache: one kernel call serves every cable's tension witness.
        tensions = plant.GetOutputPort("cable_tensions")
        for i in range(n):
            self._tension_witness.append(plant.MakeWitnessFunction(
                f"cable {i} tension", WitnessFunctionDirection.kPositiveThenNonPositive,
                lambda context, i=i: float(tensions.Eval(context)[i]),
                UnrestrictedUpdateEvent(lambda context, event, state, i=i:
                                        self._switch(context, state, i, False))))
            self._length_witness.append(plant.MakeWitnessFunction(
                f"cable {i} length", WitnessFunctionDirection.kNegativeThenNonNegative,
                lambda context, i=i: self._stretch(context, i),
                UnrestrictedUpdateEvent(lambda context, event, state, i=i:
                                        self._switch(context, state, i, True))))

    def taut(self, context):
        """The cable modes (n; 1.0 taut, 0.0 slack)."""
        return context.get_discrete_state(self._taut).get_value()

    def set_taut(self, context, modes):
        """Set the cable modes (n; 1.0 taut, 0.0 slack), as a flight's start does."""
        context.SetDiscreteState(self._taut, np.asarray(modes, float))

    def witnesses(self, context):
        """The witness functions that can fire from this context's modes."""
        if not self._tension_witness:
            return []
        taut = self.taut(context) > 0.5
        return ([w for w, on in zip(self._tension_witness, taut) if on]
                + [w for w, on in zip(self._length_witness, taut) if not on])

    def _stretch(self, context, i):
        """|r_i|^2 - 1 of slack cable i: negative while the cable hangs loose."""
        x = context.get_continuous_state_vector().get_value()
        r = x[self._q + 3 * i:self._q + 3 * i + 3]
        return float(r @ r - 1.0)

    def _switch(self, context, state, i, length):
        """Cable i's tension witness (``length`` False) or length witness fired:
        switches.switch, as the compiled engine does. Drake hands every witness that
        triggered in one step to its own handler, one after another, with the same (old)
        context and one state they all write: each reads the state the handlers before it
        wrote, so the first one's impact (which takes in every cable at its length) is kept,
        and a cable it already switched is left alone."""
        p = self.plant
        n = self.n
        x = state.get_continuous_state().get_vector().CopyToVector()
        discrete = state.get_discrete_state()
        taut = discrete.get_vector(self._taut).CopyToVector()
        jerks = discrete.get_vector(self._jerks).CopyToVector()
        if (taut[i] > 0.5) == length:
            return          # a handler before this one switched cable i already
        fired = np.zeros(n, dtype=bool)
        fired[i] = True
        switches.compiled()["switch"](x, np.asarray(p._u_port.Eval(context), float), taut,
                                      p._env, p.world(context), n, p.layout.quad_attitudes,
                                      p.stabilization_rate, fired, context.get_time(), jerks,
                                      np.empty(len(x)), np.empty(n),
                                      np.empty(kernel.work_size(n)))
        state.get_mutable_continuous_state().SetFromVector(x)
        state.get_mutable_discrete_state(self._taut).SetFromVector(taut)
        state.get_mutable_discrete_state(self._jerks).SetFromVector(jerks)
