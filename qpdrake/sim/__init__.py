"""Simulated flight: the simulated Vehicles block (plant + PIDs + mocap), the flight
Diagram, its simulation with crash monitors and progress, metrics, the files a run writes
and the 3-D replay. Imports model/, control/, design/ and pilot/."""
