# PlutoX drone profile: how the PlutoX bridge turns the ground's setpoints into sticks.
#
# The ground station sends each drone SET_ATTITUDE_TARGET (an attitude, and a thrust as a
# fraction of the drone's max thrust; docs/hardware.md). The PlutoX does not speak
# MAVLink: the PlutoX bridge (`qpdrake pluto-bridge`) turns each setpoint into the 8
# stick values of MSP_SET_RAW_RC and sends them to the drone over MSP/TCP, as the stock
# client does. This file holds the numbers of that mapping for ONE drone.
#
# Numbers marked "ESTIMATE" are guesses until your lab measures them: follow
# hardware/calibration.md (the step is named on each line), then replace them. Two
# drones of the same model can differ (hover throttle especially): calibrate each one
# and keep one copy of this file per drone if they do (plutox_1.yaml, plutox_2.yaml).
# Every key below is a field of the bridge's profile; do not add others.
#
# Units: us = microseconds of RC pulse width, the stick units of MSP (1000 = stick fully
# down/left, 1500 = centre, 2000 = fully up/right).
#
# Channel order of MSP_SET_RAW_RC (fixed by the firmware, not a setting):
#   [roll, pitch, throttle, yaw, aux1, aux2, aux3, aux4]
#   roll, pitch  angle mode: stick offset from center_us asks a tilt angle
#   throttle     direct throttle (altitude hold off), mapped from the thrust fraction
#   yaw          a yaw RATE (the firmware has no yaw-angle stick)
#   aux1, aux2   not used: held low (stick_min_us)
#   aux3         altitude hold: held at althold_off_aux3_us (off)
#   aux4         arming: arm_aux4_us while armed, disarm_aux4_us otherwise
#
# Safe range of every channel (the bridge clamps after mapping; the firmware reads a
# value outside 885-2115 on roll/pitch/throttle/yaw as radio loss, so nothing outside
# stick_min_us..stick_max_us is ever sent):
#   roll, pitch  center_us +- max_angle_deg * angle_us_per_deg = 1000..2000 here; the
#                ground already clamps tilt to hardware.max_tilt_deg (15 deg), so in
#                practice 1125..1875
#   throttle     stick_min_us (1000) only while disarmed; armed: idle_throttle_us ..
#                max_throttle_us (1100..1900), never above max_throttle_us
#   yaw          1000..2000 (full stick is the firmware's fastest yaw rate)
#   aux1..aux4   the fixed values above, nothing else

name: plutox                    # label in the bridge's logs (text)
address: "192.168.4.1:23"       # the drone's MSP-over-TCP address, "IPv4:port" (stock access-point mode)

send_rate_hz: 50.0              # MSP_SET_RAW_RC frames per second, Hz (stock client: ~45; keep >= 45)

stick_min_us: 1000              # lowest value any channel may take, us
stick_max_us: 2000              # highest value any channel may take, us
center_us: 1500                 # stick centre: zero roll, pitch and yaw rate, us

arm_aux4_us: 1500               # AUX4 while armed, us (the firmware arms on 1300-2100)
disarm_aux4_us: 1200            # AUX4 while disarmed, us (must be outside 1300-2100)
althold_off_aux3_us: 1000       # AUX3, us: below 1300 = altitude hold off, throttle is direct

max_angle_deg: 20.0             # largest roll/pitch the sticks may ask, deg (the firmware's max-inclination setting, 20)
angle_us_per_deg: 25.0          # ESTIMATE (500 us / 20 deg) stick offset per degree of roll or pitch, us/deg -> calibration.md step 6

yaw_rate_us_per_deg_s: 2.5      # ESTIMATE stick offset per deg/s of yaw rate, us/(deg/s) -> calibration.md step 7
yaw_p: 2.0                      # ESTIMATE (a choice, checked in step 7) yaw rate asked per rad of yaw error, 1/s

idle_throttle_us: 1100          # ESTIMATE throttle giving zero thrust (thrust fraction 0), us -> calibration.md step 3
hover_throttle_us: 1550         # ESTIMATE throttle at which the drone hovered in the tethered test, us -> calibration.md step 4
hover_thrust_fraction: 0.66     # ESTIMATE thrust at hover_throttle_us / max thrust (no unit) -> calibration.md step 4
                                #   (0.66 = (52 g drone + 12 g, its half of the rod) x g / 0.95 N, the preset's max thrust)
max_throttle_us: 1900           # most throttle the bridge will ever send, us; thrust fraction 1.0 maps here, so
                                #   QuadParams.max_thrust must be the thrust measured at this throttle (step 3)

arm_hold_s: 0.3                 # after arming, throttle held at stick_min_us this long before setpoints are flown, s
                                #   (the firmware refuses to arm with the throttle up)
heading_offset_deg: 0.0         # ESTIMATE mocap yaw of the drone when its firmware reads heading 0, deg -> calibration.md step 2
                                #   (heading + mocap yaw, which stays constant as the drone turns)

ground_link_timeout_s: 0.3      # no setpoint from the ground for this long -> the bridge lands the drone itself, s
land_disarm_s: 12.0             # a landing of the bridge's own the ground does not end: disarm after this long, s
                                #   (before the firmware's own RC-loss failsafe at about 0.5 s; must stay below 0.5)
land_command: 2                 # MSP_SET_COMMAND (217) code the bridge sends to land (1 = take off, 2 = land)

vbat_warn_v: 3.5                # 1S LiPo under load: below this the bridge warns, V
vbat_land_v: 3.3                # 1S LiPo under load: below this the bridge lands, V (a 1S cell must never go below 3.0 V)
