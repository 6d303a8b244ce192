from setuptools import find_packages, setup

package_name = "agv_common"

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
    description="Shared node-side utilities of the ATS/AGV stack.",
    license="Apache-2.0",
)
