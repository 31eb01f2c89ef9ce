# Soak scene: the 128-element test wall hit again and again by the same steel ball
# (edem_node's impact_period_s), rendered small. test/e2e/test_soak.py runs it for 60 s of
# wall time in realtime mode; bench/soak.py runs it for 10 minutes.
edem_node:
  ros__parameters:
    description: "soak: 128-element wall, 0.4 x 0.06 x 0.4 m, a 0.05 m steel ball launched at it every 1 s"
    dt: 6.666666666666667e-05       # s (250 substeps per 60 Hz frame)
    frame_rate: 60.0
    duration: 60.0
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
      material_overrides:
        c_b_scale: 0.001
    impact_period_s: 1.0            # s of simulated time
    impact_origin: [0.0, -0.3, 0.2]
    impact_velocity: [0.0, 20.0, 0.0]
    impact_radius: 0.05
    impact_spread: 0.15             # m: the launches cover the wall
render_node:
  ros__parameters:
    width: 160
    height: 90
dust_node:
  ros__parameters:
    # 32^3 (~4 ms a frame) instead of the default 64^3 (~23 ms, a whole core in realtime mode, where
    # dust_node takes every frame it can): beside EDEM's core the 64^3 grid starved the debris, render
    # and recorder processes, and the latency the soak checks was the 2-core scheduler's noise
    resolution: 32
