# Gamepad profile, mode 2 (qpdrake/pilot/sticks.py documents every field).
# Axis indexes are SDL's for a typical Xbox-style pad: 0/1 left stick x/y, 3/4 right
# stick x/y (2 and 5 are the triggers). SDL's y axes are positive *down*, hence the
# inversions. Find your pad's indexes with `qpdrake fly --input gamepad` and the
# readout, or any SDL joystick tester, and copy this file to change them.
roll: {index: 3, invert: false, deadband: 0.05, expo: 0.3}        # right stick left/right
pitch: {index: 4, invert: true, deadband: 0.05, expo: 0.3}        # right stick up/down
yaw: {index: 0, invert: false, deadband: 0.05, expo: 0.3}         # left stick left/right
throttle: {index: 1, invert: true, deadband: 0.05, expo: 0.0}     # left stick up/down
max_angle_deg: 10.0          # largest roll/pitch command, deg
max_yaw_rate_deg_s: 60.0     # yaw rate at full stick, deg/s
max_thrust_ratio: 1.3        # full throttle up, x the leader's hover thrust
min_thrust_ratio: 0.7        # full throttle down
deadman_button: 5            # hold to fly (right shoulder on an Xbox-style pad)
release_sink_mps: 0.2        # sink rate when released or the pad is lost, m/s
takeoff_button: 0             # ask for the take-off (A on an Xbox-style pad)
land_button: 1                # ask for the landing (B)
