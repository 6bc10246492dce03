from glob import glob

from setuptools import find_packages, setup

package_name = "acrl_policy"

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
    description=(
        "The policy file format (weights + JSON, no pickle) and the policy node "
        "serving expert or distilled policies."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "policy_node = acrl_policy.policy_node:main",
            "task_policy_node = acrl_policy.task_policy_node:main",
        ],
    },
)
