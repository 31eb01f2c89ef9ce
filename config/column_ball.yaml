# Fig. 8 of Imagire et al. 2009: a column of 2048 elements hit by a rigid ball.
edem_node:
  ros__parameters:
    description: "Fig. 8: 2048-element concrete column (r 0.13 m, 1.5 m tall, r = 0.017 m) hit at 1.0 m by a rigid steel ball (r 0.12 m, 15 m/s); C_B scaled x0.004 for effect"
    dt: 3.996802557953637e-05      # s (417 substeps per 60 Hz frame; 1.2x the old 500: docs/sleeping.md)
    frame_rate: 60.0               # Hz
    duration: 2.0                  # s
    gravity: [0.0, 0.0, -9.81]     # m/s^2
    seed: 3
    floor: {height: 0.0, half_size: 5.0}
    objects: [column, ball]
    column:
      shape: cylinder
      radius: 0.13                 # m
      height: 1.5                  # m
      center: [0.0, 0.0, 0.75]     # m: standing on the floor
      material: concrete
      elements: 2048
      element_radius: 0.017        # m
      material_overrides:
        c_b_scale: 0.004           # for effect, as in wall_ball.yaml
    ball:
      shape: sphere
      kind: rigid
      radius: 0.12                 # m
      center: [0.0, -0.45, 1.0]    # m
      velocity: [0.0, 15.0, 0.0]   # m/s
      material: steel              # 57 kg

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
