"""The implemented-loop certificate over the set of ``[uncertainty]``: every plant and every chain.

For a design with ``[design].implemented_loop`` and a model file with ``[uncertainty]``, one
certificate per delay of the set (:data:`modelgen.uncertainty.Uncertainty.delay_steps`, default the
implemented loop's own): one Lyapunov matrix for the frozen implemented loops at every vertex pair
(i, k) of every plant of the set — the nominal plant and every vertex of the parameter box, whose T-S
vertices modelgen wrote in the nominal premises (model.json ``uncertainty.vertices``) — and both ends
of the filter-cutoff range. The controller is the design's, on the nominal model; only the plant
and the chain change. What it covers and does not: :data:`COVERS`, :data:`DOES_NOT_COVER`.

With ``[design].set_lyapunov`` the one matrix per delay becomes one per plant of the set
(``per_plant``) and per piece of the filter range (``filter_segments`` equal pieces in Hz, each
covered by its two ends): a Lyapunov function that depends on parameters that are constant while the
arm moves. Each piece is an independent certificate (:func:`lmi.loop_certificate.certify_set`); the
delay's record merges them (:func:`merged`). It proves the same frozen loops for a payload and a
filter that stay what they are, and no longer a payload or a cutoff that changes during the motion
(:data:`PER_PART_DOES_NOT_COVER`).
"""
from __future__ import annotations

import multiprocessing as mp
import os
from typing import Any, Mapping

from tsfuzzy.sensing import filter_hz, filter_range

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

PER_PART_DOES_NOT_COVER = (
    "a plant parameter or a filter cutoff that changes while the arm moves (one Lyapunov matrix per plant "
    "and per piece of the filter range: each proves its own constant member)"
)


def local_workers() -> int:
    """The cores this process may run on: the processes a certificate over several delays uses at most
    (the lmi command's ``workers``)."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def set_chains(sensing: Mapping[str, Any], record: Mapping[str, Any], segments: int = 1) -> dict[int, list[Chain]]:
    """``{delay: [Chain at each end of the filter range]}``: the implemented loop's chain (``sensing``,
    with its ``dt``) with the set's filter range and delays (its own where the set gives none). With
    ``segments`` > 1, the ends of that many equal pieces of the range (in Hz), in increasing order
    (ValueError without a range of two positive cutoffs)."""
    sens = record.get("sensing") or {}
    dt = float(sensing["dt"])
    cutoffs = sens.get("velocity_filter_hz") or [float(sensing.get("velocity_filter_hz") or 0.0)]
    delays = sens.get("delay_steps") or [int(sensing.get("delay_steps") or 0)]
    ends = sorted(set(float(f) for f in cutoffs))
    if segments > 1:
        cut = filter_range(ends)
        if cut is None:  # lmi.options refuses such a design before any work
            raise ValueError(f"{segments} pieces of the filter range need a range of two positive cutoffs, got {ends}")
        lo, hi = cut
        ends = [lo] + [lo + (hi - lo) * j / segments for j in range(1, segments)] + [hi]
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
                     keep_p: bool = False, lyapunov: tuple = (False, 1), verdict_only: bool = False,
                     workers: int = 1, log=None) -> dict | None:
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
    lyapunov : tuple
        ``(per_plant, filter_segments)`` of ``[design].set_lyapunov``: ``(False, 1)`` is one matrix per
        delay; otherwise one per plant (when ``per_plant``) and per piece of the filter range, each
        delay's record merged by :func:`merged` (``parts`` lists the pieces).
    verdict_only : bool
        Certify the longest delay first and stop at the first delay refused: ``per_delay`` then has the
        delays certified up to it (a search needs the verdict, not every delay's record). When every
        delay holds the result is the same as without it.
    workers : int
        With more than one and more than one delay, each delay's certificate runs in its own spawned
        process (at most this many at once; not from a daemonic process): the result is the same, and
        ``log`` is then not called, the workers print their progress lines themselves
        (:func:`tsfuzzy.cli.say`).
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
    per_plant, segments = bool(lyapunov[0]), int(lyapunov[1])
    split = per_plant or segments > 1
    out: dict[str, Any] = {"set": {k: record[k] for k in ("parameters", "tied", "sensing")}, "plants": plants,
                           "covers": COVERS, "does_not_cover": DOES_NOT_COVER, "rho": rho,
                           "lyapunov": {"per_plant": per_plant, "filter_segments": segments}}
    if split:
        out["covers"] = COVERS.replace("one common Lyapunov matrix per delay",
                                       "one Lyapunov matrix per delay, " + ("plant and " if per_plant else "")
                                       + (f"piece of the filter range ({segments} pieces)" if segments > 1
                                          else "the whole filter range"))
        out["does_not_cover"] = f"{DOES_NOT_COVER}; {PER_PART_DOES_NOT_COVER}"
    if sensing is None:
        out.update(holds=False, why="no loop",
                   reason="the set extends the loop of [design].implemented_loop, which the design does not set")
        return out
    A_sets, E_sets = plant_sets(ar, record, polytope)
    by_delay = set_chains(sensing, record, segments)
    order = sorted(by_delay, reverse=True) if verdict_only else list(by_delay)
    arrays = {k: ar[k] for k in ("B", "D", "E_lmi")}
    jobs = {d: (A_sets, E_sets, arrays, gains, by_delay[d], rho, label, centre, keep_p, per_plant, split)
            for d in order}
    if workers > 1 and len(order) > 1 and not mp.current_process().daemon:   # a daemon may not start processes
        per = _in_parallel(jobs, order, verdict_only, log is not None, workers)
    else:
        per = {}
        for delay in order:
            say = None if log is None else (lambda m, d=delay: log(f"{m}, delay {d}"))
            per[str(delay)] = _one_delay(*jobs[delay], say)
            if verdict_only and not per[str(delay)]["holds"]:
                break   # a refused delay refuses the set: the rest would not change the verdict
    out["per_delay"] = {str(d): per[str(d)] for d in by_delay if str(d) in per}   # the set's order of delays
    out["holds"] = all(c["holds"] for c in per.values())
    if not out["holds"]:
        bad = [(d, c) for d, c in per.items() if not c["holds"]]
        d, c = bad[0]
        i, k, v, ch = c.get("refused_pair") or (c.get("worst_pair") if c.get("why") == "proof" else c["worst_radius_pair"])
        out["why"] = c["why"]
        out["reason"] = (f"delay {d}: {c['reason']}; worst loop: plant {plants[v] or 'nominal'}, filter "
                         f"{c['loop']['velocity_filter_hz'][ch]:g} Hz, vertex pair [{i}, {k}]")
    return out


def _one_delay(A_sets, E_sets, arrays, gains, chains, rho, label, centre, keep_p, per_plant, split, say) -> dict:
    """One delay's certificate over the set's plants and ``chains``: one Lyapunov matrix, or (``split``) one per
    piece of :func:`_pieces`, merged (:func:`merged`; the pieces after a refused one are not computed)."""
    B, D, E_schedule = arrays["B"], arrays["D"], arrays["E_lmi"]
    if not split:
        return certify_set(A_sets, E_sets, B, D, gains, chains, rho, E_schedule=E_schedule, label=label,
                           centre=centre, keep_p=keep_p, log=say)
    parts = []
    for vs, cs in _pieces(len(A_sets), len(chains), per_plant):
        piece = (f"plant {vs[0]}, " if per_plant else "") + f"filter {filter_hz(chains[cs[0]].pole, chains[cs[0]].dt):g}" + (
            f"-{filter_hz(chains[cs[-1]].pole, chains[cs[-1]].dt):g} Hz" if len(cs) > 1 else " Hz")
        part = certify_set([A_sets[v] for v in vs], [E_sets[v] for v in vs], B, D, gains, [chains[j] for j in cs], rho,
                           E_schedule=E_schedule, label=label, centre=centre, keep_p=keep_p,
                           log=None if say is None else (lambda m, p=piece: say(f"{m}, {p}")))
        parts.append((vs, cs, part))
        if not part["holds"]:
            break   # a refused piece refuses the delay: the rest would not change the verdict
    return merged(parts, [filter_hz(c.pole, c.dt) for c in chains], len(A_sets))


def _child(conn, job: tuple, delay: int, talk: bool) -> None:
    """A delay's process: :func:`_one_delay` of ``job`` (its progress lines printed here, by
    :func:`tsfuzzy.cli.say`), sent as ``("ok", record)`` or ``("error", exception)`` (one that does not
    pickle as a RuntimeError with its traceback)."""
    import pickle
    import traceback

    from tsfuzzy.cli import say

    try:
        out = ("ok", _one_delay(*job, (lambda m: say(f"{m}, delay {delay}")) if talk else None))
    except BaseException as exc:  # noqa: BLE001 (the parent raises it)
        try:
            pickle.loads(pickle.dumps(exc))
            out = ("error", exc)
        except Exception:  # noqa: BLE001
            out = ("error", RuntimeError(f"the certificate of delay {delay} failed:\n{traceback.format_exc()}"))
    conn.send(out)
    conn.close()


def _in_parallel(jobs: dict, order: list, verdict_only: bool, talk: bool, workers: int) -> dict:
    """Every delay's certificate, each in its own spawned process (at most ``workers`` at once), by delay
    (str), read in ``order``: exactly what the delays one after the other give, a worker's error included
    (raised here; a process that ends without a result is a RuntimeError). With ``verdict_only``, the delays
    up to the first that refuses: the processes still running are then stopped. Each certificate is a pure
    function of its job, whichever process computes it."""
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    waiting, running, results, per = list(order), {}, {}, {}

    def start() -> None:
        while waiting and len(running) < workers:
            d = waiting.pop(0)
            receive, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(send, jobs[d], d, talk), daemon=True)
            proc.start()
            send.close()
            running[d] = (proc, receive)

    try:
        start()
        for d in order:
            while d not in results:
                wait([c for _, c in running.values()] + [p.sentinel for p, _ in running.values()])
                for dd, (proc, receive) in list(running.items()):
                    alive = proc.is_alive()   # before the poll: a process that has ended has sent all it will
                    if not receive.poll() and alive:
                        continue
                    try:
                        results[dd] = receive.recv()   # a process that ended without sending leaves end-of-file
                    except EOFError:
                        proc.join()
                        raise RuntimeError(f"the certificate of delay {dd} ended without a result "
                                           f"(exit code {proc.exitcode})") from None
                    proc.join()
                    receive.close()
                    del running[dd]
                start()
            kind, value = results[d]
            if kind == "error":
                raise value
            per[str(d)] = value
            if verdict_only and not value["holds"]:
                break
    finally:
        for proc, receive in running.values():
            proc.terminate()
            proc.join()
            receive.close()
    return per


def _pieces(plants: int, chains: int, per_plant: bool) -> list[tuple[list[int], list[int]]]:
    """The pieces of a split certificate, in order: ``(plant indices, chain indices)``, one per plant (or
    all plants together) and per pair of neighbouring chains (a piece of the filter range, covered by
    its two ends; the one chain itself when the set has one)."""
    groups = [[v] for v in range(plants)] if per_plant else [list(range(plants))]
    spans = [[c, c + 1] for c in range(chains - 1)] if chains > 1 else [[0]]
    return [(vs, cs) for vs in groups for cs in spans]


def _remap(pair, vs: list, cs: list):
    """A part's ``[i, k, v, c]`` in the set's plant and chain indices."""
    if not pair or len(pair) < 4:
        return pair
    i, k, v, c = pair
    return [i, k, vs[v], cs[c]]


PART_KEYS = ("holds", "why", "reason", "gamma", "worst_radius", "pairs", "time")


def merged(parts: list, cutoffs: list, plants: int) -> dict:
    """One delay's record from its pieces ``(plant indices, chain indices, certificate)``: it holds when every
    piece does (the pieces after a refused one are not computed), γ is the largest, the worst loops and the
    reason are the set's (plant and chain indices of the whole set); ``parts`` keeps each piece's verdict,
    γ, radius and time, and no P (there is one per piece)."""
    first = parts[0][2]
    bad = next((p for p in parts if not p[2]["holds"]), None)
    worst = max(parts, key=lambda p: p[2]["worst_radius"])
    out = {k: first[k] for k in ("label", "rho", "coordinates", "method") if k in first}
    out.update({
        "holds": bad is None,
        "gamma": (max(p[2]["gamma"] for p in parts) if bad is None and all(p[2].get("gamma") is not None for p in parts)
                  else None),
        "worst_radius": worst[2]["worst_radius"],
        "worst_radius_pair": _remap(worst[2]["worst_radius_pair"], worst[0], worst[1]),
        "pairs": sum(p[2]["pairs"] for p in parts),
        "time": sum(p[2].get("time", 0.0) for p in parts),
        "loop": {**first["loop"], "velocity_filter_hz": list(cutoffs), "plants": plants},
        "largest_radius_pairs": [_remap(q, vs, cs) for vs, cs, c in parts for q in c.get("largest_radius_pairs", [])],
        "parts": [{"plants": vs, "velocity_filter_hz": [cutoffs[j] for j in cs], **{k: c.get(k) for k in PART_KEYS}}
                  for vs, cs, c in parts],
        "lyapunov_matrices": len(parts),
    })
    if bad is not None:
        vs, cs, c = bad
        out["why"], out["reason"] = c.get("why"), c.get("reason")
        if c.get("worst_pair"):
            out["worst_pair"] = _remap(c["worst_pair"], vs, cs)
        # the loop the refusal names: the refused piece's, not the worst radius of the pieces computed
        out["refused_pair"] = _remap(c.get("worst_pair") if c.get("why") == "proof" else c["worst_radius_pair"], vs, cs)
    return out
