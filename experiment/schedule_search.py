"""``python -m experiment.schedule_search build/<name>/design.json --preset P --start W1,..,Z1,..``.

The search that chose the shipped ``[design] scheduled_gain``: a coordinate search on ω and ζ per joint
of the inertia-scheduled PDC (:func:`lmi.loop_certificate.inertia_scheduled`, matched premises
cancelled) for the preset's loop, with the baselines' criterion (:func:`experiment.tuning.score`: the
worst joint's RMSE q after settle_time, infinite when a run saturates after it or diverges, and here
also when a joint's RMS torque rate after settle_time exceeds ``--max-torque-rate``). With
``--relative-to R1,..`` the score is the largest over joints of the RMSE q after settle_time divided
by ``R_j`` (the per-joint target, e.g. the better tuned baseline's RMSE at that joint): below 1 means
at most ``R_j`` on every joint, the issue's per-joint target, where the worst-joint score cannot see
a joint that is not the worst. Each evaluation writes a design.json with those gains, generates its C
(``python -m codegen``) and runs the C harness on the preset; a step (factors 1.3, 1.14, 1.07, up and
down, one parameter at a time) is kept when it lowers the score. The best point is then certified for
the preset's loop (:func:`lmi.loop_certificate.certify`) and printed with its RMSEs, as the values to
put in the model file. Several minutes (about 10 s per evaluation here); nothing is written outside a
temporary folder. Exit 0; 3 when no point of the search is admissible (it says so, and names the
automatic design, ``[design] method = "robust"``); 2 for bad options.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from harness import preset
from tsfuzzy.cli import Parser, run, say
from tsfuzzy.errors import ModelError

from .tuning import score

STEPS = (1.3, 1.14, 1.07)


def _evaluate(design: dict, point: np.ndarray, preset_name: str, tmp: Path, tag: str,
              max_rate: Sequence[float] | None = None,
              relative: Sequence[float] | None = None) -> tuple[float, list | None]:
    """The score and RMSEs after settling of the scheduled gains at ``point`` = [ω..., ζ...]
    (``relative``: per-joint RMSE the score divides by, see the module docstring)."""
    from lmi.loop_certificate import inertia_scheduled

    n = int(design["n"])
    d = dict(design)
    d.pop("integral_gains", None)   # the family searched here has no integral action
    d["gains"] = np.asarray(inertia_scheduled(design["A_vertices"], design["E_vertices"], point[:n],
                                              point[n:])).tolist()
    folder = tmp / tag
    folder.mkdir()
    (folder / "design.json").write_text(json.dumps(d))
    for args in (["-m", "codegen", str(folder / "design.json"), "--out", str(folder / "gen")],
                 ["-m", "harness", str(folder / "design.json"), "--generated", str(folder / "gen"), "--out",
                  str(folder / "run"), "--preset", preset_name, "--controllers", "ts_pdc"]):
        r = subprocess.run([sys.executable, *args], capture_output=True, text=True)
        if r.returncode:
            raise ModelError(f"{' '.join(args[:2])} failed: {r.stderr.strip()[-400:]}", where=tag)
    entry = json.loads((folder / "run" / "report.json").read_text())["controllers"][0]
    late = entry.get("after_settle") or {}
    rate = late.get("rms_torque_rate") or []
    if max_rate is not None and (len(rate) != len(max_rate) or any(r > m for r, m in zip(rate, max_rate))):
        return float("inf"), late.get("rmse_q")
    if relative is None or not math.isfinite(score(entry)):
        return score(entry), late.get("rmse_q")
    return max(r / t for r, t in zip(late["rmse_q"], relative)), late.get("rmse_q")


def search(design: dict, preset_name: str, start: Sequence[float], max_rate: Sequence[float] | None = None,
           relative: Sequence[float] | None = None) -> dict:
    """The coordinate search of the module docstring from ``start`` = [ω₁..ωₙ, ζ₁..ζₙ] (``max_rate``: the
    largest RMS torque rate after settling per joint, N m/s; ``relative``: per-joint RMSE q, rad, the
    score divides by)."""
    n = int(design["n"])
    for name, v in (("--max-torque-rate", max_rate), ("--relative-to", relative)):
        if v is not None and (len(v) != n or not all(x > 0 and math.isfinite(x) for x in v)):
            raise ModelError(f"needs {n} positive numbers (one per joint), got {list(v)}", where=name)
    p = np.asarray(start, float)
    if p.shape != (2 * n,) or np.any(p <= 0):
        raise ModelError(f"needs {2 * n} positive numbers (omega per joint, then damping), got {list(start)}",
                         where="--start")
    preset(design, preset_name)  # the preset exists and is valid
    count = 0
    with tempfile.TemporaryDirectory(prefix="tsfuzzy-schedule-") as tmp:
        unit = "rad" if relative is None else "of the per-joint target"
        best, rq = _evaluate(design, p, preset_name, Path(tmp), "e0", max_rate, relative)
        say(f"schedule search: start {p.tolist()}: {best:.4g} {unit} {rq}")
        for step in STEPS:
            improved = True
            while improved:
                improved = False
                for j in range(2 * n):
                    for f in (step, 1.0 / step):
                        q = p.copy()
                        q[j] *= f
                        count += 1
                        s, r = _evaluate(design, q, preset_name, Path(tmp), f"e{count}", max_rate, relative)
                        say(f"  {q.round(6).tolist()}: {s:.4g} {unit}")
                        if s < best:
                            best, rq, p, improved = s, r, q, True
                            break
                    if improved:
                        break
    return {"omega": p[:n].tolist(), "damping": p[n:].tolist(), "score": best, "rmse_q": rq,
            "evaluations": count + 1}


def _numbers(text: str, option: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ModelError(f"must be numbers separated by commas, got {text!r}", where=option) from None


def main(argv: Sequence[str]) -> int:
    ap = Parser(prog="python -m experiment.schedule_search", description=__doc__.split("\n")[0])
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--preset", required=True, help="the [scenario.presets] table to search on")
    ap.add_argument("--start", required=True, metavar="W1,..,Z1,..", help="omega per joint (1/s), then damping")
    ap.add_argument("--max-torque-rate", metavar="R1,..", help="largest RMS torque rate after settling per joint, N m/s")
    ap.add_argument("--relative-to", metavar="R1,..",
                    help="score = max over joints of RMSE q after settling / R_j (rad; default: the worst RMSE)")
    args = ap.parse_args(argv)
    start = _numbers(args.start, "--start")
    max_rate = _numbers(args.max_torque_rate, "--max-torque-rate") if args.max_torque_rate else None
    relative = _numbers(args.relative_to, "--relative-to") if args.relative_to else None
    try:
        design = json.loads(Path(args.design).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ModelError(f"cannot read it ({exc})", where=args.design) from None
    res = search(design, args.preset, start, max_rate, relative)
    if not math.isfinite(res["score"]):
        say(f"schedule search: NOTHING ADMISSIBLE FOUND in {res['evaluations']} evaluations: every point saturated "
            "after settling, diverged or exceeded --max-torque-rate. Lower the start, relax --max-torque-rate, or "
            "let the pipeline design the gains: [design] method = \"robust\" with an [uncertainty] table "
            "(docs/lmi.md, \"The automatic design\").")
        return 3
    from lmi.implemented import Chain
    from lmi.loop_certificate import inertia_scheduled
    from lmi.options import preset_chain

    from .run import loop_certificates

    chain = preset_chain(args.preset, design.get("scenario"))
    gains = inertia_scheduled(design["A_vertices"], design["E_vertices"], res["omega"], res["damping"])
    cert = loop_certificates(design, Chain.of(chain, chain["dt"]), {"scheduled": gains})["scheduled"]["certificate"]
    verdict = (f"holds (gamma {cert['gamma']} rad/(N m))" if cert["holds"] else
               f"{cert['reason']}; [design].implemented_loop certifies it in the lmi stage"
               if cert.get("why") == "size" else f"does not hold: {cert['reason']}")
    say(f"best after {res['evaluations']} evaluations: omega = {res['omega']}, damping = {res['damping']}: "
        f"RMSE q after settling {res['rmse_q']} rad; loop certificate {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
