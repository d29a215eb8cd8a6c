"""The code generation stage: design.json → CasADi functions → dependency-free C.

* :mod:`codegen.translate` — the one sympy → CasADi SX translator (with a NaN-free ``sinc``).
* :mod:`codegen.functions` — controller, baselines, plant and reference as CasADi functions
  (:func:`~codegen.functions.build_functions`, the stable Python API).
* :mod:`codegen.export` — C export into ``generated/<name>/`` (CasADi C + plain-double wrapper).
* :mod:`codegen.reference_np` — an independent numpy controller (DESIGN items 5–6) for the tests.
* ``python -m codegen DESIGN.json --out generated/<name>`` — the command line.
"""
