"""``eha secure init`` and ``eha secure check``: keys, certificates and credentials of a deployment."""

from __future__ import annotations

from pathlib import Path

import typer

from eha.cli.common import fail

app = typer.Typer(help="Keys, certificates and role credentials for a secure deployment (docs/security.md).",
                  no_args_is_help=True)


@app.command()
def init(
    directory: Path = typer.Argument(..., help="directory to write (created if missing)"),
    hosts: str = typer.Option("workstation,pi", help="host names, each optionally =ADDR[+ADDR...] for its "
                                                     "certificate's SAN, e.g. workstation=10.0.0.1,pi=10.0.0.2"),
    roles: str = typer.Option("", help="comma-separated roles (default: every role)"),
    days: int = typer.Option(825, min=1, max=3650, help="certificate validity [days]"),
    rig: str = typer.Option("eha", help="name put in the CA's common name"),
    force: bool = typer.Option(False, "--force", help="replace existing files"),
) -> None:
    """Create a private CA, a certificate + key per host and a password per role (usrpwd dictionary)."""
    from eha import security

    try:
        host_map = security.parse_hosts(hosts)
        role_list = [r.strip() for r in roles.split(",") if r.strip()] or None
        written = security.init_directory(directory, host_map, role_list, force=force, days=days, rig=rig)
    except (ValueError, FileExistsError) as exc:
        fail(str(exc), code=2)
    for path in written:
        typer.echo(f"  {oct(path.stat().st_mode & 0o777)[2:]}  {path}")
    typer.echo(f"wrote {len(written)} files. Copy to each host only its own files (docs/security.md); "
               f"keep {directory / security.CA_KEY} offline.")


@app.command()
def check(
    directory: Path = typer.Argument(..., help="directory written by `eha secure init`"),
    warn_days: int = typer.Option(30, min=0, help="warn when a certificate expires within this many days"),
) -> None:
    """Validate a directory: expiry, SAN, signatures, key pairs, file permissions."""
    from eha import security

    errors, warnings = security.check_directory(directory, warn_days=warn_days)
    for finding in warnings:
        typer.secho(f"warning: {finding}", fg=typer.colors.YELLOW)
    for finding in errors:
        typer.secho(f"error: {finding}", fg=typer.colors.RED, err=True)
    if errors:
        raise typer.Exit(1)
    typer.echo(f"{directory}: ok")


@app.command()
def acl(rig: str = typer.Option("sim", help="rig name")) -> None:
    """Print the hub's access-control block (Zenoh JSON5) generated from the role table."""
    from eha import security

    typer.echo(security.dump_json5(security.access_control(rig)))
