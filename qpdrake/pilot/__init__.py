"""Who flies the leader: the pilot model through waypoints, recorded sticks, and a live
person on a gamepad (SDL) or keyboard, all as Diagrams with the same ports. Imports model/
and control/."""
