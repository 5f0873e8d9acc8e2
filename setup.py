"""Install the two source trees as one import namespace.

``shared/eha/`` is the package ``eha`` (the common library) and
``services/eha/services/`` is ``eha.services``: every file's path below
``shared/`` or ``services/`` is its import name. Metadata and dependencies are
in pyproject.toml.
"""

from setuptools import find_packages, setup


def _packages(prefix: str, directory: str) -> list[str]:
    return [prefix] + [f"{prefix}.{name}" for name in find_packages(directory)]


setup(
    packages=_packages("eha", "shared/eha") + _packages("eha.services", "services/eha/services"),
    package_dir={"eha": "shared/eha", "eha.services": "services/eha/services"},
)
