"""Sphinx configuration of the sb3-symvd documentation (MyST Markdown, autodoc, the furo theme).

Build (warnings are errors, as in CI): ``python -m sphinx -W --keep-going -b html docs docs/_build/html``.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # document the checkout, not an installed copy

import sb3_symvd  # noqa: E402

project = "sb3-symvd"
author = "sb3-symvd contributors"
copyright = "sb3-symvd contributors"
release = version = sb3_symvd.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3  # `[text](page.md#a-heading)` links resolve to the heading's slug

autodoc_member_order = "bysource"
autodoc_typehints = "description"  # types next to each :param:, not in a 40-parameter signature line
autodoc_class_signature = "separated"
autodoc_default_options = {"show-inheritance": True}
html_theme = "furo"
html_title = f"sb3-symvd {release}"
html_static_path = ["_static"]
html_css_files = ["custom.css"]
html_show_sourcelink = False


def _sac_parameter_fields() -> dict[str, list[str]]:
    """``name -> lines`` of every ``:param name:`` field of SB3's ``SAC`` docstring (continuation lines included;
    ``:ref:`` roles to SB3's own docs turned into plain text, as those labels are not in these docs)."""
    import inspect
    import re

    from stable_baselines3 import SAC

    fields: dict[str, list[str]] = {}
    current = None
    for line in inspect.cleandoc(SAC.__doc__).splitlines():
        match = re.match(r":param (\w+):", line)
        if match:
            current = match.group(1)
            fields[current] = []
        elif not line.startswith(" "):
            current = None
        if current is not None:
            fields[current].append(re.sub(r"\s*See :ref:`[^`]*`", "", line))
    return fields


def add_sac_parameters(app, what, name, obj, options, lines) -> None:
    """SymVDSAC's entry lists SAC's parameters too, as sb3-contrib's TQC page does: SB3's own ``:param`` text for each
    constructor parameter SymVDSAC's docstring leaves to SAC, with SymVDSAC's default where it differs from SAC's."""
    import inspect

    from stable_baselines3 import SAC

    if what != "class" or not (isinstance(obj, type) and issubclass(obj, sb3_symvd.SymVDSAC)):
        return
    documented = {line.split(":")[1].split()[1] for line in lines if line.startswith(":param ")}
    ours = inspect.signature(obj).parameters
    sacs = inspect.signature(SAC).parameters
    added = []
    for parameter, field in _sac_parameter_fields().items():
        if parameter in documented or parameter not in ours or parameter.startswith("_"):
            continue
        field = list(field)
        if parameter in sacs and ours[parameter].default != sacs[parameter].default:
            ours_default, sacs_default = ours[parameter].default, sacs[parameter].default
            field[-1] += f" (SymVDSAC's default: ``{ours_default!r}``, SAC's ``{sacs_default!r}``)"
        added += field
    if added:  # one field list: SAC's fields go right after SymVDSAC's last one
        end = max(i for i, line in enumerate(lines) if line.startswith(":param "))
        while end + 1 < len(lines) and lines[end + 1].startswith(" "):
            end += 1
        lines[end + 1 : end + 1] = added


def setup(app):
    app.connect("autodoc-process-docstring", add_sac_parameters)
