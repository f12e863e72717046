"""An option name a command no longer takes, refused with the name that replaced it.

Every option name of the ``railcosim`` commands means one thing on all of them
(``--soil`` is a soil server's endpoint, ``--soil-preset`` a soil material preset,
``-o/--out`` the file a command writes). A name that meant something else on one
command is kept there, hidden from ``--help``, only to say which option to use
instead: a script written for the old name stops with exit status 2 and a message
naming the new option, rather than running with a value read some other way.
"""

from __future__ import annotations

import click

__all__ = ["renamed_option"]


def renamed_option(old: str, new: str, *, what: str):
    """A hidden option ``old`` that, when given, raises a :class:`click.UsageError` naming
    ``new``; ``what`` says what the new option takes ("the soil material preset")."""
    if not (old.startswith("--") and new.startswith("-")):
        raise ValueError(f"renamed_option: option names start with '-': {old!r}, {new!r}")

    def refuse(ctx: click.Context, param: click.Parameter, value: object) -> None:
        if value is not None:
            raise click.UsageError(
                f"{old} is not an option of this command any more: {what} is {new} "
                f"(e.g. {new} {value})", ctx=ctx)

    # A name of its own: the new option may keep the old one's (``--soil-preset`` -> soil).
    name = "renamed_" + old.lstrip("-").replace("-", "_")
    return click.option(old, name, type=str, default=None, hidden=True, expose_value=False,
                        callback=refuse, metavar="VALUE", help=f"Renamed: {new}.")
