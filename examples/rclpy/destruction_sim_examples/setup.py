"""destruction_sim_examples: `ros2 run destruction_sim_examples <example>`."""
from setuptools import setup

PACKAGE = "destruction_sim_examples"
EXAMPLES = ("damage_summary", "impactor_path", "spawn_impactor")

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="destruction_sim developers",
    description="Examples of other software using destruction_sim's topics and services",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{e} = {PACKAGE}.{e}:main" for e in EXAMPLES]},
)
