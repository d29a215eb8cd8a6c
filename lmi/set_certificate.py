"""The implemented-loop certificate over the set of ``[uncertainty]``: every plant and every chain.

For a design with ``[design].implemented_loop`` and a model file with ``[uncertainty]``, one
certificate per delay of the set (:data:`modelgen.uncertainty.Uncertainty.delay_steps`, default the
implemented loop's own): one Lyapunov matrix for the frozen implemented loops at every vertex pair
(i, k) of every plant of the set — the nominal plant and every vertex of the parameter box, whose T-S
vertices modelgen wrote in the nominal premises (model.json ``uncertainty.vertices``) — and both ends
of the filter-cutoff range. The controller is the design's, on the nominal model; only the plant
and the chain change. What it covers and does not: :data:`COVERS`, :data:`DOES_NOT_COVER`.
"""
from __future__ import annotations

from typing import Any, Mapping

from .implemented import Chain
from .loop_certificate import certify_set

COVERS = (
    "the frozen implemented loops (ZOH at dt, velocity estimate, delay) at every vertex pair of every plant "
    "vertex of the set (the nominal plant and each vertex of the parameter box, tied groups together) and both "
    "ends of the filter range, one common Lyapunov matrix per delay; the filter pole enters the loop affinely, so "
    "the whole cutoff range is covered"
)
DOES_NOT_COVER = (
    "plants inside the parameter box other than its vertices and the nominal one (the ZOH is not affine in the "
    "parameters), encoder quantization, and what the implemented-loop certificate itself leaves out "
    "(the time-varying blend, saturation)"
)


def set_chains(sensing: Mapping[str, Any], record: Mapping[str, Any]) -> dict[int, list[Chain]]:
    """``{delay: [Chain at each end of the filter range]}``: the implemented loop's chain (``sensing``,
    with its ``dt``) with the set's filter range and delays (its own where the set gives none)."""
    sens = record.get("sensing") or {}
    dt = float(sensing["dt"])
    cutoffs = sens.get("velocity_filter_hz") or [float(sensing.get("velocity_filter_hz") or 0.0)]
    delays = sens.get("delay_steps") or [int(sensing.get("delay_steps") or 0)]
    ends = sorted(set(float(f) for f in cutoffs))
    return {int(d): [Chain.of({**sensing, "velocity_filter_hz": f, "delay_steps": int(d)}, dt) for f in ends]
            for d in delays}


def plant_sets(ar: Mapping[str, Any], record: Mapping[str, Any] | None, polytope: bool) -> tuple[list, list]:
    """``(A vertex sets, E vertex sets)`` of the set's plants: the nominal one, then each parameter vertex
    of model.json's ``uncertainty`` (its E polytope vertices when ``polytope``)."""
    key = "E_polytope_vertices" if polytope else "E_vertices"
    verts = (record or {}).get("vertices") or []
    return ([ar["A"]] + [v["A_vertices"] for v in verts], [ar["E_lmi"]] + [v[key] for v in verts])


def certify_over_set(ar: Mapping[str, Any], record: Mapping[str, Any] | None, sensing: Mapping[str, Any] | None,
                     gains, *, polytope: bool, rho: float, label: str = "design", centre: bool = True,
                     keep_p: bool = False, log=None) -> dict | None:
    """The certificate over the set, or ``None`` when the model declares no ``[uncertainty]``.

    Parameters
    ----------
    ar : mapping
        The nominal arrays of the lmi stage (``A``, ``E_lmi``, ``B``, ``D``).
    record : mapping or None
        model.json's ``uncertainty`` (modelgen's resolved set).
    sensing : mapping or None
        The implemented loop's chain (``DesignOptions.implemented_sensing()``); without it the set has no
        chain to extend, and the result says so.
    gains : array_like
        ``F[i][k]`` over ``ar["A"]`` × ``ar["E_lmi"]``.
    polytope : bool
        The E vertices are modelgen's polytope vertices (then each plant's polytope vertices are used).
    rho : float
        The decay per sample to certify.
    centre : bool
        Centre each delay's P (see :func:`lmi.loop_certificate.certify_set`); the verdict is the same.
    keep_p : bool
        Keep the solver's P where it is not centred (see :func:`lmi.loop_certificate.certify_set`).
    log : callable, optional
        Receives a progress line per round of a certificate over many loops (constraint generation).

    Returns
    -------
    dict or None
        ``holds`` (every delay's certificate holds), ``per_delay`` (each one's certificate, as
        :func:`lmi.loop_certificate.certify` returns it), ``plants`` (the factors of each plant),
        ``covers``, ``does_not_cover``.
    """
    if not record:
        return None
    plants = [{}] + [v["factors"] for v in record["vertices"]]
    out: dict[str, Any] = {"set": {k: record[k] for k in ("parameters", "tied", "sensing")}, "plants": plants,
                           "covers": COVERS, "does_not_cover": DOES_NOT_COVER, "rho": rho}
    if sensing is None:
        out.update(holds=False, why="no loop",
                   reason="the set extends the loop of [design].implemented_loop, which the design does not set")
        return out
    A_sets, E_sets = plant_sets(ar, record, polytope)
    per = {}
    for delay, chains in set_chains(sensing, record).items():
        per[str(delay)] = certify_set(A_sets, E_sets, ar["B"], ar["D"], gains, chains, rho, E_schedule=ar["E_lmi"],
                                      label=label, centre=centre, keep_p=keep_p,
                                      log=None if log is None else (lambda m, d=delay: log(f"{m}, delay {d}")))
    out["per_delay"] = per
    out["holds"] = all(c["holds"] for c in per.values())
    if not out["holds"]:
        bad = [(d, c) for d, c in per.items() if not c["holds"]]
        d, c = bad[0]
        i, k, v, ch = c.get("worst_pair") if c.get("why") == "proof" else c["worst_radius_pair"]
        out["why"] = c["why"]
        out["reason"] = (f"delay {d}: {c['reason']}; worst loop: plant {plants[v] or 'nominal'}, filter "
                         f"{c['loop']['velocity_filter_hz'][ch]:g} Hz, vertex pair [{i}, {k}]")
    return out
