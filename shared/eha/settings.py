"""Validated service settings: defaults < config file < environment < command line.

Every service has a pydantic-settings class derived from :class:`ServiceSettings`
with ``extra="forbid"``: an unknown key in a file, in ``EHA_*`` variables or on
the command line is an error that names the key. Settings are built in ``main``,
never at import.

Environment variables use the prefix ``EHA_`` and ``__`` for nesting, e.g.
``EHA_ZENOH__RIG=bench2`` or ``EHA_ZENOH__CONNECT='["tcp/10.0.0.5:7447"]'``.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import Field
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from .zenoh_config import ZenohSettings

S = TypeVar("S", bound="ServiceSettings")


class ServiceSettings(BaseSettings):
    """Settings shared by every service."""

    model_config = SettingsConfigDict(
        extra="forbid", env_prefix="EHA_", env_nested_delimiter="__", validate_default=True
    )

    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    instance: str = Field(default="", description="instance name (default: the service name)")
    log_level: str = Field(default="INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")
    realtime_priority: int | None = Field(
        default=None, ge=1, le=99,
        description="SCHED_FIFO priority for the whole process (Linux; needs root or CAP_SYS_NICE)",
    )
    cpu_affinity: list[int] | None = Field(default=None, description="CPUs this process may run on")
    nice: int = Field(default=0, ge=0, le=19, description="niceness added to the process (POSIX; needs no "
                      "privilege): an observer at 10 leaves a shared core to the loop when both want it")
    yield_after_loop_message: bool = Field(
        default=False, description="after putting a loop message (sensor/raw, actuator/command) on Zenoh, give "
        "up the CPU once (sched_yield): for loop services in separate processes pinned to one core, whose peer "
        "then takes the message before this process's next work (docs/architecture.md, 'Separate processes on "
        "one core')")
    intra_process: bool = Field(
        default=True, description="services composed in one process hand each other messages as objects "
        "(eha.intraprocess); false: through Zenoh within the session")
    hop_trace_dir: Path | None = Field(
        default=None, description="record per-hop loop timestamps and write <dir>/<instance>.npz at exit"
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Command-line overrides arrive as init kwargs and beat the environment;
        # the file is merged below the environment by :func:`load_settings`.
        return (init_settings, env_settings)


def parse_override(item: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value``; the value is JSON if it parses as JSON, else a string."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"override {item!r} must look like section.key=value")
    try:
        value: Any = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return [part for part in key.strip().split(".") if part], value


def parse_scoped_override(item: str) -> tuple[str | None, list[str], Any]:
    """``[service:]a.b=value``: an override for every service, or only for the named one."""
    scope, sep, rest = item.partition(":")
    if sep and "=" not in scope and "." not in scope:
        if scope not in known_services():
            raise ValueError(f"override {item!r} names no such service {scope!r}; known: "
                             f"{', '.join(sorted(known_services()))}")
        return (scope, *parse_override(rest))
    return (None, *parse_override(item))


def _merge(base: dict[str, Any], path: list[str], value: Any) -> None:
    node = base
    for part in path[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ValueError(f"{'.'.join(path)}: {part!r} is not a section")
        node = child
    node[path[-1]] = value


def _deep_update(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _deep_update(base[key], value)
        else:
            base[key] = value
    return base


def known_services() -> set[str]:
    """Names of the installed services (``eha.services`` packages, ``_`` spelt ``-``)."""
    import pkgutil

    import eha.services

    return {m.name.replace("_", "-") for m in pkgutil.iter_modules(eha.services.__path__) if m.ispkg}


def process_services(config_file: Path) -> list[str]:
    """The services a deploy file composes into one process: ``[process] services = [...]``."""
    with open(config_file, "rb") as fh:
        process = tomllib.load(fh).get("process", {})
    names = process.get("services", []) if isinstance(process, dict) else None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{config_file}: [process] services must be a list of service names")
    unknown = sorted(set(names) - known_services())
    if unknown:
        raise ValueError(f"{config_file}: [process] services names no such service: {', '.join(unknown)}")
    return names


def _service_section(file_data: dict[str, Any], service: str | None) -> dict[str, Any]:
    """Split off ``[services.<name>]``: only the running service's table applies, on top of the file."""
    # [process] says which services share a process; it configures none of them.
    file_data.pop("process", None)
    sections = file_data.pop("services", {})
    if not isinstance(sections, dict):
        raise ValueError("[services] must be a table of service names")
    unknown = sorted(set(sections) - known_services())
    if unknown:
        raise ValueError(f"[services] names no such service: {', '.join(unknown)}; known: "
                         f"{', '.join(sorted(known_services()))}")
    own = sections.get(service, {}) if service else {}
    return _deep_update(file_data, own)


def load_settings(
    cls: type[S], config_file: Path | None = None, overrides: list[str] | tuple[str, ...] = (),
    service: str | None = None,
) -> S:
    """Build ``cls`` from a TOML file, the ``EHA_*`` environment and ``key=value`` overrides.

    The file is the lowest layer above the defaults; the environment overrides
    it; command-line overrides beat both.  One file can serve several services:
    its top-level tables apply to all of them, a ``[services.<name>]`` table
    only to the service ``service`` (``[services.io-bridge]``, ...), and so does an
    override written ``service:key=value``.  Every key
    that reaches a service is validated (unknown keys are errors), and so are
    the names under ``[services]``.
    """
    file_data: dict[str, Any] = {}
    if config_file is not None:
        with open(config_file, "rb") as fh:
            file_data = _service_section(tomllib.load(fh), service)
    cli_data: dict[str, Any] = {}
    for item in overrides:
        scope, path, value = parse_scoped_override(item)
        if scope is None or scope == service:
            _merge(cli_data, path, value)
    env_only = cls().model_dump(exclude_defaults=True) if file_data else {}
    # Env beats the file: apply the file, then whatever the environment set, then the CLI.
    data = _deep_update(_deep_update(file_data, env_only), cli_data)
    return cls(**data)
