from glob import glob

from setuptools import find_packages, setup

package_name = "tlearn_agent"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.py"))),
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools", "numpy", "matplotlib", "tqdm", "tlearn_core", "tlearn_env",
                      "tlearn_ros"],
    zip_safe=True,
    maintainer="tlearn maintainers",
    maintainer_email="tlearn-maintainers@example.com",
    description="The ROS 2 learner nodes: t_learner, q_learner, skill_controller, "
                "batch_learner; composed (an env and its learners in one process).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "t_learner = tlearn_agent.executables:t_learner",
            "q_learner = tlearn_agent.executables:q_learner",
            "skill_controller = tlearn_agent.executables:skill_controller",
            "batch_learner = tlearn_agent.executables:batch_learner",
            "composed = tlearn_agent.executables:composed",
        ],
    },
)
