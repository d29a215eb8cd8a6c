"""The closed-loop scenario: the plain keys of a model file's ``[scenario]`` table.

:func:`parse_scenario` (:func:`scenario_of` for a design) validates the table for a robot with n
joints and returns a frozen :class:`Scenario`, every default filled in and every per-joint value
expanded to n entries; a bad key or value raises :class:`~tsfuzzy.errors.ModelError` (exit 2) naming
``[scenario].<key>``. The sub-tables ``[scenario.reference]`` and ``[scenario.baselines]`` are left to
``codegen/functions.py``. :meth:`Scenario.disturbance` computes the held disturbance samples
``w[k] = w(k dt)``, noise included, here and only here: the C harness reads them from a binary file and
the Python simulation uses the same array, so both see bit-identical disturbances.

Every key with its unit, meaning and default, and how the noise is made: docs/harness.md.
"""
from __future__ import annotations


import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from tsfuzzy import check
from tsfuzzy.errors import ModelError
from tsfuzzy.defaults import (DEFAULT_DISTURBANCE_AMPLITUDE, DEFAULT_DT, DEFAULT_DURATION, DEFAULT_TORQUE_LIMIT,
                              default_disturbance_frequency)
from tsfuzzy import sensing
from tsfuzzy.sensing import filter_pole

#: Sub-tables of ``[scenario]`` read by other modules (skipped here).
FOREIGN_KEYS = frozenset({"reference", "baselines", "presets"})
KEYS = (
    "duration", "dt", "substeps", "initial_error", "torque_limit",
    "disturbance_amplitude", "disturbance_frequency", "disturbance_phase",
    "noise_amplitude", "noise_bandwidth", "noise_seed", "mismatch", "settle_time", "sensing",
    "reference_offset",
)
#: The keys of ``[scenario.sensing]``, the measurement chain between the plant and every controller.
SENSING_KEYS = ("encoder_counts", "velocity", "velocity_filter_hz", "noise_q", "noise_dq", "noise_seed",
                "delay_steps", "delay_reference", "first_command")
#: ``[scenario.sensing].delay_reference`` -> the C harness's ``reference_ahead`` (see :class:`Sensing`).
DELAY_REFERENCE = {"sample": 0, "applied": 1, "split": 2}
#: ``[scenario.sensing].first_command`` -> the C harness's ``first_command``: what acts in the first period of a delay.
FIRST_COMMAND = {"none": 0, "feedforward": 1}
NOISE_COMPONENTS = 8
MAX_STEPS = 10_000_000  # 20 s at 1 kHz is 20,000; beyond this the recorded trajectory gets silly

DEFAULTS: dict[str, Any] = {
    "duration": DEFAULT_DURATION,
    "dt": DEFAULT_DT,  # 0.001 s; tsfuzzy.defaults holds the one value
    "substeps": 1,
    "initial_error": 0.0,
    "torque_limit": DEFAULT_TORQUE_LIMIT,
    "disturbance_amplitude": DEFAULT_DISTURBANCE_AMPLITUDE,
    "noise_amplitude": 0.0,
    "noise_bandwidth": 5.0,
    "noise_seed": 0,
    "settle_time": 2.0,  # s: the "after settling" metrics count the rows with t >= this
    "reference_offset": 0.0,  # rad per joint, added to q_r
}
SENSING_DEFAULTS: dict[str, Any] = {
    "encoder_counts": 0, "velocity": "exact", "velocity_filter_hz": 0.0, "noise_q": 0.0, "noise_dq": 0.0,
    "noise_seed": 0, "delay_steps": 0, "delay_reference": "sample", "first_command": "none",
}


def default_phase(n: int) -> list[float]:
    """Alternating sin and cos: ``0, pi/2, 0, ...`` (the seed's ``sin 2t, cos 3t`` for two joints)."""
    return [0.0 if j % 2 == 0 else math.pi / 2 for j in range(n)]


@dataclass(frozen=True)
class Sensing:
    """The measurement chain: what every controller is given instead of the true state.

    At sample k (t_k = k dt) the controller sees ``y_k = [q_m; v_m]``:

    * ``q_m = floor(q / Δ + 1/2) Δ`` with ``Δ = 2π / encoder_counts`` (``q`` itself when 0), plus
      ``noise_q · ξ``;
    * ``v`` = ``dq`` (``velocity = "exact"``) or ``(q_m,k − q_m,k−1) / dt`` (``"difference"``, 0 at k = 0),
      filtered by ``v_f,k = a v_f,k−1 + (1 − a) v_k`` with ``a = exp(−2π velocity_filter_hz dt)``
      (``v_f,0 = v_0``; a = 0 when the filter is off), then ``v_m = v_f + noise_dq · ξ``;
    * ξ are standard normal samples from ``numpy.random.default_rng(noise_seed)``, drawn here once;
    * with the design's own low-pass (``velocity_lowpass_hz``, design.json's certified implemented loop:
      not a scenario key; part of the designed controller, ts_pdc, not of the baselines)
      ``w_k = b w_k−1 + (1 − b) v_m,k`` (``w_0 = v_m,0``, ``b = exp(−2π velocity_lowpass_hz dt)``)
      replaces v_m.

    With ``delay_steps = 1`` the command computed from ``y_k`` is applied during [t_{k+1}, t_{k+2})
    (zero torque during the first period); the controller is given the reference at t_k
    (``delay_reference = "sample"``) or at t_{k+1}, the period it is applied in (``"applied"``), or
    runs its split form (``"split"``): the feedforward gets the reference at t_{k+1}, the feedback and
    the integral state the one at t_k. Without a delay all three give every part the reference at t_k.
    ``first_command`` is what acts during the first period of a delay: nothing (``"none"``) or the
    controller's command at the reference itself, the start's feedforward (``"feedforward"``: a drive
    that already holds the arm; the warm start of design.json's ``certified_region``).
    """

    encoder_counts: int  # counts per revolution, 0 = exact angles
    velocity: str  # "exact" | "difference"
    velocity_filter_hz: float  # Hz, 0 = no filter
    noise_q: tuple[float, ...]  # n, rad (Gaussian sigma)
    noise_dq: tuple[float, ...]  # n, rad/s
    noise_seed: int
    delay_steps: int  # 0 | 1
    delay_reference: str  # "sample" | "applied" | "split"
    first_command: str = "none"  # "none" | "feedforward"
    velocity_lowpass_hz: float = 0.0  # Hz: the designed controller's own low-pass after v_m (0 = none)

    @property
    def encoder_step(self) -> float:
        """``Δ = 2π / encoder_counts`` in rad (0 = exact angles)."""
        return 2.0 * math.pi / self.encoder_counts if self.encoder_counts else 0.0

    def filter_pole(self, dt: float) -> float:
        """``a = exp(−2π f dt)`` of the velocity filter (0 = none): :func:`tsfuzzy.sensing.filter_pole`, the
        one definition the certificate (lmi), the generated constants (codegen), C and Python share."""
        return filter_pole(self.velocity_filter_hz, dt)

    def lowpass_pole(self, dt: float) -> float:
        """``b = exp(−2π f dt)`` of the controller's own low-pass (0 = none), by the same definition."""
        return filter_pole(self.velocity_lowpass_hz, dt)

    @property
    def reference_ahead(self) -> int:
        """The C harness's ``reference_ahead``: 0 (``"sample"``), 1 (``"applied"``) or 2 (``"split"``)."""
        return DELAY_REFERENCE[self.delay_reference]

    @property
    def ideal(self) -> bool:
        """Exact state, no delay: the loop the first release ran."""
        return (not self.encoder_counts and self.velocity == "exact" and not self.velocity_filter_hz
                and not any(self.noise_q) and not any(self.noise_dq) and not self.delay_steps)

    def noise(self, steps: int) -> np.ndarray | None:
        """Measurement noise added to ``y_k``, shape (steps, 2n) (None when there is none)."""
        if not any(self.noise_q) and not any(self.noise_dq):
            return None
        xi = np.random.default_rng(self.noise_seed).standard_normal((steps, 2 * len(self.noise_q)))
        sigma = np.asarray(self.noise_q + self.noise_dq, dtype=np.float64)
        return np.ascontiguousarray(xi * sigma[None, :], dtype=np.float64)

    def to_json(self, dt: float) -> dict:
        return {"encoder_counts": self.encoder_counts, "encoder_step": self.encoder_step,
                "velocity": self.velocity, "velocity_filter_hz": self.velocity_filter_hz,
                "velocity_filter_pole": self.filter_pole(dt), "noise_q": list(self.noise_q),
                "noise_dq": list(self.noise_dq), "noise_seed": self.noise_seed,
                "delay_steps": self.delay_steps, "delay_reference": self.delay_reference,
                **({"first_command": self.first_command} if self.first_command != "none" else {}),
                **({"velocity_lowpass_hz": self.velocity_lowpass_hz, "velocity_lowpass_pole": self.lowpass_pole(dt)}
                   if self.velocity_lowpass_hz else {})}


@dataclass(frozen=True)
class Scenario:
    """A validated ``[scenario]`` table for a robot with n joints (all per-joint values expanded)."""

    n: int
    duration: float
    dt: float
    substeps: int
    initial_error: tuple[float, ...]  # 2n, rad and rad/s
    torque_limit: tuple[float, ...]  # n, N m
    disturbance_amplitude: tuple[float, ...]  # n, N m
    disturbance_frequency: tuple[float, ...]  # n, rad/s
    disturbance_phase: tuple[float, ...]  # n, rad
    noise_amplitude: tuple[float, ...]  # n, N m
    noise_bandwidth: float  # Hz
    noise_seed: int
    mismatch: tuple[tuple[str, float], ...] = field(default=())  # (param name, factor)
    settle_time: float = 2.0  # s
    sensing: Sensing | None = None  # None = exact state, no delay
    #: ``[scenario.baselines]`` as given (validated by :func:`codegen.functions.baseline_options`), as
    #: sorted (key, value) pairs: the harness runs the baselines with these gains.
    baselines: tuple = ()
    #: n, rad: a constant offset added to the reference angles q_r (dq_r, ddq_r unchanged) everywhere
    #: in the loop; () = zeros (:attr:`q_offset`).
    reference_offset: tuple[float, ...] = ()

    @property
    def q_offset(self) -> tuple[float, ...]:
        """The reference offset per joint in rad (n zeros when there is none)."""
        return self.reference_offset or (0.0,) * self.n

    @property
    def chain(self) -> Sensing:
        """The measurement chain (the ideal one when the table has none)."""
        return self.sensing if self.sensing is not None else parse_sensing({}, n=self.n, dt=self.dt)

    @property
    def settle_row(self) -> int:
        """The first row counted by the "after settling" metrics: the first k with ``k dt >= settle_time``."""
        return int(math.ceil(self.settle_time / self.dt - 1e-9))

    @property
    def steps(self) -> int:
        """Number of controller steps: ``duration / dt`` (validated to be whole)."""
        return int(round(self.duration / self.dt))

    @property
    def h(self) -> float:
        """Plant integration step ``dt / substeps`` (the same double in C and Python)."""
        return self.dt / self.substeps

    def times(self) -> np.ndarray:
        """``t_k = k * dt`` for k = 0 … steps−1, computed exactly as the C harness does."""
        return np.arange(self.steps, dtype=np.float64) * self.dt

    def plant_params(self, names: Sequence[str], nominal: Sequence[float]) -> list[float]:
        """The plant's parameter vector: ``nominal`` (in the order of ``names``) times the factors."""
        factors = dict(self.mismatch)
        return [float(v) * factors.get(name, 1.0) for name, v in zip(names, nominal, strict=True)]

    def disturbance(self) -> np.ndarray:
        """Samples ``w[k, j] = w_j(k dt)``, shape (steps, n), float64 (see the module docstring)."""
        t = self.times()
        A = np.asarray(self.disturbance_amplitude)
        om = np.asarray(self.disturbance_frequency)
        ph = np.asarray(self.disturbance_phase)
        w = A[None, :] * np.sin(t[:, None] * om[None, :] + ph[None, :])
        if any(a > 0 for a in self.noise_amplitude):
            w = w + noise_samples(t, self.noise_amplitude, self.noise_bandwidth, self.noise_seed)
        return np.ascontiguousarray(w, dtype=np.float64)

    def disturbance_bound(self) -> list[float]:
        """``|w_j(t)| <= A_j + N_j`` for all t (the seed's Assumption 1)."""
        return [a + b for a, b in zip(self.disturbance_amplitude, self.noise_amplitude)]

    def to_json(self) -> dict:
        """The resolved scenario (every default filled in), for report.json."""
        return {
            "duration": self.duration, "dt": self.dt, "steps": self.steps, "substeps": self.substeps,
            "initial_error": list(self.initial_error), "torque_limit": [_json_num(v) for v in self.torque_limit],
            "disturbance_amplitude": list(self.disturbance_amplitude),
            "disturbance_frequency": list(self.disturbance_frequency),
            "disturbance_phase": list(self.disturbance_phase),
            "noise_amplitude": list(self.noise_amplitude), "noise_bandwidth": self.noise_bandwidth,
            "noise_seed": self.noise_seed, "noise_components": NOISE_COMPONENTS,
            "disturbance_bound": self.disturbance_bound(),
            "mismatch": dict(self.mismatch),
            "settle_time": self.settle_time,
            "sensing": self.chain.to_json(self.dt),
            "reference_offset": list(self.q_offset),
        }


def _json_num(v: float):
    return v if math.isfinite(v) else None  # JSON has no inf: null = no saturation


# ----------------------------------------------------------------------------------------------
# noise


_MASK64 = (1 << 64) - 1


def splitmix64(seed: int):
    """SplitMix64 (Steele, Lea, Flood 2014): yields 64-bit integers from a 64-bit seed."""
    state = seed & _MASK64
    while True:
        state = (state + 0x9E3779B97F4A7C15) & _MASK64
        z = state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
        yield z ^ (z >> 31)


def _unit(gen) -> float:
    """A double uniform in [0, 1) from the top 53 bits."""
    return (next(gen) >> 11) * (1.0 / (1 << 53))


def noise_samples(t: np.ndarray, amplitude: Sequence[float], bandwidth: float, seed: int) -> np.ndarray:
    """Band-limited bounded noise at times ``t``, shape (len(t), n); ``|noise_j| <= amplitude_j``."""
    gen = splitmix64(seed)
    out = np.zeros((len(t), len(amplitude)))
    for j, amp in enumerate(amplitude):
        f = np.array([bandwidth * (1.0 - _unit(gen)) for _ in range(NOISE_COMPONENTS)])  # (0, B]
        th = np.array([2.0 * math.pi * _unit(gen) for _ in range(NOISE_COMPONENTS)])
        if amp > 0:
            out[:, j] = amp / NOISE_COMPONENTS * np.sin(
                2.0 * math.pi * t[:, None] * f[None, :] + th[None, :]).sum(axis=1)
    return out


# ----------------------------------------------------------------------------------------------
# parsing


def _where(file: str, key: str) -> str:
    return f"{file}: [scenario].{key}" if file else f"[scenario].{key}"


def parse_scenario(raw: Mapping[str, Any] | None, *, n: int, params: Sequence[str], file: str = "") -> Scenario:
    """Validate the plain keys of a ``[scenario]`` table.

    Parameters
    ----------
    raw : mapping or None
        The table as read from TOML (``design["scenario"]``). ``reference`` and ``baselines`` are
        skipped (they belong to ``codegen/functions.py``).
    n : int
        Number of joints.
    params : sequence of str
        The plant parameter names, ``design["dynamics"]["params"]`` (the keys ``mismatch`` may use).
    file : str
        The model file, for messages.

    Returns
    -------
    Scenario

    Raises
    ------
    ModelError
        An unknown key or a bad value; the message names ``[scenario].<key>`` (exit 2).

    Examples
    --------
    >>> s = parse_scenario({"duration": 2.0}, n=2, params=["m1", "m2"])
    >>> s.steps, s.torque_limit, s.disturbance_frequency
    (2000, (50.0, 50.0), (2.0, 3.0))
    """
    raw = dict(raw or {})
    check.no_unknown(raw, (*KEYS, *FOREIGN_KEYS), _where(file, "")[:-1])
    get = lambda key, default=None: raw.get(key, DEFAULTS.get(key, default))  # noqa: E731
    w = lambda key: _where(file, key)  # noqa: E731

    dt = check.number(get("dt"), w("dt"))
    if dt <= 0:
        raise ModelError(f"must be positive, got {dt}", where=w("dt"))
    duration = check.number(get("duration"), w("duration"))
    if duration <= 0:
        raise ModelError(f"must be positive, got {duration}", where=w("duration"))
    steps = round(duration / dt)
    if steps < 1 or abs(steps * dt - duration) > 1e-9 * duration:
        raise ModelError(f"{duration} s is not a whole number of dt = {dt} s steps", where=w("duration"))
    if steps > MAX_STEPS:
        raise ModelError(f"{steps} steps is more than {MAX_STEPS}; shorten the run or raise dt",
                         where=w("duration"))

    substeps = get("substeps")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 1000:
        raise ModelError(f"must be an integer from 1 to 1000, got {check.got(substeps)}", where=w("substeps"))

    e0 = check.per_joint(get("initial_error"), 2 * n, w("initial_error"), "q errors in rad, then dq errors in rad/s")

    lim = check.per_joint(get("torque_limit"), n, w("torque_limit"), "N m per joint", allow_inf=True)
    if any(v <= 0 for v in lim):
        raise ModelError(f"must be positive (inf = no saturation), got {list(lim)}", where=w("torque_limit"))

    amp = check.per_joint(get("disturbance_amplitude"), n, w("disturbance_amplitude"), "N m per joint")
    if any(v < 0 for v in amp):
        raise ModelError(f"must be non-negative, got {list(amp)}", where=w("disturbance_amplitude"))
    freq = check.per_joint(raw.get("disturbance_frequency", default_disturbance_frequency(n)), n,
                      w("disturbance_frequency"), "rad/s per joint")
    if any(v < 0 for v in freq):
        raise ModelError(f"must be non-negative, got {list(freq)}", where=w("disturbance_frequency"))
    phase = check.per_joint(raw.get("disturbance_phase", default_phase(n)), n, w("disturbance_phase"), "rad per joint")

    namp = check.per_joint(get("noise_amplitude"), n, w("noise_amplitude"), "N m per joint")
    if any(v < 0 for v in namp):
        raise ModelError(f"must be non-negative (0 = no noise), got {list(namp)}", where=w("noise_amplitude"))
    bw = check.number(get("noise_bandwidth"), w("noise_bandwidth"))
    nyquist = 0.5 / dt
    if not 0 < bw <= nyquist:
        raise ModelError(f"must be in (0, {nyquist:g}] Hz (the Nyquist frequency of dt), got {bw}",
                         where=w("noise_bandwidth"))
    seed = get("noise_seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ModelError(f"must be an integer in [0, 2^63), got {check.got(seed)}", where=w("noise_seed"))

    mism = raw.get("mismatch", {})
    if not isinstance(mism, Mapping):
        raise ModelError(f"must be an inline table of factors such as {{ m2 = 1.5 }}, got {check.got(mism)}",
                         where=w("mismatch"))
    factors = []
    for name, val in mism.items():
        where = f"{w('mismatch')}.{name}"
        if name not in params:
            raise ModelError(f"unknown plant parameter (known: {', '.join(params)})", where=where)
        f = check.number(val, where)
        if f <= 0:
            raise ModelError(f"a factor on the model's value, must be positive, got {f}", where=where)
        factors.append((name, f))
    factors.sort(key=lambda nf: list(params).index(nf[0]))

    settle = check.number(get("settle_time"), w("settle_time"))
    if settle < 0:
        raise ModelError(f"must be non-negative, got {settle}", where=w("settle_time"))
    sensing = parse_sensing(raw["sensing"], n=n, dt=dt, file=file) if "sensing" in raw else None
    offset = check.per_joint(get("reference_offset"), n, w("reference_offset"), "rad per joint")

    return Scenario(n=n, duration=duration, dt=dt, substeps=substeps, initial_error=e0, torque_limit=lim,
                    disturbance_amplitude=amp, disturbance_frequency=freq, disturbance_phase=phase,
                    noise_amplitude=namp, noise_bandwidth=bw, noise_seed=seed, mismatch=tuple(factors),
                    settle_time=settle, sensing=sensing, baselines=_frozen(raw.get("baselines") or {}),
                    reference_offset=offset)


def _frozen(table: Mapping) -> tuple:
    """A table as sorted (key, value) pairs, lists as tuples (hashable, comparable)."""
    if not isinstance(table, Mapping):
        return (("", table),)  # reported by baseline_options, which names the key
    return tuple(sorted((str(k), tuple(v) if isinstance(v, list) else v) for k, v in table.items()))


def parse_sensing(raw: Mapping[str, Any] | None, *, n: int, dt: float, file: str = "") -> Sensing:
    """Validate ``[scenario.sensing]`` for n joints at sample period dt (see :class:`Sensing`).

    Raises
    ------
    ModelError
        An unknown key or a bad value, naming ``[scenario.sensing].<key>`` (exit 2).

    Examples
    --------
    >>> s = parse_sensing({"encoder_counts": 2**17, "velocity": "difference"}, n=2, dt=1e-3)
    >>> round(s.encoder_step, 9), s.delay_steps
    (4.7937e-05, 0)
    """
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ModelError(f"must be a table of keys ({', '.join(SENSING_KEYS)}), got {check.got(raw)}",
                         where=_where(file, "sensing"))
    w = lambda key: f"{file}: [scenario.sensing].{key}" if file else f"[scenario.sensing].{key}"  # noqa: E731
    check.no_unknown(raw, SENSING_KEYS, w("")[:-1])
    get = lambda key: raw.get(key, SENSING_DEFAULTS[key])  # noqa: E731
    counts = check.integer(get("encoder_counts"), w("encoder_counts"), 0, 2**40)
    velocity = _chain_value(sensing.velocity_kind, w("velocity"), get("velocity"))
    f = _chain_value(sensing.filter_cutoff, w("velocity_filter_hz"),
                     check.number(get("velocity_filter_hz"), w("velocity_filter_hz")), dt)
    nq = check.per_joint(get("noise_q"), n, w("noise_q"), "rad per joint")
    ndq = check.per_joint(get("noise_dq"), n, w("noise_dq"), "rad/s per joint")
    for key, v in (("noise_q", nq), ("noise_dq", ndq)):
        if any(x < 0 for x in v):
            raise ModelError(f"a standard deviation, must be non-negative, got {list(v)}", where=w(key))
    seed = check.integer(get("noise_seed"), w("noise_seed"), 0, 2**63 - 1)
    delay = _chain_value(sensing.delay_periods, w("delay_steps"), get("delay_steps"))
    ref = get("delay_reference")
    if not isinstance(ref, str) or ref not in DELAY_REFERENCE:
        raise ModelError(f"must be one of {', '.join(map(repr, DELAY_REFERENCE))}, got {check.got(ref)}",
                         where=w("delay_reference"))
    first = get("first_command")
    if not isinstance(first, str) or first not in FIRST_COMMAND:
        raise ModelError(f"must be one of {', '.join(map(repr, FIRST_COMMAND))}, got {check.got(first)}",
                         where=w("first_command"))
    return Sensing(encoder_counts=counts, velocity=velocity, velocity_filter_hz=f, noise_q=nq, noise_dq=ndq,
                   noise_seed=seed, delay_steps=delay, delay_reference=ref, first_command=first)


def _chain_value(check, where: str, *args):
    """A :mod:`tsfuzzy.sensing` check, its message turned into a ModelError naming ``where``."""
    try:
        return check(*args)
    except sensing.SensingValueError as exc:
        raise ModelError(str(exc), where=where) from None


def scenario_of(design: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Scenario:
    """The scenario of a design (``design["scenario"]``), with optional key overrides (e.g. ``--set``)."""
    raw = dict(design.get("scenario") or {})
    raw.update(overrides or {})
    scn = parse_scenario(raw, n=int(design["n"]), params=list(design["dynamics"]["params"]),
                         file=str(design.get("model_file", "")))
    lowpass = design_lowpass(design)
    return replace(scn, sensing=replace(scn.chain, velocity_lowpass_hz=lowpass)) if lowpass else scn


def design_lowpass(design: Mapping[str, Any]) -> float:
    """The cutoff (Hz) of the controller's own velocity low-pass in design.json's certified implemented
    loop (0 = none): part of the designed controller (ts_pdc), so every run of it has it."""
    loop = (design.get("certified_loop") or {}).get("implemented") or {}
    return float(loop.get("velocity_lowpass_hz") or 0.0)
