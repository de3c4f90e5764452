# A lab's network for the paper's experiment, as a scenario file: two drones (or their
# bridges) and the mocap on the lab's own network 10.42.0.0/24, the ground station at .2.
# (Not 192.168.4.0/24: that is every PlutoX's own WiFi network, and a machine on both
# would not know which to route to.) Copy it, edit the
# addresses, and fly with
#   qpdrake simulate --scenario_file hardware/lab_network.yaml --scenario_name two_quad_rod_lab ...
# Each PlutoX is a WiFi access point at 192.168.4.1, so each drone's bridge runs on its own
# small computer joined to that drone's WiFi and to the lab network (10.42.0.11 and .12):
#   qpdrake pluto-bridge --scenario_file lab_network.yaml --scenario_name two_quad_rod_lab --drone 0
# (--drone 1 on the other), and the mocap bridge on the ground station:
#   qpdrake mocap-bridge --scenario_file lab_network.yaml --scenario_name two_quad_rod_lab \
#       --config my_mocap.yaml          (from hardware/mocap.example.yaml)
# docs/hardware.md says what each field does; qpdrake/link/settings.py documents them all.
two_quad_rod_lab:
  description: The paper's rod experiment on real drones over the lab network.
  system: {preset: paper_rod, cable_length: 0.5}
  leader: {feedback: leader_position, natural_frequency: [1.0, 1.0, 1.5], damping: [0.9, 0.9, 0.9]}
  target: [0.0, 0.0, 1.0]
  vehicles: hardware
  hardware:
    ground_address: "10.42.0.2:14550"     # this machine, on the drones' network
    allow_network: true                     # listen beyond loopback (a real lab only)
    mocap_address: "10.42.0.2:14570"      # the mocap bridge (qpdrake mocap-bridge) runs here too
    drones:
      # address: where its bridge listens; pluto_address: the PlutoX, seen from that bridge;
      # profile: its stick mapping (relative to this file), one per drone once calibrated.
      - {address: "10.42.0.11:14555", system_id: 1,                   # leader (quad 0)
         pluto_address: "192.168.4.1:23", profile: profiles/plutox.yaml}
      - {address: "10.42.0.12:14555", system_id: 2,                   # follower
         pluto_address: "192.168.4.1:23", profile: profiles/plutox.yaml}
    # Not in the repository: create it with `qpdrake keygen ~/.qpdrake/lab.key` and copy
    # it to each drone bridge over a trusted channel.
    key_file: ~/.qpdrake/lab.key
    arming: prompt
  simulation: {duration: 30.0}
