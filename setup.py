"""ament_python package destruction_sim.

`colcon build` installs every node as a console script in lib/destruction_sim/ (where
`ros2 run destruction_sim <node>` looks), the ament index marker, package.xml, the scene
configs and their meshes under share/destruction_sim/, and the package's non-Python files
(the shaders) next to its modules. A plain install copies only what is declared here
(`--symlink-install` hides a missing entry): test/test_package_layout.py checks that every
file under render/shaders/ and config/ is declared.
"""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "destruction_sim"

# One console script per node (ros2/examples style) plus the dsim command.
NODES = {
    "edem_node": "destruction_sim.nodes.edem_node:main",
    "debris_node": "destruction_sim.nodes.debris_node:main",
    "dust_node": "destruction_sim.nodes.dust_node:main",
    "render_node": "destruction_sim.nodes.render_node:main",
    "viz_node": "destruction_sim.nodes.viz_node:main",
    "bag_recorder": "destruction_sim.nodes.bag_recorder:main",
    "bag_player": "destruction_sim.nodes.bag_player:main",
}
TOOLS = {
    "dsim": "destruction_sim.cli.dsim:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    package_data={PACKAGE: ["render/shaders/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", sorted(glob("config/*.yaml"))),
        # meshes the scenes name (mesh_file, relative to the scene file)
        ("share/" + PACKAGE + "/config/meshes", sorted(f for f in glob("config/meshes/*") if os.path.isfile(f))),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="destruction_sim developers",
    description="Destruction simulation with dust and fine debris as a ROS 2 pipeline",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{k} = {v}" for k, v in {**NODES, **TOOLS}.items()],
    },
)
