from setuptools import find_packages, setup

package_name = "agv_hw_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", ["config/hw_bridge_node.yaml", "config/vehicle_emulator.yaml",
                                          "config/ats_agv_can.yaml", "config/agv_drive.eds",
                                          "config/agv_sensors.dbc", "config/sign_check.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ATS/AGV motion-control developers",
    maintainer_email="agv-dev@example.org",
    description="Bridge to the real ATS/AGV over CANopen (CiA 402 drives, DBC sensors) and its vehicle emulator.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["hw_bridge_node = agv_hw_bridge.node:main",
                                      "vehicle_emulator = agv_hw_bridge.emulator_node:main",
                                      "sign_check = agv_hw_bridge.sign_check_node:main"]},
)
