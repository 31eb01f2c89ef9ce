# Fig. 6 of Imagire et al. 2009: a rigid ball shot through a 2048-element wall.
edem_node:
  ros__parameters:
    description: "Fig. 6: rigid steel ball (r 0.15 m, 20 m/s) through a 2048-element concrete wall 1.0 x 1.0 x 0.08 m (r = 0.017 m); the ball passes, a hole opens, the rest stays joined; C_B scaled x0.004 for effect"
    dt: 3.996802557953637e-05      # s (417 substeps per 60 Hz frame, 1.2x the old 500: docs/sleeping.md; measured critical step 8.8e-5 s)
    frame_rate: 60.0               # Hz
    duration: 1.5                  # s
    gravity: [0.0, 0.0, -9.81]     # m/s^2
    seed: 1
    floor: {height: 0.0, half_size: 5.0}
    objects: [wall, ball]
    wall:
      shape: box
      size: [1.0, 0.08, 1.0]       # m: 1.0 wide (x), 0.08 thick (y), 1.0 tall (z)
      center: [0.0, 0.0, 0.5]      # m: standing on the floor
      material: concrete
      elements: 2048
      element_radius: 0.017        # m
      material_overrides:
        # Scaled for effect (docs/paper_notes.md): with the physical C_B = 39.7 * 12 J kg^-1 m^0.5 an
        # r = 0.017 m element shatters only above ~3.7 kJ/kg, which the softened pore springs
        # (~0.2 J each at break) never store; 0.004 puts the threshold at ~15 J/kg, reached
        # only by elements next to the impact.
        c_b_scale: 0.004
    ball:
      shape: sphere
      kind: rigid                  # one large element
      radius: 0.15                 # m
      center: [0.0, -0.4, 0.5]     # m
      velocity: [0.0, 20.0, 0.0]   # m/s
      material: steel              # density 7850 kg/m^3 -> 111 kg

# The other nodes, for a graph started by hand (ros2 run destruction_sim NODE --ros-args
# --params-file this file): they run on the simulation clock edem_node publishes on /clock,
# and the recorder acks frames, so it joins the offline lockstep and records every frame.
debris_node:
  ros__parameters:
    use_sim_time: true
dust_node:
  ros__parameters:
    use_sim_time: true
render_node:
  ros__parameters:
    use_sim_time: true
viz_node:
  ros__parameters:
    use_sim_time: true
bag_recorder:
  ros__parameters:
    use_sim_time: true
    ack: true
