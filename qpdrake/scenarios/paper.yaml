# Named scenarios reproducing the seed paper. Load one with
#   qpdrake linearize --scenario_file diagrams/paper.yaml --scenario_name two_quad_rod
# Every field is documented in qpdrake/scenario.py (Scenario and the classes it holds).
# Units: SI (m, kg, s, N, rad).

two_quad_rod:
  description: >-
    The paper's experiment: two PlutoX on 0.5 m cables carrying the 24 g,
    60 cm MDF strip by its ends; the leader (quad 0) flown by a person
    (modelled as PD), the follower running PAC + CAC.
  system: {preset: paper_rod, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  gain_design: {method: structured_lqr, cable_angle: 0.02, payload_attitude: 0.05, thrust: 0.05}
  pac_cac: true
  thrust_map: small_angle
  pilot:
    kind: pilot_model
    # From the floor: the take-off (phases) ends when PAC/CAC engage, and the waypoints
    # count from there: lift to 1 m in 4 s, hover 2 s, the paper's 2 m x 2 m square at
    # about 0.33 m/s (four 6 s sides), hover 2 s, then the landing.
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 0.0]}
      - {time: 4.0, position: [0.0, 0.0, 1.0]}
      - {time: 6.0, position: [0.0, 0.0, 1.0]}
      - {time: 12.0, position: [2.0, 0.0, 1.0]}
      - {time: 18.0, position: [2.0, 2.0, 1.0]}
      - {time: 24.0, position: [0.0, 2.0, 1.0]}
      - {time: 30.0, position: [0.0, 0.0, 1.0]}
  # Ground to ground: the quads rest 0.3 m beyond the strip's ends, climb to their cables,
  # lift, fly, set the strip down and land beside it.
  phases: {enabled: true, land_after_s: 2.0}
  simulation: {duration: 50.0, cables: hybrid, floor_contact: {enabled: true}}
  # Envelope protection (docs/envelope.md): flown unprotected to 1.7 m/s, lost at 1.9 m/s.
  envelope: {max_lean_deg: 8.0, max_lean_rate_deg_s: 300.0, max_accel_mps2: 1.5, max_speed_mps: 1.2, max_climb_mps: 0.6, max_sink_mps: 0.6}

two_quad_rod_uncontrolled:
  description: >-
    The paper's failing case: as two_quad_rod, but the follower only holds
    hover thrust and level attitude (PAC and CAC off).
  system: {preset: paper_rod, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  pac_cac: false
  pilot:
    kind: pilot_model
    # The paper's 2 m x 2 m square at about 0.33 m/s: hover 2 s, then four 6 s sides.
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 1.0]}
      - {time: 2.0, position: [0.0, 0.0, 1.0]}
      - {time: 8.0, position: [2.0, 0.0, 1.0]}
      - {time: 14.0, position: [2.0, 2.0, 1.0]}
      - {time: 20.0, position: [0.0, 2.0, 1.0]}
      - {time: 26.0, position: [0.0, 0.0, 1.0]}
  simulation: {duration: 32.0}

two_quad_rod_airborne:
  description: >-
    The paper's experiment as it was flown before take-off and landing existed: two_quad_rod
    starting and ending in hover at 1 m, cables always taut (the reduced model exactly), the
    square from t = 0.
  system: {preset: paper_rod, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  gain_design: {method: structured_lqr, cable_angle: 0.02, payload_attitude: 0.05, thrust: 0.05}
  pac_cac: true
  thrust_map: small_angle
  pilot:
    kind: pilot_model
    # The paper's 2 m x 2 m square at about 0.33 m/s: hover 2 s, then four 6 s sides.
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 1.0]}
      - {time: 2.0, position: [0.0, 0.0, 1.0]}
      - {time: 8.0, position: [2.0, 0.0, 1.0]}
      - {time: 14.0, position: [2.0, 2.0, 1.0]}
      - {time: 20.0, position: [0.0, 2.0, 1.0]}
      - {time: 26.0, position: [0.0, 0.0, 1.0]}
  simulation: {duration: 32.0}
  # Envelope protection (docs/envelope.md): as two_quad_rod's.
  envelope: {max_lean_deg: 8.0, max_lean_rate_deg_s: 300.0, max_accel_mps2: 1.5, max_speed_mps: 1.2, max_climb_mps: 0.6, max_sink_mps: 0.6}

three_quad_triangle:
  description: >-
    The paper's simulation: three quads carrying the 23 g, 60 cm equilateral
    triangle by its corners, the leader driven by a point-to-point PD.
  system: {preset: paper_triangle, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  gain_design: {method: structured_lqr, cable_angle: 0.02, payload_attitude: 0.05, thrust: 0.05}
  pac_cac: true
  thrust_map: small_angle
  pilot:
    kind: pilot_model
    # The paper's simulation: from O(0, 0, 0) on the floor up to A, then around the
    # square A B C D; the waypoints count from the end of the take-off (phases).
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 0.0]}
      - {time: 5.0, position: [0.0, 0.0, 1.2]}
      - {time: 11.0, position: [2.0, 0.0, 1.2]}
      - {time: 17.0, position: [2.0, 2.0, 1.2]}
      - {time: 23.0, position: [0.0, 2.0, 1.2]}
      - {time: 29.0, position: [0.0, 0.0, 1.2]}
  # Starts on the floor at O as the paper does, and lands there 4 s after the square.
  phases: {enabled: true, land_after_s: 4.0}
  simulation: {duration: 52.0, cables: hybrid, floor_contact: {enabled: true}}
  # Envelope protection (docs/envelope.md): flown unprotected to 1.8 m/s, lost at 1.9 m/s.
  envelope: {max_lean_deg: 8.0, max_lean_rate_deg_s: 300.0, max_accel_mps2: 1.5, max_speed_mps: 1.2, max_climb_mps: 0.6, max_sink_mps: 0.6}

three_quad_triangle_airborne:
  description: >-
    The paper's triangle as it was flown before take-off and landing existed: from hover at
    0.6 m above O up to A, then around the square A B C D, cables always taut.
  system: {preset: paper_triangle, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  gain_design: {method: structured_lqr, cable_angle: 0.02, payload_attitude: 0.05, thrust: 0.05}
  pac_cac: true
  thrust_map: small_angle
  pilot:
    kind: pilot_model
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 0.6]}
      - {time: 4.0, position: [0.0, 0.0, 1.2]}
      - {time: 10.0, position: [2.0, 0.0, 1.2]}
      - {time: 16.0, position: [2.0, 2.0, 1.2]}
      - {time: 22.0, position: [0.0, 2.0, 1.2]}
      - {time: 28.0, position: [0.0, 0.0, 1.2]}
  simulation: {duration: 38.0}
  # Envelope protection (docs/envelope.md): as three_quad_triangle's.
  envelope: {max_lean_deg: 8.0, max_lean_rate_deg_s: 300.0, max_accel_mps2: 1.5, max_speed_mps: 1.2, max_climb_mps: 0.6, max_sink_mps: 0.6}

six_quad_hexagon:
  description: >-
    Beyond the paper: six PlutoX on 0.5 m cables carrying a 50 g regular
    hexagon plate (0.3 m sides) by its corners, around the same 2 m square.
  system: {preset: regular_polygon, polygon_sides: 6, polygon_mass: 0.05, polygon_side: 0.3, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  gain_design: {method: structured_lqr, cable_angle: 0.02, payload_attitude: 0.05, thrust: 0.05}
  pac_cac: true
  thrust_map: small_angle
  pilot:
    kind: pilot_model
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 1.0]}
      - {time: 2.0, position: [0.0, 0.0, 1.0]}
      - {time: 8.0, position: [2.0, 0.0, 1.0]}
      - {time: 14.0, position: [2.0, 2.0, 1.0]}
      - {time: 20.0, position: [0.0, 2.0, 1.0]}
      - {time: 26.0, position: [0.0, 0.0, 1.0]}
  simulation: {duration: 32.0}


three_crazyflie_triangle:
  description: >-
    The paper's simulation flown by three Crazyflie 2.1 with the thrust upgrade kit: the
    23 g, 60 cm triangle off the floor at O, around the 2 m square and back down. Each
    drone carries 7.7 g of its 15.9 g capacity (1.25 x hover headroom under the 90 %
    clamp); stock Crazyflies (3.3 g each) cannot carry it.
  system: {preset: paper_triangle, cable_length: 0.5, quad: crazyflie21_upgrade}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  gain_design: {method: structured_lqr, cable_angle: 0.02, payload_attitude: 0.05, thrust: 0.05}
  pac_cac: true
  thrust_map: small_angle
  pilot:
    kind: pilot_model
    waypoints:
      - {time: 0.0, position: [0.0, 0.0, 0.0]}
      - {time: 5.0, position: [0.0, 0.0, 1.2]}
      - {time: 11.0, position: [2.0, 0.0, 1.2]}
      - {time: 17.0, position: [2.0, 2.0, 1.2]}
      - {time: 23.0, position: [0.0, 2.0, 1.2]}
      - {time: 29.0, position: [0.0, 0.0, 1.2]}
  phases: {enabled: true, land_after_s: 4.0}
  simulation: {duration: 52.0, cables: hybrid, floor_contact: {enabled: true}}
  envelope: {max_lean_deg: 8.0, max_lean_rate_deg_s: 300.0, max_accel_mps2: 1.5, max_speed_mps: 1.2, max_climb_mps: 0.6, max_sink_mps: 0.6}
  # Against hwsim and real drones: each Crazyflie behind `qpdrake crazyflie-bridge` at its
  # hardware.drones[i].crazyflie_uri (default udp://127.0.0.1:19850 + i, where hwsim
  # answers CRTP), given its own mocap pose for its estimator.
  hardware: {forward_poses: true}
  hwsim: {firmware: crazyflie}
