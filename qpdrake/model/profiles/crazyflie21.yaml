# Crazyflie 2.1 with the stock propellers (2.1+), as qpdrake flies it (qpdrake/model/crazyflie.py).
#
# One file per airframe; a lab copies it next to its scenario, replaces the numbers it has
# measured (hardware/calibration.md) and names the copy in hardware.drones[i].profile.
# "firmware" = bitcraze/crazyflie-firmware master, src/platform/interface/platform_defaults_cf2.h
# unless another file is named. ESTIMATE = no published measurement; calibrate.
name: crazyflie21
mass_kg: 0.029                  # firmware CF_MASS (with battery, no deck), kg; add your markers and hook
inertia_kg_m2: [16.57e-6, 16.66e-6, 29.26e-6]   # as crazyswarm2's simulator uses (identified on the CF 2.0), kg m^2
arm_length_m: 0.046             # firmware ARM_LENGTH, m
propeller_radius_m: 0.0235      # ESTIMATE: 47 mm propellers, m
motor_thrust_max_n: 0.12        # firmware THRUST_MAX (CONFIG_CRAZYFLIE_21_PLUS), N per motor at 65535 units
thrust_curve: [0.0, 0.48, 0.0]  # collective N = c0 + c1 u + c2 u^2, u = units/65535: the firmware's
                                #   battery-compensated map, linear, c1 = 4 x THRUST_MAX
thrust_to_torque_m: 0.0069928948992470565   # firmware THRUST2TORQUE (2.1+ propellers), m
attitude_pid:                   # firmware PID_ROLL_*, PID_PITCH_*, PID_YAW_* (deg -> deg/s)
  kp: [6.0, 6.0, 6.0]
  ki: [3.0, 3.0, 1.0]
  kd: [0.0, 0.0, 0.35]
  integration_limit: [20.0, 20.0, 360.0]
rate_pid:                       # firmware PID_ROLL_RATE_*, PID_PITCH_RATE_*, PID_YAW_RATE_* (deg/s -> units)
  kp: [250.0, 250.0, 120.0]
  ki: [500.0, 500.0, 16.7]
  kd: [2.5, 2.5, 0.0]
  integration_limit: [33.3, 33.3, 166.7]
drag_linear: [0.0062, 0.0062, 0.0069]   # rotor drag, Foerster 2015 (CF 2.0: 9.18e-7 and 10.3e-7 N s/m
                                        #   per rad/s of the rotor speeds' sum, ~6700 rad/s at hover), N s/m
max_tilt_deg: 30.0              # the rpyt commander has no limit; the ground clamps to hardware.max_tilt_deg, deg
send_rate_hz: 100.0             # setpoints per second from the bridge, Hz (cfclient: 100)
ground_link_timeout_s: 0.3      # bridge: no setpoint from the ground this long -> its own descent, s
descent_speed_mps: 0.3          # bridge's descent: sink speed held on stateEstimate.vz, m/s (the touchdown speed)
descent_kp: 0.5                 # bridge's descent: thrust factor per m/s of sink-speed error (PI: crazyflie_descent.py)
descent_ki: 0.8                 # bridge's descent: thrust factor per m of integrated error (sheds a lost payload share in ~1.6 s)
descent_factor_min: 0.5         # bridge's descent: lowest thrust, of the last hover thrust (the integral stops here)
descent_factor_max: 1.2         # bridge's descent: highest thrust, of the last hover thrust (the integral stops here)
descent_telemetry_timeout_s: 0.2   # bridge's descent: no vz this long -> the fixed fraction below, s (log block: 20 ms)
descent_thrust_fraction: 0.9    # bridge's descent without vz telemetry: this fraction of the last hover thrust
touchdown_height_m: 0.05        # bridge: estimate's z under this -> on the floor, m (centre of mass at rest ~0.02 m; hwsim 0)
touchdown_hold_s: 0.3           # bridge: ... for this long -> motors stopped, s
touchdown_still_mps: 0.05       # bridge: or |vz| under this at the lowest descent thrust (cannot sink: on something), m/s
touchdown_still_s: 1.0          # bridge: ... for this long -> motors stopped, s
land_disarm_s: 12.0             # bridge's descent: motors stopped after this long whatever touchdown says, s
vbat_warn_v: 3.4                # 1S LiPo under load: warn below, V
vbat_land_v: 3.2                # 1S LiPo under load: descend below, V (firmware's low-battery level ~3.2 V)
