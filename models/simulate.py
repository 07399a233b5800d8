"""Simulated MEMS accelerometers for tests, demos and load (docs/method.md §10).

Per axis and run, in mg:

    y(t) = ref + b0_run + A_run (1 − e^(−t/τ_w,run)) + c_T (T_e(t) − T₀) + c_2 (T_e(t) − T₀)²
           + c_3 (T_e(t) − T₀)³ + h·tanh(Ṫ_e / r_h) + b_GM(t) + b_RW(t) + w(t) + spikes,

quantised to multiples of 1000 / lsb_per_g mg (one LSB). t is seconds since power-on.

- `DeviceSpec`: the constants of one axis of one device (frozen dataclass). The defaults are
  paper-like (SCC1300-D02: 1 Hz, 1024 samples, 1800 LSB/g, b₀ = −3 mg, A = 6 mg,
  τ_w = 250 s, σ_b₀ = 0.15 mg, white σ = 1.5 mg, random walk 0.02 mg/√s, 1 % spikes of
  5–12 mg). `DeviceSpec.from_seed(seed, **overrides)` draws device-to-device variation
  around the defaults; overrides are applied afterwards and exactly.
- Per run: a fresh turn-on offset b0_run = b₀ + N(0, σ_b₀), warm-up amplitude
  A_run = A·(1 + A_jitter·N(0, 1)), time constant τ_w,run = τ_w·exp(tau_jitter·N(0, 1)),
  a temperature profile T(t) = T₀,run + ΔT (1 − e^(−t/τ_T)) + C·sin(2πt/P + φ_run) + noise,
  quantised to `temp_step_c` like a sensor, and fresh noise (white, Gauss–Markov, random
  walk, spikes).
- Thermal drift beyond the linear term (all off by default): an ambient cycle of amplitude C
  (`temp_cycle_c`) and period P; a quadratic c_2 and a cubic c_3; a sensing element whose
  temperature T_e lags the temperature sensor's by a first-order τ (`temp_lag_s`; with no
  lag T_e is the sensor's reading), and a hysteresis of half-width h that follows the sign
  of its rate of change (`temp_hysteresis_mg`, open at |Ṫ_e| ≈ r_h): the same temperature
  is met at different offsets warming and cooling, which no function of T alone can follow.
  `sigma_b0_mg` large makes the turn-on offset not repeat; `A_jitter` / `tau_jitter`
  make the warm-up shape vary per run (the cases where anchoring helps or hurts).
- `simulate_runs(...) -> list[Run]` (deterministic for a seed); with
  `return_truth=True` also the noise-free drift per run and axis (`true_drift`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.signal import lfilter

from models.drift import Run

__all__ = [
    "DeviceSpec",
    "SimulatedTruth",
    "device_specs",
    "quantise",
    "simulate_run",
    "simulate_runs",
    "true_drift",
]


@dataclass(frozen=True)
class DeviceSpec:
    """Constants of one axis of one simulated device (units in the names)."""

    lsb_per_g: float = 1800.0
    reference_mg: float = 0.0  # the true input (0 g for a horizontal axis)
    b0_mg: float = -3.0  # mean turn-on offset
    sigma_b0_mg: float = 0.15  # turn-on offset repeatability (per run)
    warmup_mg: float = 6.0  # A: warm-up amplitude
    tau_w_s: float = 250.0  # warm-up time constant
    A_jitter: float = 0.0  # relative std of A per run
    tau_jitter: float = 0.0  # std of ln(τ_w) per run
    temp_coeff_mg_per_c: float = 0.05  # c_T (small: the paper's temperature was constant)
    temp0_c: float = 25.0  # T₀, the device's reference temperature
    temp0_jitter_c: float = 0.2  # ambient at power-on, std per run
    temp_rise_c: float = 1.0  # ΔT of the self-heating
    tau_t_s: float = 300.0  # self-heating time constant
    temp_noise_c: float = 0.02  # white noise of the temperature sensor
    temp_step_c: float = 0.0625  # temperature sensor resolution (0: not quantised)
    temp_cycle_c: float = 0.0  # C: amplitude of an ambient temperature cycle
    temp_cycle_s: float = 86400.0  # P: its period
    temp_quad_mg_per_c2: float = 0.0  # c_2: quadratic thermal coefficient
    temp_cubic_mg_per_c3: float = 0.0  # c_3: cubic thermal coefficient
    temp_lag_s: float = 0.0  # τ of the sensing element behind the temperature sensor
    temp_hysteresis_mg: float = 0.0  # h: half-width of the thermal hysteresis
    temp_hysteresis_rate_c_per_s: float = 2e-4  # r_h: |dT_e/dt| at which it is 76 % open
    gm_sigma_mg: float = 0.1  # first-order Gauss–Markov bias, stationary std
    gm_tau_s: float = 100.0  # ... and its correlation time
    rw_mg_per_sqrt_s: float = 0.02  # bias random walk
    white_mg: float = 1.5  # white noise std
    spike_rate: float = 0.01  # fraction of samples with a spike
    spike_min_mg: float = 5.0
    spike_max_mg: float = 12.0

    @classmethod
    def from_seed(cls, seed: int, axis_index: int = 0, **overrides) -> DeviceSpec:
        """A device drawn around the defaults (deterministic in seed, axis_index).

        Varies b₀ (±1 mg), A (±15 %), τ_w (±20 % log), white σ (±10 %), c_T (±0.02 mg/°C)
        and the Gauss–Markov / random-walk levels (±20 %); `overrides` set fields exactly.
        """
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise TypeError(f"unknown DeviceSpec field(s): {', '.join(sorted(unknown))}")
        rng = np.random.default_rng([int(seed), 17, int(axis_index)])
        d = cls()
        z = rng.standard_normal(7)
        drawn = cls(
            b0_mg=d.b0_mg + 1.0 * z[0],
            warmup_mg=d.warmup_mg * (1.0 + 0.15 * z[1]),
            tau_w_s=d.tau_w_s * float(np.exp(0.2 * z[2])),
            white_mg=d.white_mg * max(0.5, 1.0 + 0.1 * z[3]),
            temp_coeff_mg_per_c=d.temp_coeff_mg_per_c + 0.02 * z[4],
            gm_sigma_mg=d.gm_sigma_mg * max(0.2, 1.0 + 0.2 * z[5]),
            rw_mg_per_sqrt_s=d.rw_mg_per_sqrt_s * max(0.2, 1.0 + 0.2 * z[6]),
        )
        return replace(drawn, **overrides)

    @property
    def lsb_mg(self) -> float:
        """One LSB in mg."""
        return 1000.0 / float(self.lsb_per_g)


@dataclass(frozen=True)
class SimulatedTruth:
    """The noise-free part of one run: per axis the drift (mg) and the run's constants."""

    run_id: str
    drift_mg: Mapping[str, np.ndarray]  # b0_run + warm-up + c_T (T − T₀), no noise
    b0_mg: Mapping[str, float]
    warmup_mg: Mapping[str, float]
    tau_w_s: Mapping[str, float]


def quantise(values_mg, lsb_per_g: float) -> np.ndarray:
    """Round mg values to whole LSBs (multiples of 1000 / lsb_per_g mg)."""
    lsb_mg = 1000.0 / float(lsb_per_g)
    return np.round(np.asarray(values_mg, dtype=np.float64) / lsb_mg) * lsb_mg


def true_drift(
    spec: DeviceSpec,
    t_s,
    temperature_c=None,
    *,
    b0_mg: float | None = None,
    warmup_mg: float | None = None,
    tau_w_s: float | None = None,
) -> np.ndarray:
    """Noise-free drift (mg): b₀ + A (1 − e^(−t/τ_w)) + c_T (T − T₀) + c_2 (T − T₀)² +
    c_3 (T − T₀)³ + h·tanh(Ṫ / r_h), with T the sensing element's temperature.

    b0_mg / warmup_mg / tau_w_s default to the spec's (device mean); pass a run's own
    values (from `SimulatedTruth`) for that run's truth. Temperature None: no T terms.
    """
    t = np.asarray(t_s, dtype=np.float64)
    b0 = spec.b0_mg if b0_mg is None else float(b0_mg)
    a = spec.warmup_mg if warmup_mg is None else float(warmup_mg)
    tau = spec.tau_w_s if tau_w_s is None else float(tau_w_s)
    out = b0 + a * (1.0 - np.exp(-t / tau))
    if temperature_c is not None:
        d = np.asarray(temperature_c, float) - spec.temp0_c
        out = out + spec.temp_coeff_mg_per_c * d
        if spec.temp_quad_mg_per_c2:
            out = out + spec.temp_quad_mg_per_c2 * d * d
        if spec.temp_cubic_mg_per_c3:
            out = out + spec.temp_cubic_mg_per_c3 * d * d * d
        if spec.temp_hysteresis_mg and len(t) > 1:
            rate = np.gradient(np.asarray(temperature_c, float), t)
            out = out + spec.temp_hysteresis_mg * np.tanh(rate / spec.temp_hysteresis_rate_c_per_s)
    return out


def _temperature(
    spec: DeviceSpec,
    t: np.ndarray,
    rng: np.random.Generator,
    phase_rng: np.random.Generator,
    ambient_c: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(the temperature sensor's reading, the sensing element's temperature). The device
    starts at `ambient_c` (default T₀) plus the jitter of a power-on's ambient."""
    start = spec.temp0_c if ambient_c is None else float(ambient_c)
    t0c = start + spec.temp0_jitter_c * rng.standard_normal()
    clean = t0c + spec.temp_rise_c * (1.0 - np.exp(-t / spec.tau_t_s))
    if spec.temp_cycle_c:
        phase = phase_rng.uniform(0.0, 2.0 * np.pi)
        clean = clean + spec.temp_cycle_c * np.sin(2.0 * np.pi * t / spec.temp_cycle_s + phase)
    temp = clean + spec.temp_noise_c * rng.standard_normal(len(t))
    if spec.temp_step_c > 0:
        temp = np.round(temp / spec.temp_step_c) * spec.temp_step_c
    if spec.temp_lag_s <= 0:
        return temp, temp
    # first-order lag of the noise-free profile, exact for any sample spacing
    alpha = 1.0 - np.exp(-np.diff(t, prepend=t[0]) / spec.temp_lag_s)
    element = np.empty_like(clean)
    element[0] = clean[0]
    if np.allclose(alpha[1:], alpha[1]):
        element[1:] = lfilter(
            [alpha[1]], [1.0, alpha[1] - 1.0], clean[1:], zi=[(1 - alpha[1]) * clean[0]]
        )[0]
    else:
        for k in range(1, len(t)):
            element[k] = element[k - 1] + alpha[k] * (clean[k] - element[k - 1])
    return temp, element


def _noise(spec: DeviceSpec, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(t)
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0] if n > 1 else 1.0))
    # first-order Gauss–Markov, stationary start
    phi = np.exp(-dt / spec.gm_tau_s)
    e = rng.standard_normal(n)
    drive = spec.gm_sigma_mg * np.sqrt(1.0 - phi**2) * e
    drive[0] = spec.gm_sigma_mg * e[0]
    if np.allclose(phi, phi[0]):
        gm = lfilter([1.0], [1.0, -phi[0]], drive)
    else:
        gm = np.empty(n)
        gm[0] = drive[0]
        for k in range(1, n):
            gm[k] = phi[k] * gm[k - 1] + drive[k]
    rw = np.cumsum(spec.rw_mg_per_sqrt_s * np.sqrt(dt) * rng.standard_normal(n))
    white = spec.white_mg * rng.standard_normal(n)
    hit = rng.random(n) < spec.spike_rate
    mag = rng.uniform(spec.spike_min_mg, spec.spike_max_mg, n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    spikes = np.where(hit, sign * mag, 0.0)
    return gm + rw + white + spikes


def simulate_run(
    specs: Mapping[str, DeviceSpec],
    t_s,
    *,
    seed: int = 0,
    run_index: int = 0,
    run_id: str | None = None,
    with_temperature: bool = True,
    ambient_c: float | None = None,
) -> tuple[Run, SimulatedTruth]:
    """One run of a device at explicit sample times `t_s` (s since power-on, may be irregular).

    The temperature profile is the device's (taken from the first axis's spec) and shared
    by all axes; `ambient_c` is where it starts (a soak in a chamber; default the device's
    T₀). Deterministic in (seed, run_index).
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t_s must be 1-D, at least 2 samples, strictly increasing")
    axes = list(specs)
    if not axes:
        raise ValueError("at least one axis")
    rid = run_id if run_id is not None else f"sim-{seed}-{run_index}"
    first = specs[axes[0]]
    temp, element = _temperature(
        first,
        t,
        np.random.default_rng([int(seed), 29, int(run_index)]),
        np.random.default_rng([int(seed), 31, int(run_index)]),
        ambient_c,
    )
    values, truth, b0s, amps, taus = {}, {}, {}, {}, {}
    for i, axis in enumerate(axes):
        spec = specs[axis]
        rng = np.random.default_rng([int(seed), 23, int(run_index), i])
        z = rng.standard_normal(3)
        b0 = spec.b0_mg + spec.sigma_b0_mg * z[0]
        amp = spec.warmup_mg * (1.0 + spec.A_jitter * z[1])
        tau = spec.tau_w_s * float(np.exp(spec.tau_jitter * z[2]))
        g = true_drift(spec, t, element, b0_mg=b0, warmup_mg=amp, tau_w_s=tau)
        y = spec.reference_mg + g + _noise(spec, t, rng)
        values[axis] = quantise(y, spec.lsb_per_g)
        truth[axis], b0s[axis], amps[axis], taus[axis] = g, float(b0), float(amp), float(tau)
    run = Run(
        t_s=t,
        axes=values,
        reference_mg={a: float(specs[a].reference_mg) for a in axes},
        temperature_c=temp if with_temperature else None,
        run_id=rid,
    )
    return run, SimulatedTruth(rid, truth, b0s, amps, taus)


def device_specs(
    seed: int, axes: Sequence[str] = ("x",), spec: DeviceSpec | Mapping | None = None, **overrides
) -> dict[str, DeviceSpec]:
    """Per-axis specs: `spec` (one for all axes, or a mapping axis -> spec), else drawn
    from the seed (`DeviceSpec.from_seed(seed, axis_index, **overrides)`)."""
    if spec is None:
        return {a: DeviceSpec.from_seed(seed, i, **overrides) for i, a in enumerate(axes)}
    if isinstance(spec, DeviceSpec):
        return {a: replace(spec, **overrides) for a in axes}
    return {a: replace(spec[a], **overrides) for a in axes}


def simulate_runs(
    n_runs: int = 9,
    seed: int = 0,
    spec: DeviceSpec | Mapping[str, DeviceSpec] | None = None,
    n_samples: int = 1024,
    sample_rate_hz: float = 1.0,
    axes: Sequence[str] = ("x",),
    t0_s: float = 0.0,
    *,
    with_temperature: bool = True,
    return_truth: bool = False,
    ambient_c: Sequence[float] | None = None,
    **overrides,
):
    """`n_runs` power-on runs of one simulated device, each `n_samples` at `sample_rate_hz`
    starting `t0_s` seconds after power-on; run_id "sim-<seed>-<i>". `ambient_c`: the
    temperature each run starts at (soaks at a few fixed temperatures), one per run.

    `spec`: None draws the device from `seed` (each axis its own constants); a DeviceSpec
    is used for every axis; a mapping gives one per axis. `overrides` (DeviceSpec fields,
    e.g. sigma_b0_mg=3.0, A_jitter=0.3) apply on top. Returns list[Run], or
    (list[Run], list[SimulatedTruth]) with `return_truth=True`.
    """
    if n_runs < 1 or n_samples < 2 or sample_rate_hz <= 0:
        raise ValueError("need n_runs >= 1, n_samples >= 2, sample_rate_hz > 0")
    specs = device_specs(seed, axes, spec, **overrides)
    t = float(t0_s) + np.arange(n_samples) / float(sample_rate_hz)
    runs, truths = [], []
    if ambient_c is not None and len(ambient_c) != n_runs:
        raise ValueError(f"ambient_c has {len(ambient_c)} temperatures for {n_runs} runs")
    for i in range(n_runs):
        run, truth = simulate_run(
            specs,
            t,
            seed=seed,
            run_index=i,
            with_temperature=with_temperature,
            ambient_c=None if ambient_c is None else ambient_c[i],
        )
        runs.append(run)
        truths.append(truth)
    return (runs, truths) if return_truth else runs
