"""The physics, lowest layer: parameters and presets, the state layout, the reduced
equations of motion (one source for every scalar type), the plant, hover, the drones'
onboard attitude PID, and the crash rules. Imports nothing else of qpdrake."""
