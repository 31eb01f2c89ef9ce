# A user's model: the Stanford bunny (config/meshes/bunny.obj, y up, arbitrary units) hit by a rigid ball.
edem_node:
  ros__parameters:
    description: "User model: the Stanford bunny (OBJ, y up, fitted to 0.7 m, 2048 concrete elements, radius derived) hit by a rigid steel ball (r 0.12 m, 12 m/s); C_B scaled x0.004 for effect"
    dt: 3.3333333333333335e-05     # s (500 substeps per 60 Hz frame)
    frame_rate: 60.0               # Hz
    duration: 1.5                  # s
    gravity: [0.0, 0.0, -9.81]     # m/s^2
    seed: 4
    floor: {height: 0.0, half_size: 5.0}
    objects: [bunny, ball]
    bunny:
      shape: mesh
      mesh_file: meshes/bunny.obj  # relative to this file
      orientation: [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]  # +90 deg about x: the file's y up -> z up
      fit_size: 0.7                # m: largest bounding-box side (the file has no units)
      center: [0.0, 0.0, 0.0]      # m: where the file's origin goes (its feet are at y = 0)
      material: concrete
      elements: 2048               # element_radius derived at packing fraction 0.55 (0.0164 m)
      material_overrides:
        c_b_scale: 0.004           # for effect, as in wall_ball.yaml
    ball:
      shape: sphere
      kind: rigid
      radius: 0.12                 # m
      center: [0.0, -0.55, 0.3]    # m
      velocity: [0.0, 12.0, 0.0]   # m/s
      material: steel
