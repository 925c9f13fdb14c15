"""``ehpv effects``: the catalogue of model extensions the diagnosis can switch on.

Read from ``plant.effects.CATALOGUE``: each effect's name, parameters (name, unit, range),
physical meaning and the residual signature the diagnosis looks for. JSON::

    [{"name", "parameters": [{"name", "unit", "min", "max"}], "signature", "meaning", "channels"}]
"""

from __future__ import annotations

import json

import click

from plant.effects import CATALOGUE


def catalogue_json() -> list[dict]:
    """The catalogue as plain data (engineering units, as on the command line)."""
    return [
        {
            "name": e.name,
            "parameters": [
                {"name": p.name, "unit": p.unit, "min": p.min, "max": p.max} for p in e.params
            ],
            "signature": e.signature,
            "meaning": e.meaning,
            "channels": list(e.channels),
        }
        for e in CATALOGUE.values()
    ]


@click.command("effects")
@click.option("--json", "as_json", is_flag=True, help="Print the catalogue as JSON.")
def effects_cmd(as_json: bool) -> None:
    """List the effects the model can be extended with, their parameters and signatures."""
    cat = catalogue_json()
    if as_json:
        click.echo(json.dumps(cat, indent=2))
        return
    for e in cat:
        pars = ", ".join(
            f"{p['name']} [{p['unit']}] {p['min']:g}..{p['max']:g}" for p in e["parameters"]
        )
        click.echo(f"{e['name']}: {pars}")
        if e["channels"]:
            click.echo(f"    channel: one of {', '.join(e['channels'])}")
        click.echo(f"    meaning:   {e['meaning']}")
        click.echo(f"    signature: {e['signature']}")
