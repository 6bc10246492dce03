from glob import glob

from setuptools import find_packages, setup

package_name = "dual_updater"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="acrl developers",
    maintainer_email="acrl@example.com",
    description=("Dual dynamics of A-CRL execution (Algorithm 2) and the dual updater node."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["dual_updater_node = dual_updater.dual_updater_node:main"],
    },
)
