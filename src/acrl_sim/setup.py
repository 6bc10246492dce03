from glob import glob

from setuptools import find_packages, setup

package_name = "acrl_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (
            "share/" + package_name + "/config",
            glob("config/*.yaml") + glob("config/*.json") + glob("config/*.xml"),
        ),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="acrl developers",
    maintainer_email="acrl@example.com",
    description=(
        "World model of the A-CRL navigation task, gymnasium environments, the "
        "simulator node, the topic contract and the graph launcher."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = acrl_sim.sim_node:main",
            "task_sim_node = acrl_sim.task_sim_node:main",
            "record = acrl_sim.recorder:main",
            "play = acrl_sim.player:main",
            "reindex = acrl_sim.bag_recover:main",
            "foxglove_bridge = acrl_sim.foxglove_bridge:main",
            "key = acrl_sim.auth:main",
        ],
    },
)
