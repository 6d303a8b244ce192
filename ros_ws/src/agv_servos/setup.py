from setuptools import find_packages, setup

package_name = "agv_servos"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", ["config/servo_node.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ATS/AGV motion-control developers",
    maintainer_email="agv-dev@example.org",
    description="Drive and steer servo loops of the ATS/AGV.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["servo_node = agv_servos.node:main"]},
)
