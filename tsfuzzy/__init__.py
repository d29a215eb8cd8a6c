"""Plumbing every stage shares: errors and exit codes, the command-line wrapper, atomic output.

* :mod:`tsfuzzy.errors` — :class:`ToolchainError` and the exit code of each kind (docs/design.md).
* :mod:`tsfuzzy.cli` — the argument parser, ``run(main)`` (error → message + exit code), ``--set``.
* :mod:`tsfuzzy.fileio` — JSON formatting and writes that leave earlier outputs intact.
* :mod:`tsfuzzy.defaults` — defaults more than one stage applies to a model file (the sample period).
* :mod:`tsfuzzy.sensing` — the measurement chain's formulas more than one stage evaluates (the filter pole).

Its library modules import no stage, so every stage (modelgen → lmi → codegen → harness →
experiment) may import them; ``python -m tsfuzzy`` / the ``tsfuzzy`` command (:mod:`tsfuzzy.__main__`)
is the one exception: it runs the stages, importing each one inside the function that runs it.
"""
