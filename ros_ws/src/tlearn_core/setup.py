from setuptools import find_packages, setup

package_name = "tlearn_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    # llvmlite: the draw intrinsic (tlearn_core.draws) is written in its IR
    install_requires=["setuptools", "numpy", "numba", "llvmlite", "matplotlib", "tqdm"],
    zip_safe=True,
    maintainer="tlearn maintainers",
    maintainer_email="tlearn-maintainers@example.com",
    description="T-learning without ROS: the report's MDPs, the learning rules, the "
                "lock-step protocol and the experiments.",
    license="Apache-2.0",
)
