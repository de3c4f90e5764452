"""Bridges between the ground's signed MAVLink link and what a lab owns: PlutoX drones
(MSP over TCP: msp, pluto_profile, pluto_bridge) and motion capture (mocap_bridge); the
next drone family's bridge is a sibling module here (docs/hardware.md)."""
