"""Headless rendering of the destruction scene (Sect. 3.4, 4.4): eq. (8) cell meshes, debris,
volumetric dust (renderer.py, moderngl/EGL), video/contact sheets (video.py), RViz/Foxglove
messages (markers.py; imports message classes lazily, never rclpy).

Import the GL parts from ``destruction_sim.render.renderer``; this package import is cheap.
"""
__all__ = ["renderer", "camera", "video", "markers"]
