"""``ehpv vm run -- CMD`` and the script ``python3 -m tools.commands.vm test|run``.

The SocketCAN test VM (:mod:`tools.hil.vcan_vm`): ``test`` runs the vcan-marked tests directly
where vcan exists, else inside the VM; ``run`` any command in the VM.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from dbc.errors import ConfigError
from tools.hil.vcan_vm import (
    DEFAULT_CPUS,
    DEFAULT_MEMORY,
    DEFAULT_TIMEOUT,
    run_in_vm,
    run_vcan_tests,
    warm_numba_cache,
)


@click.command(
    "run",
    context_settings={"ignore_unknown_options": True, "allow_interspersed_args": False},
)
@click.option(
    "--timeout", type=float, default=DEFAULT_TIMEOUT, show_default=True, help="s, boot + command"
)
@click.option("--memory", default=DEFAULT_MEMORY, show_default=True, help="guest memory (qemu -m)")
@click.option("--cpus", type=int, default=DEFAULT_CPUS, show_default=True)
@click.option(
    "--out",
    "outdir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="host directory the guest may write ($EHPV_VM_OUT inside)",
)
@click.option("--warm/--no-warm", default=True, help="compile the plant's numba cache first")
@click.argument("command", nargs=-1, type=click.UNPROCESSED, required=True)
def vm_run_cmd(
    timeout: float,
    memory: str,
    cpus: int,
    outdir: Path | None,
    warm: bool,
    command: tuple[str, ...],
) -> None:
    """Boot the vcan VM and run COMMAND inside as root (vcan0 = tractor, vcan1 = steering I/O).

    Example: ehpv vm run -- candump -n 1 vcan0
    """
    if warm:
        warm_numba_cache()
    res = run_in_vm(list(command), timeout=timeout, memory=memory, cpus=cpus, outdir=outdir)
    click.echo(f"ehpv-vm: {res.wall_s:.1f} s wall", err=True)
    if res.status is None:
        raise ConfigError(f"vcan VM: {res.detail}")
    sys.exit(res.status)


@click.group()
def main() -> None:
    """SocketCAN test VM: `test` runs the vcan-marked tests, `run -- CMD` any command."""


@main.command("test", context_settings={"ignore_unknown_options": True})
@click.option("--timeout", type=float, default=DEFAULT_TIMEOUT, show_default=True)
@click.argument("pytest_args", nargs=-1, type=click.UNPROCESSED)
def test_cmd(timeout: float, pytest_args: tuple[str, ...]) -> None:
    """Run `pytest -m vcan` directly where vcan exists, else inside the VM."""
    sys.exit(run_vcan_tests(list(pytest_args), timeout=timeout))


main.add_command(vm_run_cmd)


if __name__ == "__main__":
    try:
        main(standalone_mode=True)
    except ConfigError as exc:
        click.echo(f"ehpv: error: {exc}", err=True)
        sys.exit(2)
