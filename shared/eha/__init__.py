"""eha-ftc: fault detection and fault-tolerant control for single-rod EHAs."""

import os as _os

# From a source checkout (PYTHONPATH=shared:services) the services tree
# services/eha/services/ joins this package; installed, both trees are one
# directory and this changes nothing.
__path__ = __import__("pkgutil").extend_path(__path__, __name__)

__version__ = "0.1.0"

# A process started by eha.processes.spawn (a service under `eha up`, a test, a
# benchmark) binds its life to its parent as early as it can: here.
if "EHA_PARENT_PID" in _os.environ:
    from .processes import die_with_parent as _die_with_parent

    _die_with_parent()
