# Fig. 7 of Imagire et al. 2009: a fragile ball of 256 elements crumbles against a wall.
edem_node:
  ros__parameters:
    description: "Fig. 7: 256-element glass-like ball (r 0.14 m, 10 m/s) crumbles against a 2048-element concrete wall 1.0 x 1.0 x 0.08 m; C_B scaled for effect"
    dt: 3.996802557953637e-05      # s (417 substeps per 60 Hz frame; 1.2x the old 500: docs/sleeping.md)
    frame_rate: 60.0               # Hz
    duration: 1.5                  # s
    gravity: [0.0, 0.0, -9.81]     # m/s^2
    seed: 2
    floor: {height: 0.0, half_size: 5.0}
    objects: [wall, ball]
    wall:
      shape: box
      size: [1.0, 0.08, 1.0]       # m
      center: [0.0, 0.0, 0.5]      # m
      material: concrete
      elements: 2048
      element_radius: 0.017        # m
      material_overrides:
        c_b_scale: 0.004           # for effect (see wall_ball.yaml)
    ball:
      shape: sphere
      kind: edem                   # bonded elements: it can crumble
      radius: 0.14                 # m
      center: [0.0, -0.45, 0.55]   # m
      velocity: [0.0, 10.0, 0.0]   # m/s
      material: glass
      elements: 256
      element_radius: 0.017        # m
      material_overrides:
        c_b_scale: 0.004           # for effect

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
