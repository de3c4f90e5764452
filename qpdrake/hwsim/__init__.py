"""The realtime hardware simulator (``qpdrake hwsim``): the server that answers the ground
on the wire (server), its physics (physics), the drones' firmware models (firmware, with the
PlutoX's MSP firmware in pluto_firmware), link faults (faults) and its Meshcat view (view)."""
