"""Options and helpers shared by the ``eha`` sub-commands."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from eha.keys import DEFAULT_HUB, Keys

if TYPE_CHECKING:
    from eha.zenoh_config import ZenohSettings


#: Context settings of a command with a numeric argument: ``-5`` is read as the value
#: (and meets its range check) instead of being refused as an unknown option.
NUMBER_ARGUMENT = {"ignore_unknown_options": True}


@dataclass
class Target:
    """Which rig, reached through which endpoint."""

    rig: str
    hub: str
    secure_dir: Path | None = None
    secure_host: str | None = None
    user: str = "operator"

    @property
    def keys(self) -> Keys:
        return Keys(self.rig)

    def zenoh(self) -> ZenohSettings:
        from eha.zenoh_config import ZenohSettings

        try:
            if self.secure_dir is None:
                return ZenohSettings(rig=self.rig, connect=[self.hub])
            from eha.zenoh_config import SecuritySettings

            if not self.secure_host:
                raise ValueError("--secure-dir needs --secure-host (this machine's certificate name)")
            security = SecuritySettings(enabled=True, directory=self.secure_dir, host=self.secure_host,
                                        user=self.user)
            return ZenohSettings(rig=self.rig, connect=[self.hub], mode="client", security=security)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from exc


def target(ctx: typer.Context) -> Target:
    obj = ctx.find_root().obj
    if not isinstance(obj, Target):
        return Target(rig="sim", hub=DEFAULT_HUB)
    return obj


def fail(message: str, code: int = 1) -> None:
    typer.secho(message, fg=typer.colors.RED, err=True)
    raise typer.Exit(code)
