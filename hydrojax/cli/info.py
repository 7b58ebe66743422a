"""The plant's physics (``hydrojax info``): holding loads, valve bandwidth, modes."""

from hydrojax.cli import output
from hydrojax.cli import plant as cli_plant


def add_parser(sub, parents):
    """``hydrojax info``'s arguments."""
    i = sub.add_parser("info", parents=parents,
                       help="the plant's physics: holding loads, valve bandwidth, modes")
    i.set_defaults(func=run)
    return i


def run(args):
    """Print the plant's report; exit status 0."""
    from hydrojax.cli.plant_report import report

    plant = cli_plant.from_args(args)
    rep = {**plant.identity, **report(plant.params)}
    output.emit(args, rep, output.lines(rep))
    return 0
