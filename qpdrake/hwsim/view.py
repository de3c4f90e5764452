"""hwsim's live 3-D view: the true state of its plant in Meshcat (``--meshcat``).

It draws what hwsim's physics does, not what the ground station measures; the bodies
and their posing are the replay's (``sim.replay``).
"""

from pydrake.geometry import Meshcat

from ..sim.replay import add_geometry, pose_bodies


class HwsimView:
    """A Meshcat window showing the payload, quads and cables of one hwsim run."""

    def __init__(self, params):
        self.meshcat = Meshcat()
        add_geometry(self.meshcat, params)
        self._p = params.arrays()
        print(f"hwsim: Meshcat at {self.meshcat.web_url()}", flush=True)

    def draw(self, st):
        """Pose every body as in PlantState ``st``."""
        pose_bodies(self.meshcat.SetTransform, self.meshcat.SetProperty, self._p, st)
