"""``lmi`` stage: certified H∞ PDC tracking gains from a T-S descriptor model (docs/design.md §6–§9).

``python -m lmi build/<name>/model.json --out build/<name>`` writes ``design.json``; see
:mod:`lmi.synthesis` for the method and :mod:`lmi.options` for the ``[design]`` keys.
"""
from .options import DesignOptions, parse_design
from .synthesis import design

__all__ = ["DesignOptions", "parse_design", "design"]
