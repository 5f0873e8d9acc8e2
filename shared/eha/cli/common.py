"""Options and helpers shared by the ``eha`` sub-commands."""

from __future__ import annotations

from dataclasses import dataclass

import typer

from eha.keys import Keys
from eha.zenoh_config import DEFAULT_HUB, ZenohSettings


@dataclass
class Target:
    """Which rig, reached through which endpoint."""

    rig: str
    hub: str

    @property
    def keys(self) -> Keys:
        return Keys(self.rig)

    def zenoh(self) -> ZenohSettings:
        try:
            return ZenohSettings(rig=self.rig, connect=[self.hub])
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
