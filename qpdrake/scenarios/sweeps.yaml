# Robustness sweeps (docs/sweeps.md): `qpdrake sweep --scenario_name S --sweep_name K
# --output_dir D`. Each key under `parameters` is a scenario field path; `truth.*` perturbs
# the simulated world only (the gains stay designed on the nominal model). Sample k draws
# from (seed, k): the same on every machine.

rod_robustness:
  description: >-
    The paper's rod against the world it was not designed for: payload and quad masses,
    cable length, onboard PID gains, the motors' thrust map, mocap latency, command-link
    loss and jitter, and wind (steady and gusts, m/s). Fly it on two_quad_rod_airborne (the
    square) or two_quad_rod (ground to ground).
  samples: 200
  seed: 1
  parameters:
    truth.payload_mass_scale: {uniform: [0.8, 1.2]}
    truth.cable_length_scale: {uniform: [0.9, 1.1]}
    truth.quad_mass_scale: {uniform: [0.9, 1.1]}
    truth.pid_gain_scale: {uniform: [0.8, 1.2]}
    truth.thrust_scale: {uniform: [0.9, 1.1]}
    mocap.latency_frames: {choice: [0, 1, 2, 3]}
    truth.command_loss: {uniform: [0.0, 0.2]}
    truth.command_jitter_s: {uniform: [0.0, 0.006]}
    truth.wind.velocity: {choice: [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.5, 0.5, 0.0]]}
    truth.wind.gust_std: {choice: [[0.0, 0.0, 0.0], [0.3, 0.3, 0.1]]}
    truth.wind.seed: {choice: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}

triangle_robustness:
  description: >-
    The paper's triangle: payload mass and inertia, cable length, quad mass, mocap latency.
  samples: 200
  seed: 2
  parameters:
    truth.payload_mass_scale: {uniform: [0.8, 1.2]}
    truth.payload_inertia_scale: {uniform: [0.8, 1.2]}
    truth.cable_length_scale: {uniform: [0.9, 1.1]}
    truth.quad_mass_scale: {uniform: [0.9, 1.1]}
    mocap.latency_frames: {choice: [0, 1, 2, 3]}

delay_margin:
  description: >-
    Mocap latency (frames of 10 ms) against how fast the pilot flies (the leader model's
    natural frequency, rad/s, x y z): a grid, 36 flights per cell, each with the payload's
    mass off by up to 10 %, up to 5 ms of command jitter and seeded gusts of 0.2 m/s.
  samples: 36
  seed: 3
  parameters:
    mocap.latency_frames: {grid: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}
    leader.natural_frequency: {grid: [[0.5, 0.5, 0.75], [1.0, 1.0, 1.5], [1.5, 1.5, 2.25], [2.0, 2.0, 3.0]]}
    truth.payload_mass_scale: {uniform: [0.9, 1.1]}
    truth.command_jitter_s: {uniform: [0.0, 0.005]}
    truth.wind.gust_std: {choice: [[0.2, 0.2, 0.05]]}
    truth.wind.seed: {choice: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]}

region_of_attraction:
  description: >-
    Hover at 1 m, every cable tilted from its hover direction by a growing angle and the
    payload by up to 10 deg, each about a random horizontal axis (truth.seed); 10 s to
    recover. The report gives the largest cable tilt recovered with 95 % confidence.
    Fly it on two_quad_rod_airborne or three_quad_triangle_airborne.
  samples: 20
  seed: 5
  parameters:
    truth.initial_cable_angle_deg: {grid: [5, 10, 15, 20, 25, 30, 40]}
    truth.initial_payload_angle_deg: {uniform: [0.0, 10.0]}
    truth.seed: {choice: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30]}
    pilot.waypoints: {choice: [[]]}
    simulation.duration: {choice: [10.0]}
  region_of_attraction: {parameter: truth.initial_cable_angle_deg, recovered_error: 0.01, rate: 0.8}

any_pilot:
  description: >-
    The envelope's adversary (docs/envelope.md): a pilot slamming every stick (roll, pitch,
    yaw, throttle) to full deflection one way or the other, or back to the centre, in holds
    of 0.2 to 2 s for 20 s (pilot.kind random_sticks, a new sequence per sample), then letting
    go. Fly it on two_quad_rod_airborne and three_quad_triangle_airborne (in the air) and on
    two_quad_rod and three_quad_triangle (from the floor: the sticks start when PAC/CAC
    engage). A quarter of the flights are on the Drake engine (the choice lists it once in
    four). The report counts the crashes and every envelope limit broken.
  samples: 260
  seed: 11
  parameters:
    pilot.kind: {choice: [random_sticks]}
    pilot.random_sticks.seed: {integers: [0, 999999]}
    simulation.engine: {choice: [compiled, compiled, compiled, drake]}

rounding:
  description: >-
    Whether a verdict hangs on rounding: the scenario flown 20 times, each start (hover or
    floor) with the payload nudged by 1e-9 m in a seeded direction, as another CPU's last
    bits would. Every flight should end the same way (all fly, or all crash at the same
    moment); the report's spread of each metric shows how far 1e-9 carries. Fly it on each
    of the paper's scenarios.
  samples: 20
  seed: 13
  parameters:
    truth.initial_nudge_m: {choice: [1.0e-9]}
    truth.seed: {integers: [0, 999999]}
