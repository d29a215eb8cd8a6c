"""Defaults that more than one stage applies to a model file, in a module that imports nothing heavy."""

DEFAULT_DT = 0.001  # s, [scenario].dt when the model file gives none (docs/design.md §1 default scenario)
