"""eha-ftc: fault detection and fault-tolerant control for single-rod EHAs."""

# From a source checkout (PYTHONPATH=shared:services) the services tree
# services/eha/services/ joins this package; installed, both trees are one
# directory and this changes nothing.
__path__ = __import__("pkgutil").extend_path(__path__, __name__)

__version__ = "0.1.0"
