"""The steady-state rule: batch means over two adjacent windows.

The same rule runs twice: inside LAMMPS (``fix ave/time`` windows and
``fix halt`` in ``templates/run.in``) to stop a run early, and here, on the
saved time series, to decide and report the result.

Rule
----
1. Discard the start-up transient ``t < t_discard`` (the paddle first digs
   into the bed, then clears a channel and speeds up).
2. Cut the rest into batches of length ``batch`` and take each batch's mean
   rpm, :math:`b_j`. Batches much longer than the correlation time of the
   fluctuations are nearly independent, so their scatter gives honest
   standard errors.
3. Window 1 is the last ``W`` batches, window 0 the ``W`` before. With means
   :math:`m_1, m_0` and population variances :math:`v_1, v_0`, the run is
   steady when

   .. math:: |m_1 - m_0| \\le \\max\\left(k \\sqrt{(v_1 + v_0)/(W - 1)},
             \\; r_{tol} |m_1|,\\; a_{tol}\\right)

   i.e. there is no drift between the windows beyond ``k`` standard errors of
   the difference (or beyond a tolerance too small to matter, which handles
   noise-free runs such as an empty drum or a stalled paddle).
4. The steady speed is the mean of the last ``2W`` batches, its standard
   error their standard deviation over ``sqrt(2W)``. A run too short for a
   single batch after the transient reports the mean of its last quarter
   (not steady). (With precision on demand, below, the sample grows past
   ``2W`` batches.)

Checking after every batch is a sequential test, so the chance of a false
"steady" is higher than a single 2-sigma test suggests; ``t_discard``, long
batches and the minimum time ``t_check`` keep it in check.

Warm starts
-----------
A stage of a staged run after the first, or a run from a saved end state
(``SimParams.start``), does not dig in from rest: the paddle already turns in
stirred sand, at the speed of the old drive. What it must forget is that old
drive, and how long that takes depends on how far the speed has to move and
on the bed, so the discard is adaptive:

1. a short *minimum* discard ``steady.t_discard_warm`` (0.1 s, against 0.5 s
   from rest): several times the motor's own time constant
   :math:`\\tau = I / (T_{stall}/\\omega_0 + c)` (about 12 ms at the
   calibration's drives), so the first batches are not pure spin-up;
2. then the same window test as above, from the stage's own start (each stage
   has its own ``fix ave/time`` windows, so no window spans two drives): as
   long as the speed still drifts from the old drive to the new, window 1 and
   window 0 disagree and the stage goes on. The rule is met at the earliest at
   ``t_start + 2 W batch`` of stage time (0.9 s with ``fast`` against 1.3 s
   from rest).

So the window test, not a fixed time, decides when the old drive is
forgotten. Each result also reports, as a diagnostic, the start-up transient
that an MSER truncation finds on its batch means (:func:`mser_truncation`,
``extra["transient_s"]``); it does not enter the rule, which must stay the
one LAMMPS applies to stop the run.

Precision on demand
-------------------
With ``steady.se_target`` > 0 a stage does not stop when it is first steady
but goes on until its steady speed is as precise as asked for (issue 10):

1. the window test above, as before, finds the first pair of windows with no
   drift, batches ``j - 2W .. j``;
2. from there every batch joins the sample (the windows no longer slide), and
   the stage stops at the first batch at which
   ``se_inflation * sd(sample) / sqrt(n) <= se_target``, or at ``t_max``;
3. the steady speed and its error are the mean and the batch-means error of
   that whole sample (:func:`steady_span`).

``se_inflation`` is the correction for correlated batch means: the 0.1 s
batches of ``fast`` are 1-2 autocorrelation times long, and their means have
a lag-1 correlation of +0.30, so the batch-means error is about 1.4 times too
small (``benchmarks/autocorrelation.md``); the stop uses the corrected error,
the result reports the plain one, and ``extra["rpm_se_tau"]`` the one from
the measured autocorrelation time. ``se_target = 0`` (the default) is the rule
above to the bit: the run stops when steady.

Batch length and correlation
----------------------------
Batch means give honest standard errors only if a batch is long against the
correlation time of the fluctuations. Each result therefore also reports the
integrated autocorrelation time of the rpm over the batches of its steady
speed (:func:`autocorrelation_time`, ``extra["rpm_tau_s"]``) and the standard
error that time gives (``extra["rpm_se_tau"]``). These are diagnostics, to
check ``steady.batch`` against (``benchmarks/bench_autocorrelation.py``); the
rule itself is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SteadyRule:
    """Parameters of the rule (see the module docstring).

    Parameters
    ----------
    t_discard : float
        Start-up transient that is ignored [s].
    batch : float
        Batch length [s].
    window : int
        Batches per window [1].
    k : float
        Allowed difference of the window means in standard errors [1].
    rtol : float
        Relative tolerance on the window means [1].
    atol : float
        Absolute tolerance on the window means [unit of the series].
    se_target : float
        Precision on demand [unit of the series]: once steady, the run goes on
        until ``se_inflation`` times the standard error of its steady speed is
        at most this. 0 (the default): it stops when steady.
    se_inflation : float
        Factor on the batch-means standard error for the correlation of
        adjacent batches, in the stopping test only [1].
    """

    t_discard: float
    batch: float
    window: int
    k: float = 2.0
    rtol: float = 0.005
    atol: float = 0.5
    se_target: float = 0.0
    se_inflation: float = 1.0

    @classmethod
    def from_config(cls, cfg: dict) -> SteadyRule:
        s = cfg["steady"]
        return cls(
            s["t_discard"],
            s["batch"],
            int(s["window"]),
            s["k"],
            s["rtol"],
            s["atol_rpm"],
            s["se_target"],
            s["se_inflation"],
        )

    @property
    def t_start(self) -> float:
        """Start of the first batch: ``t_discard`` rounded up to a whole batch [s].

        Batches are aligned to t = 0, as in LAMMPS."""
        return float(np.ceil(self.t_discard / self.batch - 1e-9) * self.batch)

    @property
    def t_check(self) -> float:
        """Earliest time at which the rule can be met [s]."""
        return self.t_start + 2 * self.window * self.batch


@dataclass(frozen=True)
class SteadyState:
    """Outcome of :func:`steady_state` on one series."""

    steady: bool
    mean: float
    se: float
    n_batches: int
    difference: float
    tolerance: float
    first_batch: int = 0
    precise: bool = True


def batch_means(t: np.ndarray, y: np.ndarray, t_start: float, batch: float) -> np.ndarray:
    """Means of *y* over consecutive batches ``[t_start + j batch, t_start + (j+1) batch)``.

    Only complete batches are returned; *t* [s] are the sample times, each the
    end of its averaging interval, so a sample at t belongs to the batch
    ``(t_start + j batch, t_start + (j+1) batch]``.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    idx = np.ceil((t - t_start) / batch - 1e-9).astype(int) - 1
    keep = idx >= 0
    t, y, idx = t[keep], y[keep], idx[keep]
    if t.size == 0:
        return np.empty(0)
    n = int(np.floor((t[-1] - t_start) / batch + 1e-9))
    out = np.full(n, np.nan)
    for j in range(n):
        sel = idx == j
        if sel.any():
            out[j] = y[sel].mean()
    return out[np.isfinite(out)]


def window_test(b: np.ndarray, rule: SteadyRule) -> tuple[bool, float, float]:
    """Compare the last two windows of batch means *b*: (steady, |m1-m0|, tolerance)."""
    w = rule.window
    if b.size < 2 * w:
        return False, np.nan, np.nan
    w1, w0 = b[-w:], b[-2 * w : -w]
    m1, m0 = w1.mean(), w0.mean()
    se = np.sqrt((w1.var() + w0.var()) / (w - 1))
    tol = max(rule.k * se, rule.rtol * abs(m1), rule.atol)
    diff = abs(m1 - m0)
    return bool(diff <= tol), float(diff), float(tol)


def steady_span(b: np.ndarray, rule: SteadyRule) -> tuple[int, bool, float, float]:
    """Where the steady speed starts in the batch means *b*: ``(first, steady,
    |m1-m0|, tolerance)``; the steady speed is the mean of ``b[first:]``.

    Without precision on demand (``rule.se_target = 0``) it is the last ``2W``
    batches, tested as one window pair. With it, the run went on after the
    first window pair that passed, so the sample starts there and runs to the
    end: ``first = j - 2W`` for the first ``j`` at which ``b[:j]`` passes."""
    w = rule.window
    j = first_pass(b, rule) if rule.se_target > 0 else None
    if j is not None:
        _, diff, tol = window_test(b[:j], rule)
        return j - 2 * w, True, diff, tol
    ok, diff, tol = window_test(b, rule)
    return max(0, b.size - 2 * w), ok, diff, tol


def first_pass(b: np.ndarray, rule: SteadyRule) -> int | None:
    """The first ``j`` (at least ``2W``) at which the last two windows of
    ``b[:j]`` agree, as LAMMPS tests after every batch; None if none does."""
    for j in range(2 * rule.window, b.size + 1):
        if window_test(b[:j], rule)[0]:
            return j
    return None


def steady_state(t: np.ndarray, y: np.ndarray, rule: SteadyRule) -> SteadyState:
    """Apply the steady-state rule to one series.

    Parameters
    ----------
    t : array
        Sample times [s].
    y : array
        Sampled quantity (rpm) [1/min].
    rule : SteadyRule

    Returns
    -------
    SteadyState
        ``mean`` and ``se`` come from the batches :func:`steady_span` gives
        (the last ``2W``, or all batches after the transient if fewer),
        whether or not the rule was met. ``precise``: the rule asks for no
        precision, or the run is steady and ``se_inflation * se <= se_target``
        (within 1 %, as LAMMPS's own sums may differ from these in the last
        digits).
    """
    b = batch_means(t, y, rule.t_start, rule.batch)
    first, ok, diff, tol = steady_span(b, rule)
    tail = b[first:]
    if tail.size == 0:  # run shorter than the transient: last quarter of the samples
        y = np.asarray(y, float)
        last = y[-max(1, y.size // 4) :] if y.size else y
        if last.size == 0:
            return SteadyState(False, np.nan, np.nan, 0, diff, tol, 0, False)
        se = last.std(ddof=1) / np.sqrt(last.size) if last.size > 1 else np.nan
        return SteadyState(False, float(last.mean()), float(se), 0, diff, tol, 0, False)
    se = tail.std(ddof=1) / np.sqrt(tail.size) if tail.size > 1 else np.nan
    # 1 %: LAMMPS sums the batch means itself, so the two can differ in the last digits
    precise = rule.se_target <= 0 or (ok and bool(rule.se_inflation * se <= 1.01 * rule.se_target))
    return SteadyState(ok, float(tail.mean()), float(se), int(b.size), diff, tol, first, precise)


def mser_truncation(t: np.ndarray, y: np.ndarray, batch: float) -> float:
    """Start-up transient of a series by MSER on batch means [s] (a diagnostic).

    With batch means :math:`b_1..b_n` from t = 0, the truncation point is the
    ``d`` (at most ``n/2``) that minimises the squared standard error of the
    mean of what is left, :math:`\\sum_{j>d} (b_j - \\bar b_d)^2 / (n-d)^2`
    (White 1997, MSER-m with batches as the m-step means). NaN with fewer than
    4 batches.
    """
    b = batch_means(t, y, 0.0, batch)
    if b.size < 4:
        return float("nan")
    best, d_best = np.inf, 0
    for d in range(b.size // 2 + 1):
        tail = b[d:]
        stat = tail.var() / tail.size
        if stat < best:
            best, d_best = stat, d
    return float(d_best * batch)


def autocorrelation_time(y: np.ndarray, dt: float, c: float = 5.0) -> float:
    """Integrated autocorrelation time of evenly spaced samples *y* [s] (a diagnostic).

    ``tau = dt (1 + 2 sum_{k=1..M} rho_k)``, with the autocorrelations rho_k
    from ``statsmodels`` and Sokal's window: the smallest M with
    M >= c tau(M) / dt. The mean of N samples then has the standard error
    ``s sqrt(tau / (N dt))``; batch means are nearly independent when the
    batch is several tau long. For AR(1) noise with coefficient phi,
    tau = dt (1 + phi) / (1 - phi). NaN with fewer than 16 samples or no
    variance.
    """
    from statsmodels.tsa.stattools import acf

    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    if y.size < 16 or not np.ptp(y) > 0:
        return float("nan")
    rho = acf(y, nlags=y.size - 1, fft=True)
    taus = 1.0 + 2.0 * np.cumsum(rho[1:])  # tau(M) / dt for M = 1, 2, ...
    m = np.arange(1, taus.size + 1)
    ok = m >= c * taus
    tau = taus[np.argmax(ok)] if ok.any() else taus[-1]  # else too short: a rough value
    return float(tau * dt) if tau > 0 else float("nan")


def correlation_check(
    t: np.ndarray, y: np.ndarray, rule: SteadyRule, first: int | None = None
) -> tuple[float, float]:
    """The autocorrelation time of *y* over the batches of the steady speed
    (from batch *first*, default the last ``2W``) [s], and the standard error
    of their mean that it gives, ``sd sqrt(tau / T)`` (the batch-means error's
    cross-check)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    n = int(np.floor((t[-1] - rule.t_start) / rule.batch + 1e-9)) if t.size else 0
    if n < 1:
        return float("nan"), float("nan")
    first = max(0, n - 2 * rule.window) if first is None else first
    lo = rule.t_start + first * rule.batch
    hi = rule.t_start + n * rule.batch
    sel = (t > lo + 1e-12) & (t <= hi + 1e-12)
    if sel.sum() < 16:
        return float("nan"), float("nan")
    dt = float(np.median(np.diff(t[sel])))
    tau = autocorrelation_time(y[sel], dt)
    se = float(np.std(y[sel], ddof=1) * np.sqrt(tau / (sel.sum() * dt)))
    return tau, se


def window_stats(
    t: np.ndarray, y: np.ndarray, rule: SteadyRule, first: int | None = None
) -> tuple[float, float]:
    """Mean and standard error of another series (e.g. torque) over the same
    batches that give the steady speed (from batch *first*, default the last
    ``2W``; see :func:`steady_span`)."""
    b = batch_means(t, y, rule.t_start, rule.batch)
    b = b[-2 * rule.window :] if first is None else b[first:]
    if b.size == 0:
        return np.nan, np.nan
    se = b.std(ddof=1) / np.sqrt(b.size) if b.size > 1 else np.nan
    return float(b.mean()), float(se)
