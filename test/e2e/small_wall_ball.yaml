# A small impact scene for process tests: a 128-element wall hit by a rigid ball in the
# first frames (springs break, elements fracture: events flow to every node).
edem_node:
  ros__parameters:
    description: "test scene: 128-element wall, 0.4 x 0.06 x 0.4 m, hit by a 0.06 m steel ball at 20 m/s"
    dt: 6.666666666666667e-05       # s (250 substeps per 60 Hz frame)
    frame_rate: 60.0
    duration: 1.0
    seed: 3
    floor: {height: 0.0, half_size: 2.0}
    objects: [wall, ball]
    wall:
      shape: box
      size: [0.4, 0.06, 0.4]
      center: [0.0, 0.0, 0.2]
      material: concrete
      elements: 128
      element_radius: 0.02
      material_overrides:
        c_b_scale: 0.0005
    ball:
      shape: sphere
      kind: rigid
      radius: 0.06
      center: [0.0, -0.15, 0.2]
      velocity: [0.0, 20.0, 0.0]
      material: steel
render_node:
  ros__parameters:
    width: 160
    height: 90
    # every frame from its own message: a restarted renderer draws what the first one did
    vertex_tolerance_px: 0.0
