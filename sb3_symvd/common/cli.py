"""What the package's command lines share: ``--help`` with defaults and plain-text descriptions."""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """``--help`` shows each flag's default (unless it is ``None`` or the help text names it already) and keeps the
    description's line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or "default" in text:
            return text
        return super()._get_help_string(action)


def plain(docstring: str | None) -> str:
    """A module docstring as ``--help`` text: the RST double backticks and ``:mod:``-style roles dropped."""
    text = (docstring or "").replace("``", "")
    for role in (":mod:", ":func:", ":class:", ":data:", ":meth:"):
        text = text.replace(role, "")
    return text.replace("`", "")
