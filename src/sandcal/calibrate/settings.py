"""The knobs of the calibration search, and the unit conversion it shares."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

RAD_PER_RPM = 2.0 * math.pi / 60.0

#: Bed-to-bed scatter of the steady rpm per LAMMPS preset [1/min]: the standard
#: deviation over 5 bed seeds at the same point, the largest of a free, a
#: contact, a heavy-contact and a near-stall point (0 % moisture, 7.5 / 10 /
#: 12.5 / 15 kg), measured with ``benchmarks/bench_fidelity.py`` (tables in
#: ``benchmarks/noise_floor.md``). ``fast``: 0.6 / 8.2 / 3.1 / 1.8 rpm at the
#: 400 kPa drive of step 14's answer, with the preset as it is since step 14
#: (paddle 25 mm above the floor, axis held, runs averaged from 2 s), measured
#: 2026-12-20; the verification runs' 35 seed pairs give 7.8. Before step 14
#: (paddle at 30 mm, averaged from 0.5 s) it was 16.8. ``smoke``: 8.4, measured
#: before the stable contacts, not again. One run's own standard error (its
#: batch means) does not see it, because every run of a calibration uses the
#: same bed seed. ``r3mm`` is not measured (five fills and runs of 32,000
#: spheres): its calibrations fall back to the runs' errors and seed replicates.
BED_SCATTER_RPM = {"fast": 8.2, "smoke": 8.4}
#: The mass at which a bulk density holds under a bed mass law
#: (``Settings.bulk_mass_exponent``) [kg]: the middle of the study's masses.
BULK_REFERENCE_MASS = 10.0
#: Degrees of freedom of a BED_SCATTER_RPM value: the 5 seeds of the point where
#: the scatter was largest (``Settings.pool_noise`` weighs it by them).
BED_SCATTER_DOF = 4


def run_se_target(fraction: float, targets, floor: float, min_se: float = 1.0) -> float:
    """The error each DEM run must reach [1/min] (precision on demand, ``steady.se_target``).

    A point of the fit carries the error ``sqrt(se_target^2 + floor^2)``: its
    lab error (``pooled_rpm_se`` of the targets *targets*, at least *min_se*,
    as in the fit) and the bed-to-bed scatter *floor* of the preset. A run's
    own error adds to it in quadrature, so a run whose error is *fraction* of
    it changes the point's weight by at most ``fraction^2 / 2``. The target is
    that fraction of the smallest such error among the points with sand (the
    point that asks for the most), one number for every run of the
    calibration."""
    import numpy as np

    se = targets["pooled_rpm_se"].where(targets["mass"] > 0).values
    se = se[np.isfinite(se)]
    smallest = max(float(se.min()) if se.size else min_se, min_se)
    return float(fraction) * math.hypot(smallest, floor)


def calibration_sand(ds) -> dict[float, tuple]:
    """The contact law per moisture that the calibration *ds* (a
    ``calibration.nc`` Dataset) ran with: its ``Settings.sand_contact``, stored
    as JSON in ``ds.attrs["settings"]``, as moisture [percent] ->
    ``SimParams.sand`` pairs, the moistures without settings left out."""
    import json

    from ..seam import sand_overrides

    table = json.loads(ds.attrs.get("settings", "{}")).get("sand_contact") or {}
    pairs = {float(mo): sand_overrides(values) for mo, values in table.items()}
    return {mo: sand for mo, sand in sorted(pairs.items()) if sand}


def omega(rpm):
    """Shaft speed [rad/s] from *rpm* [1/min]."""
    return rpm * RAD_PER_RPM


STALL_OMEGA = 1e-6  # a run whose shaft turns slower than this [rad/s] stalled


def is_stalled(rpm) -> bool:
    """Whether a run's steady *rpm* [1/min] is a stalled paddle. The DEM's
    stalled runs end at a few 1e-7 rpm, not at 0, so a test ``rpm <= 0``
    takes them for turning ones."""
    return omega(rpm) <= STALL_OMEGA


@dataclass
class Settings:
    """Knobs of the search.

    Parameters
    ----------
    t_stall_guess : float
        Starting stall torque [N m] (any order of magnitude works: stalled runs
        push the surrogate up).
    ced_max : float
        Upper bound of the CED search [J/m^3].
    ced_trust : float
        Trust region of stage 3 [1]: the CED search goes at most this factor
        above the largest CED run so far with moist sand (at least
        ``ced_trust * ced_trust_floor``), so the surrogate, linear in the CED,
        is not extrapolated to a bound where no run has been: a moisture whose
        first fit wants more cohesion than any run had gets there in steps
        of this factor, a run at each. 0: no trust region (the whole range).
    ced_trust_floor : float
        The smallest CED the trust region counts as "run so far" [J/m^3].
    tol_sigma : float
        A point is re-simulated when the parameters moved its predicted rpm by
        more than ``tol_sigma`` times the DEM noise; the default 1.96*sqrt(2)
        is the 95 % band of the difference of two runs that differ by noise only.
    min_noise_rpm : float
        Floor of the DEM noise estimate [1/min].
    min_target_se : float
        Floor of a target's standard error [1/min] (stalled targets have 0).
    max_runs : int
        Hard cap on new simulations in one call.
    max_rounds : int
        Cap on verification rounds per phase.
    replicates : int
        Seed replicates run to measure the DEM noise.
    seed : int
        Seed of the bed filling of every run (replicates use seed+1...).
    bed_scatter_rpm : float
        Bed-to-bed scatter of the steady rpm [1/min] (:data:`BED_SCATTER_RPM`
        for the LAMMPS presets): the DEM noise is at least this.
    robust_scale : float
        Stage 3 (CED) weighs the standardized residuals ``z`` with the soft-L1
        loss ``2 c^2 (sqrt(1 + (z/c)^2) - 1)``, ``c = robust_scale``: quadratic
        within about ``c`` standard errors, linear beyond, so one point whose
        model response jumps (a stall, or a cleared channel) cannot decide the
        CED on its own. 0: plain least squares.
    bulk_density : dict
        Bulk density of the sand per moisture content [kg/m^3] (moist sand
        bulks, so the same mass stands higher); it sets each run's bed height.
        Empty: the simulator's default. The CLI reads ``labdata/bulk_density.csv``.
        With ``calibrate_bulk`` these are the centres of the prior.
    bulk_mass_exponent : dict
        The bed's mass law per moisture content [1]: a bed of mass ``m`` stands
        at the density ``rho (m / BULK_REFERENCE_MASS)^kappa``, ``rho`` the bulk
        density of the moisture (input or calibrated), ``kappa`` this exponent.
        0 or missing (the default): one density at every mass. A moist bed that
        consolidates under its own weight has ``kappa > 0`` (it stands less
        high per kilogram the more sand there is); ``kappa`` follows from two
        bed heights measured in the drum, ``1 - ln(h2/h1) / ln(m2/m1)``. The
        CLI reads the column ``mass_exponent`` of ``labdata/bulk_density.csv``.
    calibrate_bulk : bool
        Calibrate the bulk density of each moist moisture jointly with its CED
        (stage 3), with a Gaussian prior centred on ``bulk_density`` of relative
        standard deviation ``bulk_prior_rel``. The dry bulk density stays the
        input unless ``calibrate_dry_bulk``. False: the moist bulk densities are
        fixed inputs.
    calibrate_dry_bulk : bool
        Calibrate the dry bulk density too, in stages 1+2, with the same kind
        of prior (centre ``bulk_density[0]``): the height at which a dry bed of
        a given mass stands in the stirred drum, which decides how deep the
        paddle dips into it. It is one parameter shared by every pressure
        point, so the per-point stall-torque solves are nested in a 1-D search
        over it (:func:`search.solve_dry_bulk`). False (the default): the input.
    bulk_prior_rel : float
        Relative standard deviation of the bulk-density prior [1]: 0.10 covers
        the published bulking of fine and medium sands (15-30 % at 2-4 %
        moisture, i.e. +-7 % around the table's value) with room for a stirred
        bed that is looser than a poured one.
    bulk_bounds : tuple
        Search bounds of the bulk density, as fractions of the prior centre.
    pool_noise : bool
        The DEM noise from the seed replicates (one degree of freedom per pair)
        *pooled* with the measured bed-to-bed scatter (``BED_SCATTER_DOF``
        degrees of freedom), ``sqrt((sum d^2/2 + dof s_bed^2) / (n_pairs + dof))``,
        instead of the larger of the two: one replicate pair alone is a
        chi-square(1) estimate, off by a factor 2 either way one time in four.
        False (the default): the larger.
    verify_rounds : int
        After the search, run every point with sand whose closest run is not
        at the final parameters at them, and solve again; this many rounds
        (:meth:`State.unverified`). 0 (the default): the table holds the
        closest runs, up to the tolerance away by the surrogate (which does
        not see a response that jumps; ``benchmarks/bench_verify.py``).
    backtrack_step : float
        A verification round whose runs fit the experiment worse than an
        earlier round's is followed by one run this fraction of the way from
        the best round's parameters to the worse round's (again from the best
        after a backtrack that fits worse, so the step shrinks by this factor
        each time): a line search that shrinks a step that did not pay off.
        0: every round at the refitted optimum.
    combine_tol : float
        After two or more verification rounds, each moisture may take its
        CED and bulk density from the round whose runs fit that moisture
        best (the stages share only the drive), when that round's drive and
        the reported one (the dry stage's round's) agree at the moisture's
        points to this fraction of the DEM noise in every predicted rpm
        (:func:`~sandcal.calibrate.calibration.combine`). 0: the answer is
        one round.
    rerun_sets : bool
        Before a further verification round, a moist stage whose complete run
        set of the search fits it clearly better than every round, but at a
        drive ``combine_tol`` does not allow, has that set's bed run at the
        current drive (:func:`~sandcal.calibrate.calibration.rerun_sets`).
        False: every round at the refitted optimum (or the backtrack).
    verify_seeds : int
        In the verification rounds, run each point the surrogate puts in
        contact (``seed_band``) on this many bed seeds (``seed``, ``seed`` + 1,
        ...) and let the table hold their mean: one bed's steady rpm scatters
        by up to 8 rpm there with ``fast`` (``BED_SCATTER_RPM``; 17 before
        step 14), while the lab's targets are means over two runs on two
        days. The fit weighs such a point with the DEM noise of the mean,
        ``s / sqrt(n)``. 1 (the default): one bed per point.
    seed_band : tuple
        The contact regime for ``verify_seeds``: a predicted rpm between these
        fractions of the no-sand rpm at that pressure. Free running (above 0.9:
        8.7 rpm of scatter) and near stall (below 0.2: 4.5 rpm) scatter 2-4
        times less.
    sand_contact : dict
        The sand contact law per moisture content: moisture [percent] -> a
        dict of :data:`~sandcal.seam.SAND_KEYS` (sliding, wall and rolling
        friction) over the simulator's settings for every run with sand at
        that moisture (``SimParams.sand``; ``sandcal calibrate
        --sand-contact``). A moisture not in it, and every no-sand run, keep
        the simulator's. Empty (the default): one contact law for all.
    error_draws : int
        The standard errors' check (:func:`~sandcal.calibrate.uncertainty.honest_errors`):
        each error is at least its spread over this many solves with the targets
        redrawn and the surrogate's own measured prediction error added (the
        linear propagation alone trusts the surrogate's curvature; on a
        self-consistency campaign it put a bulk density 6.35 errors from the
        truth, ``benchmarks/bench_error_check.py``). 0 (the default): the
        linear errors only.
    dem_errors : bool
        The moist CEDs' errors from the DEM's own slopes, where the bulk
        density is not calibrated (:mod:`~sandcal.calibrate.dem_slopes`):
        after the verification each such moist point with sand is run on the
        answer's bed with the CED moved to either side (36 runs for the
        study's two moist stages), and that error replaces the surrogate's
        (linear or bootstrap). False (the default): the surrogate's.
    dem_polish : bool
        After the verification, move each moist CED to where the DEM's own
        runs fit best, the drive and the bed held at the answer
        (:func:`~sandcal.calibrate.dem_slopes.polish`): each moist point is
        run at the slope stencil's two CEDs, and at the CED their parabolas
        put the best fit, kept only if those runs fit better (3 runs a moist
        point, 54 for the study's; a second round, as many again at most,
        where a kept move reached its stencil's span). With ``dem_errors``
        the error is the slope there, from the same runs. False (the
        default): no polish.
    surrogate : str
        The surrogate that steers the search (``surrogate.SURROGATES``):
        ``"global"`` (the default: one anchor line per moisture and mass) or
        ``"local"`` (:class:`~sandcal.calibrate.surrogate.LocalSurrogate`:
        anchors weighted by how near each run's CED and bulk density are).
    staged : bool
        Run the requests of one round that share a bed (same mass, CED, bulk
        density, seed) as one staged simulation, the drives in increasing
        pressure as the lab steps them (:meth:`Runner.run_chains`): stage k
        starts from the flow that stage k - 1 left. False: every run from rest.
    """

    t_stall_guess: float = 5.0
    ced_max: float = 1.0e5
    ced_trust: float = 3.0
    ced_trust_floor: float = 1000.0
    tol_sigma: float = 2.77
    min_noise_rpm: float = 0.5
    min_target_se: float = 1.0
    max_runs: int = 80
    max_rounds: int = 4
    replicates: int = 1
    seed: int = 1
    bed_scatter_rpm: float = 0.0
    robust_scale: float = 2.0
    bulk_density: dict = field(default_factory=dict)
    bulk_mass_exponent: dict = field(default_factory=dict)
    calibrate_bulk: bool = False
    calibrate_dry_bulk: bool = False
    bulk_prior_rel: float = 0.10
    bulk_bounds: tuple = (0.6, 1.25)
    staged: bool = False
    pool_noise: bool = False
    verify_rounds: int = 0
    backtrack_step: float = 0.5
    combine_tol: float = 0.25
    rerun_sets: bool = True
    verify_seeds: int = 1
    seed_band: tuple = (0.2, 0.9)
    sand_contact: dict = field(default_factory=dict)
    error_draws: int = 0
    dem_errors: bool = False
    dem_polish: bool = False
    surrogate: str = "global"

    def in_seed_band(self, rpm: float, free: float) -> bool:
        """Whether *rpm* lies in the contact regime ``seed_band``: between those
        fractions of *free*, the no-sand rpm at its pressure."""
        lo, hi = self.seed_band
        return lo * free <= rpm <= hi * free

    def bulk_calibrated(self, moisture: float) -> bool:
        """Whether the bulk density at *moisture* is calibrated: a prior centre,
        and ``calibrate_bulk`` (moist sand) or ``calibrate_dry_bulk`` (dry)."""
        on = self.calibrate_bulk if moisture > 0 else self.calibrate_dry_bulk
        return on and self.bulk_for(moisture) > 0

    def bulk_prior_z(self, moisture: float, bulk: float) -> float:
        """The calibrated bulk density *bulk* at *moisture* as a standardized
        residual of its prior: ``(bulk - centre) / (bulk_prior_rel centre)``."""
        centre = self.bulk_for(moisture)
        return (bulk - centre) / (self.bulk_prior_rel * centre)

    def sand_for(self, moisture: float) -> tuple:
        """``SimParams.sand`` of the runs with sand at *moisture*: ``()`` (the
        simulator's contact law) unless ``sand_contact`` gives one."""
        from ..seam import sand_overrides

        return sand_overrides(self.sand_contact.get(float(moisture), {}))

    def run_inputs(self, moisture: float) -> tuple[float, tuple, float]:
        """The inputs of a run with sand at *moisture* besides the parameters:
        ``(bulk_for(moisture), sand_for(moisture), mass_exponent(moisture))``,
        the last three arguments of ``Theta.params``."""
        return self.bulk_for(moisture), self.sand_for(moisture), self.mass_exponent(moisture)

    def mass_exponent(self, moisture: float) -> float:
        """The exponent of the bed's mass law at *moisture* (``bulk_mass_exponent``) [1]."""
        return float(self.bulk_mass_exponent.get(float(moisture), 0.0))

    def bed_density(self, moisture: float, mass: float, bulk: float) -> float:
        """The density of a bed of *mass* [kg] at *moisture* whose bulk density
        is *bulk* [kg/m^3]: :func:`bed_density` with ``mass_exponent(moisture)``."""
        return bed_density(bulk, mass, self.mass_exponent(moisture))

    def bulk_for(self, moisture: float) -> float:
        """Bulk density at *moisture* [kg/m^3], 0 (the simulator's default) if not given."""
        return float(self.bulk_density.get(float(moisture), 0.0))

    def ced_limit(self, run_ceds) -> float:
        """Upper limit of the CED search [J/m^3] given the CEDs of the moist-sand
        runs so far (``ced_trust``): ``ced_max`` without runs or a trust region."""
        ceds = [float(c) for c in run_ceds]
        if self.ced_trust <= 0 or not ceds:
            return self.ced_max
        return min(self.ced_max, self.ced_trust * max(max(ceds), self.ced_trust_floor))


def bed_density(bulk: float, mass: float, kappa: float) -> float:
    """The bed's mass law: ``bulk (mass / BULK_REFERENCE_MASS)^kappa`` [kg/m^3];
    *bulk* itself where ``kappa`` is 0, the mass 0 or the bulk density 0 (the
    simulator's default)."""
    if kappa == 0 or mass <= 0 or bulk <= 0:
        return float(bulk)
    return float(bulk) * (float(mass) / BULK_REFERENCE_MASS) ** float(kappa)


def soft_l1(z: float, c: float) -> float:
    """Soft-L1 loss of a standardized residual: ``2 c^2 (sqrt(1 + (z/c)^2) - 1)``;
    ``z^2`` for ``c <= 0``. Equals ``z^2`` to first order for ``|z| << c``."""
    if c <= 0:
        return z * z
    return 2.0 * c * c * (math.sqrt(1.0 + (z / c) ** 2) - 1.0)
