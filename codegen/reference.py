"""The reference trajectory of the generated C: defined in :mod:`tsfuzzy.reference` (shared plumbing, so
that the lmi stage can bound the feedforward along the task), re-exported here for codegen and its users."""
from tsfuzzy.reference import (  # noqa: F401
    PATH_DEFAULTS, SINES_DEFAULTS, ReferenceInputs, check_path, inverse_kinematics, path_point, quintic,
    reference_function, reference_inputs, reference_options, scenario_where,
)
