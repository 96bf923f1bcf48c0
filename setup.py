"""Package-dir mapping: drivers/, sim_backends/ and calibration/ install as tpc_hw.<name>.

Only the mapping lives here (setuptools cannot discover sub-packages of a remapped folder from
pyproject.toml alone); all metadata is in pyproject.toml.
"""

from setuptools import find_packages, setup

PACKAGE_DIRS = {
    "tpc_hw": "tpc_hw",
    "tpc_hw.drivers": "drivers",
    "tpc_hw.sim_backends": "sim_backends",
    "tpc_hw.calibration": "calibration",
}

packages = []
for package, folder in PACKAGE_DIRS.items():
    packages.append(package)
    packages += [f"{package}.{sub}" for sub in find_packages(folder)]

setup(packages=packages, package_dir=PACKAGE_DIRS)
