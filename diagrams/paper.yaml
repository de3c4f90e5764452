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

two_quad_rod_uncontrolled:
  description: >-
    The paper's failing case: as two_quad_rod, but the follower only holds
    hover thrust and level attitude (PAC and CAC off).
  system: {preset: paper_rod, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  pac_cac: false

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
