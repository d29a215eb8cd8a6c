"""One-line descriptions of a scenario for the reports: its measurement chain and its disturbance.

Read by the harness command's summary (:mod:`harness.__main__`) and the experiment's REPORT.md
(:mod:`experiment.report`); both take a scenario's ``to_json()`` form, so a report can be described
from report.json alone.
"""
from __future__ import annotations

import math
from typing import Mapping


def sensing_text(chain: Mapping) -> str:
    """One line on the measurement chain of report.json's scenario.

    Parameters
    ----------
    chain : Mapping
        The ``sensing`` table of a scenario's ``to_json()`` (report.json's ``scenario.sensing``);
        empty for the exact state.

    Returns
    -------
    str
        E.g. ``"encoder 4096 counts/rev, velocity by difference through a 200 Hz low-pass, 1 period(s)
        of delay (reference at the sample time)"``.
    """
    if not chain:
        return "exact state, no delay"
    parts = [f"encoder {chain['encoder_counts']} counts/rev" if chain.get("encoder_counts") else "exact angles"]
    v = "velocity by difference" if chain.get("velocity") == "difference" else "exact velocity"
    if chain.get("velocity_filter_hz"):
        v += f" through a {chain['velocity_filter_hz']:g} Hz low-pass"
    if chain.get("velocity_lowpass_hz"):
        v += f", then the controller's own {chain['velocity_lowpass_hz']:g} Hz low-pass"
    parts.append(v)
    if any(chain.get("noise_q") or []) or any(chain.get("noise_dq") or []):
        parts.append(f"noise sigma q {chain['noise_q']} rad, dq {chain['noise_dq']} rad/s")
    ref = chain.get("delay_reference")
    ref = ("feedforward at the applied time, feedback at the sample time" if ref == "split"
           else f"reference at the {ref} time")
    parts.append(f"{chain.get('delay_steps', 0)} period(s) of delay" + (f" ({ref})" if chain.get("delay_steps") else ""))
    return ", ".join(parts)


def disturbance_text(scn) -> str:
    """``w = [0.5 sin(2 t), 0.5 cos(3 t)] N m`` for a Scenario or its ``to_json()`` dict.

    Parameters
    ----------
    scn : harness.scenario.Scenario or Mapping
        The scenario, or its ``to_json()`` (report.json's ``scenario``).

    Returns
    -------
    str
        The disturbance: each joint's sinusoid, and the band-limited noise when there is any.
    """
    get = (lambda k: scn[k]) if isinstance(scn, Mapping) else (lambda k: getattr(scn, k))  # noqa: E731
    parts = []
    for a, om, ph in zip(get("disturbance_amplitude"), get("disturbance_frequency"), get("disturbance_phase")):
        fn = "cos" if abs(ph - math.pi / 2) < 1e-12 else "sin"
        sh = "" if fn == "cos" or ph == 0 else f" + {ph:.4g}"
        parts.append(f"{a:g} {fn}({om:g} t{sh})")
    s = "w = [" + ", ".join(parts) + "] N m"
    if any(get("noise_amplitude")):
        s += (f" + band-limited noise |w_j| <= {list(get('noise_amplitude'))} N m up to "
              f"{get('noise_bandwidth'):g} Hz (seed {get('noise_seed')})")
    return s
