"""Defaults that more than one stage applies to a model file, in a module that imports nothing heavy."""

DEFAULT_DT = 0.001  # s, [scenario].dt when the model file gives none (docs/design.md §1 default scenario)
DEFAULT_TORQUE_LIMIT = 50.0  # N m, [scenario].torque_limit when the model file gives none (read by harness and lmi)
