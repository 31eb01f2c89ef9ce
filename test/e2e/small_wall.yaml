# A small scene for node tests: a 128-element wall and nothing else (impactors come
# from the spawn service or a PoseStamped stream).
edem_node:
  ros__parameters:
    description: "test scene: 128-element wall, 0.4 x 0.06 x 0.4 m"
    dt: 6.666666666666667e-05       # s (250 substeps per 60 Hz frame)
    frame_rate: 60.0
    duration: 1.0
    seed: 3
    floor: {height: 0.0, half_size: 2.0}
    objects: [wall]
    wall:
      shape: box
      size: [0.4, 0.06, 0.4]
      center: [0.0, 0.0, 0.2]
      material: concrete
      elements: 128
      element_radius: 0.02
