from setuptools import find_packages, setup

package_name = "agv_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", ["config/recorder_node.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ATS/AGV motion-control developers",
    maintainer_email="agv-dev@example.org",
    description="Running the ATS/AGV stack: closed loop, graph runner, recorder, inspection.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["recorder_node = agv_bringup.recorder:main",
                                      "composed_graph = agv_bringup.composed:main"]},
)
