from setuptools import find_packages, setup

package_name = "agv_vehicle"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["data/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        # The same file the loader reads from the package, also under share/ for users and ros2 tools.
        (f"share/{package_name}/config", [f"{package_name}/data/ats_agv.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ATS/AGV motion-control developers",
    maintainer_email="agv-dev@example.org",
    description="Shared ATS/AGV physics: parameters, tyre, kinematics, two-track body.",
    license="Apache-2.0",
)
