# Drone profile TEMPLATE for another MSP (MultiWii / Cleanflight / Betaflight-class) drone.
#
# Copy it (hardware/profiles/<your_drone>.yaml), fill in every "~" and check every other
# value, using hardware/calibration.md; hardware/profiles/plutox.yaml is a filled-in
# example. It has the same fields as plutox.yaml: the PlutoX bridge (`qpdrake pluto-bridge`)
# reads either. A "~" (empty) value is refused when the file is loaded, so an
# unfilled template cannot fly.
#
# What the bridge expects of the drone (set these up in the drone's configurator first):
# - It takes sticks as MSP_SET_RAW_RC over TCP, 8 channels in the order
#   [roll, pitch, throttle, yaw, aux1, aux2, aux3, aux4]. On Betaflight this means the
#   receiver set to "MSP RX input", and a TCP link to its MSP port (a WiFi-serial bridge
#   such as an ESP8266 module): the PlutoX has that built in, most Betaflight boards do not.
# - It flies in a self-levelling ANGLE mode at all times: the roll/pitch sticks ask an
#   angle, the yaw stick a rate, the throttle is direct (no altitude hold). The bridge
#   holds aux1 and aux2 low (stick_min_us) and aux3 at althold_off_aux3_us, so put the
#   ANGLE mode's range (Betaflight "Modes" tab) over those values, and no other mode.
# - It arms when aux4 = arm_aux4_us and disarms when aux4 = disarm_aux4_us: set the ARM
#   mode's range to include the first and exclude the second.
# - It answers MSP_ATTITUDE (108) and MSP_ANALOG (110): the bridge reads the drone's
#   attitude and battery voltage from them.
# - Its own RC-loss failsafe (Betaflight: failsafe_delay, in 0.1 s) comes later than
#   ground_link_timeout_s, so the bridge lands the drone before the firmware takes over.
# - Its angle limit (Betaflight: angle_limit, level_limit in older versions) is what
#   full stick asks. 20 deg is a good setting: it keeps the stick resolution at
#   25 us/deg, and the ground's 15 deg tilt clamp (hardware.max_tilt_deg) sits inside it.
#
# Channel safe ranges, as in plutox.yaml: nothing outside stick_min_us..stick_max_us is
# ever sent (MultiWii-family firmware reads a value outside 885-2115 as radio loss;
# Betaflight: rx_min_usec, rx_max_usec); roll and pitch stay within
# center_us +- max_angle_deg * angle_us_per_deg; throttle within
# idle_throttle_us..max_throttle_us while armed, stick_min_us while disarmed.
#
# Units: us = microseconds of RC pulse width (MSP stick units).

name: ~                         # label in the bridge's logs (text), e.g. "mydrone_1"
address: ~                      # the drone's MSP-over-TCP address, "IPv4:port"

send_rate_hz: 50.0              # MSP_SET_RAW_RC frames per second, Hz (at least 45, and faster than the
                                #   firmware's RC-loss detection needs; check what its stock client sends)

stick_min_us: 1000              # lowest value any channel may take, us
stick_max_us: 2000              # highest value any channel may take, us
center_us: 1500                 # stick centre, us (Betaflight: mid_rc)

arm_aux4_us: ~                  # AUX4 while armed, us (inside the ARM mode's range)
disarm_aux4_us: ~               # AUX4 while disarmed, us (outside the ARM mode's range)
althold_off_aux3_us: ~          # AUX3, us: a value that turns altitude hold (or any mode on AUX3) off

max_angle_deg: ~                # largest roll/pitch the sticks may ask, deg = the firmware's angle limit (20 suggested)
angle_us_per_deg: ~             # stick offset per degree, us/deg: start from 500 / max_angle_deg, then calibration.md step 6

yaw_rate_us_per_deg_s: ~        # stick offset per deg/s of yaw rate, us/(deg/s): calibration.md step 7 (start from
                                #   500 / the firmware's full-stick yaw rate, from its rates settings)
yaw_p: 2.0                      # yaw rate asked per rad of yaw error, 1/s (a choice; check it in step 7)

idle_throttle_us: ~             # throttle giving zero thrust, us: calibration.md step 3
hover_throttle_us: ~            # throttle at which the drone hovered in the tethered test, us: calibration.md step 4
hover_thrust_fraction: ~        # thrust at hover_throttle_us / max thrust (no unit): calibration.md step 4
max_throttle_us: 1900           # most throttle the bridge will ever send, us; thrust fraction 1.0 maps here, so the
                                #   drone's QuadParams.max_thrust must be the thrust measured at this throttle (step 3)

arm_hold_s: 0.3                 # after arming, throttle held at stick_min_us this long before setpoints are flown, s
                                #   (the firmware refuses to arm with the throttle up)
heading_offset_deg: 0.0         # mocap yaw of the drone when its firmware reads heading 0, deg -> calibration.md step 2
                                #   (heading + mocap yaw, which stays constant as the drone turns)

ground_link_timeout_s: 0.3      # no setpoint from the ground for this long -> the bridge lands the drone itself, s
land_disarm_s: 12.0             # a landing of the bridge's own the ground does not end: disarm after this long, s
                                #   (below the firmware's RC-loss delay, and below 0.5 s)
land_command: ~                 # MSP_SET_COMMAND (217) code for "land" (PlutoX: 2), or 0: the bridge then lands by
                                #   sticks alone (level, 90 % of hover throttle). Use 0 on Betaflight and Cleanflight:
                                #   there command 217 is MSP_SET_MOTOR_3D_CONFIG and would rewrite the 3D motor settings.

vbat_warn_v: ~                  # pack voltage under load below which the bridge warns, V (LiPo: 3.5 V x cells)
vbat_land_v: ~                  # pack voltage under load below which the bridge lands, V (LiPo: 3.3 V x cells)
