"""Real links: the signed MAVLink wire, HardwareVehicles, the safety layer, the ground run,
the realtime hardware simulator, and the bridges to PlutoX drones (MSP) and to motion
capture (docs/hardware.md)."""
