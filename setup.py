"""Packages found, not listed. `cli/` and `external/` stay top-level folders of the
repository (the design card) and install under the project's name, as momdp_gen.cli
and momdp_gen.external, so site-packages gets no generic top-level `cli`. Everything
else is in pyproject.toml."""
from setuptools import find_packages, setup

MAPPED = {"momdp_gen.cli": "cli", "momdp_gen.external": "external"}
packages = find_packages(include=["momdp_gen", "momdp_gen.*"])
for name, folder in MAPPED.items():
    packages += [name] + [f"{name}.{sub}" for sub in find_packages(folder)]
setup(packages=packages, package_dir=MAPPED)
