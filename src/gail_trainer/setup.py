from glob import glob

from setuptools import find_packages, setup

package_name = "gail_trainer"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/sweeps", glob("config/sweeps/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="acrl developers",
    maintainer_email="acrl@example.com",
    description=(
        "Offline trainers: the A-CRL expert (SAC) and its GAIL distillation, and the evaluation."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "run_graph = gail_trainer.pipeline.run_graph:main",
            "train_expert = gail_trainer.expert.train_expert:main",
            "evaluate = gail_trainer.report.evaluate:main",
            "main_job = gail_trainer.pipeline.main_job:main",
            "generate_demos = gail_trainer.expert.generate_demos:main",
            "sweep = gail_trainer.pipeline.sweep:main",
            "train_gail = gail_trainer.distill.train_distilled:main_gail",
            "train_distilled = gail_trainer.distill.train_distilled:main",
            "task_job = gail_trainer.task_pipeline.job:main",
            "task_graph = gail_trainer.task_pipeline.graph:main",
            "distill_from_bags = gail_trainer.task_pipeline.bag_demos:main",
        ],
    },
)
