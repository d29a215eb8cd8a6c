"""Defaults that more than one stage applies to a model file, in a module that imports nothing heavy."""

DEFAULT_DT = 0.001  # s, [scenario].dt when the model file gives none (docs/design.md §1 default scenario)
DEFAULT_DURATION = 20.0  # s, [scenario].duration when the model file gives none (harness, lmi's certified region)
DEFAULT_TORQUE_LIMIT = 50.0  # N m, [scenario].torque_limit when the model file gives none (read by harness and lmi)
DEFAULT_DISTURBANCE_AMPLITUDE = 0.5  # N m per joint, [scenario].disturbance_amplitude (harness, lmi's robust score)


def default_disturbance_frequency(n: int) -> list[float]:
    """``omega_j = j + 1`` rad/s for joint j = 1..n (the seed's 2 and 3 for two joints):
    [scenario].disturbance_frequency when the model file gives none."""
    return [float(j + 2) for j in range(n)]
