"""Composition: several services in one process, one Zenoh session (``eha run simulator+controller``).

    python -m eha.compose simulator+controller --connect tcp/127.0.0.1:7447 --set simulator:rate_hz=1000
    python -m eha.compose --config deploy/local.toml        # the file's [process] services = [...]

The services are the unchanged service classes; :class:`eha.service.ServiceHost`
runs them. Which layout to choose is in docs/architecture.md ("Composition").
"""

from __future__ import annotations

import importlib
import inspect
import sys
import typing

from .service import Service, compose_main
from .settings import ServiceSettings, known_services

#: What ``eha up --compose`` puts into one process; every other service runs alone.
LAYOUTS = {
    "none": (),
    "fast-loop": ("simulator", "controller"),
    "all": ("simulator", "denoiser", "fault-detector", "controller", "recorder"),
}


def service_classes(name: str) -> tuple[type[Service], type[ServiceSettings]]:
    """The service class of ``eha.services.<name>`` and the settings class its constructor takes."""
    if name not in known_services():
        raise ValueError(f"no such service {name!r}; known: {', '.join(sorted(known_services()))}")
    module = importlib.import_module(f"eha.services.{name.replace('-', '_')}.service")
    for _, cls in inspect.getmembers(module, inspect.isclass):
        if issubclass(cls, Service) and cls.__module__ == module.__name__ and cls.name == name:
            settings_cls = typing.get_type_hints(cls.__init__)["settings"]
            return cls, settings_cls
    raise ValueError(f"eha.services.{name} defines no Service named {name!r}")


def parse_names(spec: str) -> list[str]:
    """``simulator+controller`` -> ``["simulator", "controller"]`` (each once, in the given order)."""
    names = [n.strip() for n in spec.split("+") if n.strip()]
    if not names or len(set(names)) != len(names):
        raise ValueError(f"{spec!r}: name each service once, joined by '+', e.g. simulator+controller")
    return names


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):
        spec = argv.pop(0)
    else:
        from pathlib import Path

        from .settings import process_services

        config = next((Path(argv[i + 1]) for i, a in enumerate(argv[:-1]) if a == "--config"), None)
        names = process_services(config) if config else []
        if not names:
            print("name the services (simulator+controller) or give --config FILE with [process] services = [...]")
            return 2
        spec = "+".join(names)
    try:
        classes = [service_classes(name) for name in parse_names(spec)]
    except ValueError as exc:
        print(exc)
        return 2
    return compose_main(classes, argv)


if __name__ == "__main__":
    sys.exit(main())
