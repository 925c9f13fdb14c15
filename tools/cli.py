"""The ``ehpv`` command line: one lazy group, each subcommand in the module named after it.

Subcommands are imported only when invoked, so ``ehpv --help`` stays fast and a command's
heavy dependencies (numba, asammdf, dask) load only where they are used. Every error a user
can cause (:class:`dbc.errors.EhpvError`) ends in one line on stderr and exit status 2.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

import click

from dbc.errors import EhpvError, SignalError
from tools import interrupts

# name -> "module:attribute" of a click command, or a nested dict for a group.
COMMANDS: dict[str, str | dict[str, str]] = {
    "step": "tools.commands.step:step_cmd",
    "priority": "tools.commands.priority:priority_cmd",
    "demo": "tools.commands.demo:demo_cmd",
    "run": "tools.commands.run:run_cmd",
    "regress": "tools.commands.regress:regress_cmd",
    "simulate": "tools.commands.simulate:simulate_cmd",
    "effects": "tools.commands.effects:effects_cmd",
    "validate": "tools.commands.validate:validate_cmd",
    "diagnose": "tools.commands.diagnose:diagnose_cmd",
    "inputs": "tools.commands.inputs:inputs_cmd",
    "campaign": "tools.commands.campaign:campaign_cmd",
    "monitor": "tools.commands.monitor:monitor_cmd",
    "log": "tools.commands.log:log_cmd",
    "replay": "tools.commands.replay:replay_cmd",
    "dbc": {
        "check": "tools.commands.dbc:check_cmd",
    },
    "bench": {
        "plant": "tools.commands.bench_plant:bench_plant_cmd",
        "can": "tools.commands.bench_can:bench_can_cmd",
        "closed-loop": "tools.commands.bench_closed_loop:bench_closed_loop_cmd",
        "diagnose": "tools.commands.bench_diagnose:bench_diagnose_cmd",
        "hil": "tools.commands.bench_hil:bench_hil_cmd",
        "hil-steps": "tools.commands.bench_hil_steps:bench_hil_steps_cmd",
        "campaign": "tools.commands.bench_campaign:bench_campaign_cmd",
    },
    "hil": {
        "plant": "tools.commands.hil:hil_plant_cmd",
        "firmware": "tools.commands.hil:hil_firmware_cmd",
        "run": "tools.commands.hil:hil_run_cmd",
    },
    "vm": {
        "run": "tools.commands.vm:vm_run_cmd",
    },
}


def _available(target: str) -> bool:
    module = target.split(":", 1)[0]
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def __init__(self, *args, table: dict[str, str | dict[str, str]], **kwargs):
        super().__init__(*args, **kwargs)
        self.table = table

    def list_commands(self, ctx: click.Context) -> list[str]:
        names = []
        for name, target in self.table.items():
            if isinstance(target, dict):
                if any(_available(t) for t in target.values()):
                    names.append(name)
            elif _available(target):
                names.append(name)
        return sorted(names)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = self.table.get(cmd_name)
        if target is None:
            return None
        if isinstance(target, dict):
            return LazyGroup(name=cmd_name, table=target, help=f"ehpv {cmd_name} subcommands.")
        if not _available(target):
            return None
        module_name, attr = target.split(":", 1)
        cmd = getattr(importlib.import_module(module_name), attr)
        interrupts.raise_pending()  # a Ctrl-C a library swallowed while the command loaded
        return cmd


@click.group(
    cls=LazyGroup,
    table=COMMANDS,
    context_settings={"help_option_names": ["-h", "--help"]},
)
@click.version_option(package_name="ehpv")
def cli() -> None:
    """ehpv: soft-HIL simulator of a tractor's electrohydraulic automatic steering."""


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the CLI, turn user errors into one line and exit code 2."""
    interrupts.install()
    try:
        rv = cli.main(args=argv, prog_name="ehpv", standalone_mode=False)
    except SignalError as exc:  # the signal's own exit status (130 for SIGINT)
        click.echo(f"ehpv: {exc}", err=True)
        return 128 + exc.signum
    except EhpvError as exc:
        click.echo(f"ehpv: error: {exc}", err=True)
        return 2
    except (click.exceptions.Abort, KeyboardInterrupt):  # click turns Ctrl-C into Abort
        click.echo("ehpv: stopped by SIGINT", err=True)
        return 130
    except click.UsageError as exc:  # one line, like every other user error
        where = exc.ctx.command_path if exc.ctx is not None else "ehpv"
        click.echo(f"ehpv: error: {where}: {' '.join(exc.format_message().split())}", err=True)
        return 2
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
