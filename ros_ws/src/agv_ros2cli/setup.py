from setuptools import find_packages, setup

package_name = "agv_ros2cli"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ATS/AGV motion-control developers",
    maintainer_email="agv-dev@example.org",
    description="A ros2 command for environments without ros2cli (run, pkg, node, topic, service, param, "
                "interface, bag), built on rclpy, ament_index and rosbags.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["ros2 = agv_ros2cli.cli:main"]},
)
