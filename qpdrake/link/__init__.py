"""The ground's own link to real drones: the signed MAVLink wire and the meaning of its
messages, HardwareVehicles (the Vehicles block on hardware), the safety supervisor and the
ground-side run (docs/hardware.md). The bridges to drones and mocap are in bridges/, the
hardware simulator in hwsim/."""
