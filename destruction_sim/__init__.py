"""destruction_sim: fast destruction simulation with dust and fine debris (Imagire et al. 2009) as a ROS 2 pipeline."""

__version__ = "0.1.0"
