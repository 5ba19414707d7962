"""``python -m sff ...`` is the ``sff`` command."""

from sff.scenarios.cli import command

command()
