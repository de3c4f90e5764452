# Mocap bridge configuration: an EXAMPLE for the paper's rod experiment (Vicon, two PlutoX).
# Copy it, edit it for your lab, keep the copy next to your scenario file.
#
# Run it:  .venv/bin/qpdrake mocap-bridge --scenario_file hardware/lab_network.yaml \
#               --scenario_name lab_two_quad_rod --config my_mocap.yaml [--output_dir out/mocap]
#
# The mocap bridge (qpdrake/bridges/mocap_bridge.py) is built on the PyPI package
# `motioncapture` (one Python API over Vicon, OptiTrack, Qualisys, VRPN and a mock
# stream). Each frame it reads every rigid body's pose from the mocap software and sends
# the ground station one ATT_POS_MOCAP per body: MAVLink 2, signed, over UDP, exactly
# what `qpdrake hwsim` sends in rehearsals (docs/hardware.md, "The wire"). The ground
# knows which body a message is by its sender component id:
#   component 1 = the payload, component 2 + i = quad i (2 = quad 0, the leader; 3 = quad 1).

mocap:
  backend: vicon                # motioncapture backend: vicon | optitrack | qualisys | vrpn | mock
  hostname: "192.168.10.5"      # the mocap server (the PC running Vicon Tracker, Motive, QTM, or the VRPN server),
                                #   passed to motioncapture as its "hostname" option
  options: {}                   # other motioncapture options, text values (qualisys: {port: "22222"};
                                #   mock: {rigid_bodies: "name(x,y,z,qw,qx,qy,qz);..."}, fixed bodies)
  connect_timeout_s: 5.0        # give up with an error naming the hostname if the server has not answered, s
                                #   (motioncapture's vicon and optitrack backends can wait forever on connect
                                #   when no server answers, so the bridge puts this timeout around it)
  rate_hz: 100                  # frame rate the mocap software streams at, Hz (set it there); must equal the
                                #   scenario's mocap.rate_hz (100), which the ground uses to count lost frames
  up_axis: z                    # the stream's vertical axis: z (Vicon, Qualisys, Motive set to "Z up") or y
                                #   (Motive's default); the bridge converts y-up to z-up (notes below)
  stale_after_s: 0.1            # no frame for this long is logged as a stale stream (and its end), s
  feed_address: ""              # backend mock only, for rehearsals: take the mock's bodies frame by frame from
                                #   `qpdrake hwsim` with hwsim.mocap_output: feed (same "IPv4:port" as
                                #   hwsim.mocap_feed_address); empty = the fixed bodies of options.rigid_bodies

# Which rigid body in the mocap software is which body of the scenario. Names are exactly
# as defined in the mocap software (case and spaces count).
rigid_bodies:
  payload: rod                  # the payload -> sent as component 1
  quads: [pluto1, pluto2]       # quad 0 (the leader) -> component 2, quad 1 (follower) -> component 3, in quad order

# The MAVLink side (where the bridge sends from and to, the mocap's system id, the signing
# key) is NOT here: `qpdrake mocap-bridge` takes it from the same scenario file as the
# ground (--scenario_file, its `hardware:` fields mocap_address, ground_address,
# mocap_system_id, key_file, signing, allow_network), so the two cannot disagree.

# Notes
#
# Names. Define one rigid body per object in the mocap software before the flight, and
# copy its name here exactly. With Vicon, motioncapture looks the pose up as the subject's
# segment of the same name, which is how Vicon Tracker names an object's single segment.
# A body the mocap cannot see (occluded, or a misspelt name) gives no pose: the bridge
# then sends nothing for it, never the last pose again with a new time, so the ground's
# watchdog sees a stale body after hardware.pose_timeout_s (0.1 s) and lands everyone.
#
# World frame (the mocap's origin and axes, set when the lab calibrates the mocap):
# - z up, x and y horizontal, right-handed, metres. motioncapture's Vicon backend asks
#   Vicon for z-up axes and converts millimetres to metres; check any backend once with
#   a tape measure (move a body 1 m along x: x changes by 1.00).
# - The origin on the floor (z = 0 at floor level), where the payload starts: the
#   scenario's target (e.g. [0, 0, 1]: 1 m above the origin), its waypoints and
#   hardware.touchdown_height_m (0.05 m: "the payload is down") are all measured from
#   it. The paper's plan (two_quad_rod) flies a 2 m square from the origin toward +x
#   and +y: the flight area must hold it with a margin all round.
# - OptiTrack Motive streams y-up by default. Either set Motive's streaming "Up Axis" to
#   "Z Up" (simplest; then up_axis: z), or leave it and set up_axis: y, and the bridge
#   turns every pose by +90 deg about x: p' = C p and R' = C R C^T with
#   C = [[1, 0, 0], [0, 0, -1], [0, 1, 0]] (y-up x, y, z -> z-up x, -z, y). Check VRPN
#   servers too: VRPN streams whatever axes the mocap software behind it uses.
#
# Body frames (each rigid body's own origin and axes, set in the mocap software; check
# them in its 3-D view, with the body level):
# - the payload: origin at its centre of mass (the middle of the rod), x along the rod
#   toward the end quad 0 (the leader, "pluto1") hangs from, z up. The rod's
#   attachment points are then at x = +0.30 m (quad 0) and x = -0.30 m (quad 1), as in
#   the preset (qpdrake/model/presets.py, mdf_strip_payload).
# - each quad: origin at its centre of mass, x toward its nose (the direction its
#   firmware calls forward), y to its left, z up. The model hangs the cable from the
#   quad's centre of mass, so the scenario's cable length is measured from there
#   (calibration.md, step 1). A quad's x axis that does not point where its firmware
#   thinks forward is will make the ground's roll and pitch commands act on the wrong axes.
#
# Time stamps. Every body of one frame gets the same capture time: the bridge's clock
# when the frame arrived (motioncapture's Python API gives no frame time), and times
# only grow. The ground needs a steady clock, not a synchronised one: it measures
# the offset between the clocks itself (docs/hardware.md, "HardwareVehicles").
#
# When the ground refuses the poses (its error at start-up, and metrics.json
# link.rejected, name the cause):
# - "nothing from: payload pose (ATT_POS_MOCAP from ...)": no pose arrived within
#   hardware.connect_timeout_s: the bridge is not running, sends elsewhere, or sees nothing;
# - foreign_address: the bridge sends from an address other than hardware.mocap_address;
# - unsigned / bad_signature: signing off, or a different key file;
# - spoofed_source: mocap_system_id differs from hardware.mocap_system_id;
# - invalid_content: a NaN, a non-unit quaternion, a position beyond 1 km, or a
#   component id with no body (more quads here than in the scenario).
