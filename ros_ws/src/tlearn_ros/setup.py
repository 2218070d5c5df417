from setuptools import find_packages, setup

package_name = "tlearn_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "rosbags", "tlearn_core"],
    zip_safe=True,
    maintainer="tlearn maintainers",
    maintainer_email="tlearn-maintainers@example.com",
    description="The ROS 2 plumbing every tlearn node shares: QoS, parameters, message "
                "conversions, spinning, running a node, child processes; the recorder of bags.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "recorder = tlearn_ros.executables:recorder",
        ],
    },
)
