from glob import glob

from setuptools import find_packages, setup

package_name = "tlearn_env"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools", "numpy", "tlearn_core", "tlearn_ros"],
    zip_safe=True,
    maintainer="tlearn maintainers",
    maintainer_email="tlearn-maintainers@example.com",
    description="The ROS 2 environment nodes: an MDP (or K copies) behind the lock-step "
                "protocol.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "env_node = tlearn_env.executables:env_node",
            "batch_env = tlearn_env.executables:batch_env",
        ],
    },
)
