"""The harness stage: the generated C in a closed loop, every controller under the same scenario.

* :mod:`harness.scenario` — the model file's ``[scenario]`` as a frozen :class:`Scenario`, and the
  disturbance samples both loops read.
* :mod:`harness.build` — ``harness.c`` + the generated C → a cached binary.
* :mod:`harness.run` — :func:`run_harness`: run the binary, write report.json, the CSVs and the plot.
* :mod:`harness.simulate` — the same loop in Python through CasADi (the C is held to it).
* :mod:`harness.describe` — one-line descriptions of a scenario's measurement chain and disturbance.
* ``python -m harness DESIGN.json`` — the command line.
"""
from .build import compile_harness, generated_sources
from .describe import disturbance_text, sensing_text
from .run import (CONTROLLERS, ENTRY_KEYS, HarnessRun, parse_overrides, preset, read_trajectory, run_harness,
                  scenario_with)
from .scenario import Scenario, parse_scenario, scenario_of

__all__ = ["CONTROLLERS", "ENTRY_KEYS", "HarnessRun", "Scenario", "compile_harness", "disturbance_text",
           "generated_sources", "parse_overrides", "parse_scenario", "preset", "read_trajectory", "run_harness",
           "scenario_of", "scenario_with", "sensing_text"]
