"""The structured schema of every config: one dataclass per section, all of them here.

Hydra composes the YAML of ``conf/`` (and the sweep specs of ``sweeps/``) against
:class:`Config`, so an unknown key or a value of the wrong type fails before anything runs;
:func:`fjtune.config.validate` then checks every value's range. Every verb reads the same
schema; a verb uses its own sections (``sweep``, ``check``, ``tune``, ``worst``, ``margin``) and leaves the others be.

This module imports no other part of fjtune: every layer above may read the schema.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
from typing import Any

from omegaconf import MISSING

# ---- the closed loop -------------------------------------------------------------------------


@dataclasses.dataclass
class GainsConfig:
    k1: float = 2.0
    k2: float = 10.0
    k01: float = 20.0
    k3: float = 40.0
    k4: float = 60.0
    k02: float = 80.0
    scale: float = 1.0  # multiplies all six (a sweep axis gains.scale multiplies on top of it)


@dataclasses.dataclass
class PlantConfig:
    robot: str = "single_link"
    tau1: float = 1.0
    tau2: float = 2.0
    # |u_i| that reaches joint i saturates here: a number, one per joint, or null (no limit)
    torque_limit: Any = None
    # The plant's own numbers, one per physical parameter (the robot's param_names order) or per
    # disturbance coefficient; null: the example's. Every number of a plant is a key, so any
    # plant (a worst case found by `python -m fjtune worst`, a sweep's drawn row) replays with
    # `simulate` from overrides alone.
    pert_amp: Any = None  # theta_j(t) = theta0_j + s * pert_amp_j * sin(pert_freq_j t + pert_phase_j)
    pert_freq: Any = None
    pert_phase: Any = None
    dist_coef: Any = None  # the coefficients of d1, d2 (robot-specific layout)


@dataclasses.dataclass
class UncertaintyConfig:
    perturbation_scale: float = 1.0  # multiplies every time-varying perturbation amplitude
    delayed_term_scale: float = 1.0  # multiplies H1, H2
    disturbance_scale: float = 1.0  # multiplies d1, d2
    stiffness_scale: float = 1.0  # multiplies the plant's joint stiffness K (the controller's K0 stays the model's)


@dataclasses.dataclass
class InitConfig:
    # Per joint; a scalar applies to every joint.
    q1: Any = 0.0
    q1d: Any = 0.0
    q2: Any = 0.0
    q2d: Any = 0.0
    eta10: Any = 0.0
    eta20: Any = 0.0


@dataclasses.dataclass
class ReferenceConfig:
    # qr_i = offset_i + amplitude_i sin(omega t + phase_i)
    omega: float = 1.0
    amplitude: Any = 1.0
    phase: Any = 0.0
    offset: Any = 0.0


@dataclasses.dataclass
class ControllerConfig:
    kind: str = "observer"  # "observer" | "difference"
    sample_time: float = 1e-3  # backward-difference baseline's T


@dataclasses.dataclass
class SimConfig:
    # "auto": per member, the accuracy step dt_max unless RK4's stability needs a smaller one
    # (the largest dt_max / 2^j: halvings, so members share steps); or a number: that step for every member (a member it
    # leaves outside the stability region is flagged, step_margin < 1)
    dt: Any = "auto"
    dt_max: float = 1e-3
    stability_safety: float = 0.8  # auto steps keep every mode inside this x the region's boundary
    # Verdicts verified by refinement; null: the verb decides (on in sweep, tune's held-out
    # evaluation and report; off in simulate and the tuner's training runs)
    verify: bool | None = None
    verify_fraction: float = 0.02  # ok members re-run at random: an error bar on the numerics
    refine_factor: int = 4  # each refinement divides the step by this
    refine_levels: int = 2  # refinements at most (dt/4, dt/16)
    verify_rtol: float = 0.01  # an ok member's ultimate bound must agree across two steps to this
    thin_margin: float = 1.25  # members with a step margin below this are verified too
    t_end: float = 20.0
    settle: float | None = None  # None: the last half of the run
    save_every: float = 1e-3
    tau_max: float | None = None  # ring-buffer capacity; None: the configured (or drawn) delays
    divergence_threshold: float = 1e6
    switching: str = "corrected"  # "corrected" | "blind"
    precision: str = "float64"  # "float64" | "float32"
    chunk_size: int | None = None  # None: from memory_budget_mb
    memory_budget_mb: float = 2048.0
    progress: bool = True


@dataclasses.dataclass
class MonteCarloConfig:
    """Distributions of the random perturbations (each draw: uniform on the range given), for
    sweeps (``sweep.seeds`` draws per point) and tuning (its training and held-out draws).

    Factors multiply the experiment's values; [1, 1] (or 0 for the jitters) keeps them fixed.
    """

    amp_factor: list[float] = field(default_factory=lambda: [0.5, 1.5])  # perturbation amplitudes
    freq_factor: list[float] = field(default_factory=lambda: [0.5, 1.5])  # their frequencies
    phase_jitter: float = 3.141592653589793  # added to their phases, uniform on +-
    tau1: list[float] | None = None  # [lo, hi] seconds; None keeps plant.tau1
    tau2: list[float] | None = None
    dist_factor: list[float] = field(default_factory=lambda: [0.5, 1.5])  # d1, d2 coefficients
    init_offset: float = 0.05  # added to q1(0), uniform on +- (rad)
    draw: int | None = None  # simulate one draw (a sweep's samples.csv column `seed`); None: the plant as configured


# ---- python -m fjtune sweep ------------------------------------------------------------------


@dataclasses.dataclass
class AxisConfig:
    """One grid axis: explicit ``values``, or ``num`` points from ``start`` to ``stop``
    (evenly spaced, or geometrically with ``log: true``)."""

    key: str = MISSING  # a sweepable config key, e.g. gains.k2, gains.scale, plant.tau1
    values: list[float] | None = None
    start: float | None = None
    stop: float | None = None
    num: int | None = None
    log: bool = False


@dataclasses.dataclass
class SweepConfig:
    """A sweep spec (``sweeps/sweep/NAME.yaml``, selected with ``sweep=NAME``): a list of axes
    over numeric config keys, whose Cartesian product is the grid, and ``seeds`` Monte-Carlo
    draws per grid point."""

    name: str = "custom"  # the spec's name, for titles and the record
    axes: list[AxisConfig] = field(default_factory=list)
    seeds: int = 0  # Monte-Carlo draws per grid point; 0: Monte-Carlo off (the nominal plant)
    store: str = "results/sweeps"  # per-chunk results, one directory per config hash (resume)
    fresh: bool = False  # recompute every chunk even if the store has it
    figures: bool = True
    distributed: bool = False  # jax.distributed.initialize() first (multi-host, e.g. SLURM)
    # With distributed: process 0's host:port, the process count and this process's rank; null:
    # detected by JAX (SLURM's SLURM_* variables, Open MPI; JAX_COORDINATOR_ADDRESS for the address)
    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    # "i/N": this job computes only chunk k with k % N == i into sweep.store (a SLURM job array,
    # a multirun); null: every chunk. merge: the whole sweep's tables from the store, nothing computed
    shard: str | None = None
    merge: bool = False
    # -- what the Monte-Carlo figures guarantee (fjtune.study.statements) ----------------------
    # The confidence of every interval and bound in summary.csv, sweep.json and the figures
    # (Clopper-Pearson intervals on the failure probability, order-statistic bounds on the p95).
    # This is the key; there is no `study` section (fjtune.study.confidence's `study.*` names
    # are its functions' arguments).
    confidence: float = 0.95
    # The failure probability "all bounded" is tested against: the figures mark points whose
    # Clopper-Pearson upper end is above it, summary.csv's `decision` says below/above/undecided,
    # and sequential stopping decides against it.
    failure_level: float = 0.05
    # -- planned sample sizes and sequential stopping (fjtune.study.sequential) ---------------
    # [eps, delta]: print the number of draws that certifies "failure probability <= eps with
    # confidence 1 - delta" when none fails, N = ceil(ln delta / ln(1 - eps)); null: no plan.
    plan: list[float] | None = None
    use_plan: bool = False  # draw the plan's N per point (sweep.seeds is then ignored)
    # 0: every point gets sweep.seeds draws. L >= 1: the draws come in L looks of
    # ceil(seeds / L) per point, and a point stops at the first look where the failure
    # probability is decided below or above sweep.failure_level at sweep.confidence
    # (Bonferroni-corrected over the L planned looks).
    stop_looks: int = 0


# ---- python -m fjtune check (Theorem 3.1, docs/theorem.md) -----------------------------------


@dataclasses.dataclass
class ConstantsConfig:
    """Level F: the free constants of the proof (all > 0).

    The defaults are what ``check.search=true`` finds (seed 0) at Example 4.1's gains with
    printed deltas, rounded: the best margin there (min ratio 0.04, not a certificate).
    """

    alpha1: float = 29.0
    alpha5: float = 8.8e-05
    beta2: float = 0.1
    beta3: float = 160.0
    beta4: float = 19.0
    beta6: float = 0.022
    a1: float = 590.0
    a2: float = 110.0
    a3: float = 34.0
    a4: float = 0.74
    a5: float = 20.0
    a6: float = 1.1
    a7: float = 47.0
    a8: float = 110.0
    a9: float = 4.7
    a10: float = 99.0
    a11: float = 720.0
    a12: float = 0.063
    a13: float = 0.13
    a14: float = 0.15
    a15: float = 0.054
    rho: float = 9.6


@dataclasses.dataclass
class CheckConfig:
    mode: str = "check"  # "check" | "min_gains_sequential" | "min_gains_joint"
    delta_mode: str = "printed"  # "printed" (40)-(42) or "tight" (dropped gain factors kept)
    verbatim: bool = False  # the formulas as printed: none of the fixes F1, F2, F8, F11
    constants: ConstantsConfig = field(default_factory=ConstantsConfig)
    search: bool = False  # search the free constants (maximise the smallest ratio)
    search_steps: int = 1000  # Adam iterations per phase of every search
    search_starts: int = 8  # seeded starts (the configured point and perturbations of it)
    search_time_grid: int = 256  # time points the search evaluates; the result is re-checked on time_grid
    margin: float = 0.02  # min-gains modes: every ratio >= 1 + margin
    tau_bar: list[float] | None = None  # (tau1_bar, tau2_bar) delay bounds; None: the configured delays
    time_grid: int = 4096  # points per common period of the plant and reference
    horizon: float | None = None  # sup-over-time window [s]; None: the common period
    q_grid: int = 17  # points per joint over [-pi, pi] for sup over configurations


# ---- python -m fjtune tune ---------------------------------------------------------------------


@dataclasses.dataclass
class PointConfig:
    """``tune.mode=evaluate``: the gains the training objective is evaluated at, one key per gain
    so that a Hydra sweeper can search each (null: the tuner's start value)."""

    k1: float | None = None
    k2: float | None = None
    k01: float | None = None
    k3: float | None = None
    k4: float | None = None
    k02: float | None = None


@dataclasses.dataclass
class TuneConfig:
    # -- budget ------------------------------------------------------------------------------
    steps: int = 100  # gradient evaluations (one optax update after each but the last)
    train_seeds: int = 8  # training batch: Monte-Carlo draws 0 .. train_seeds-1
    heldout_seeds: int = 64  # held-out batch: draws heldout_start .. heldout_start+heldout_seeds-1
    heldout_start: int = 1_000_000  # far from the training ids, so changing train_seeds keeps them disjoint
    t_end: float | None = None  # horizon of the training runs; None: sim.t_end (held out: always sim.t_end)
    # -- search space: the six gains k1 k2 k01 k3 k4 k02, in log space ----------------------
    start: list[float] | None = None  # None: the experiment's gains (times gains.scale)
    lower: list[float] | None = None  # six absolute bounds; None: lower_factor * start
    upper: list[float] | None = None  # None: upper_factor * start
    lower_factor: float = 0.1
    upper_factor: float = 10.0
    freeze: list[str] = field(default_factory=list)  # gain names held at their start
    # -- first stage: from a start whose loop linearised at t = 0 is unstable, search the box for
    # gains that stabilise it before descending (fjtune.tune.stabilise)
    stabilize: bool = True
    stabilize_target: float = -0.1  # the spectral abscissa [1/s] the first stage stops at (< 0)
    stabilize_budget: int = 4096  # linearisations the first stage may compute (256 a round)
    # -- objective ---------------------------------------------------------------------------
    error: str = "rms"  # "rms": RMS tracking error over the settle window; "ise": its integral of |e|^2
    torque_weight: float = 0.5  # weight of the RMS torque term
    normalize: bool = True  # divide both terms by their training means at the start gains
    cvar_alpha: float = 0.0  # 0: mean over members; a in (0, 1): CVaR_a, the mean of the worst 1-a
    failure_penalty: float = 100.0  # cost of a member that diverged or turned non-finite
    # -- optimiser ---------------------------------------------------------------------------
    optimizer: str = "adam"  # an optax optimiser by name (fjtune.tune.loop.OPTIMIZERS)
    lr: float = 0.1  # in log-gain units: 0.1 moves a gain by about 10 % a step
    clip_norm: float | None = None  # clip the gradient's global norm first
    max_bad_steps: int = 5  # non-finite steps in a row that are skipped before one is taken
    patience: int = 15  # stop after this many steps without a relative improvement of min_delta
    min_delta: float = 1e-3
    gradient: str = "sensitivity"  # "sensitivity": hand-written forward sensitivities; "jacfwd": jax.jacfwd
    chunk_size: int | None = None  # training members per compiled call; None: from sim.memory_budget_mb
    # -- hard goals (null: not imposed), enforced as constraints by goal_method (fjtune.tune.goals)
    peak_torque_max: float | None = None  # max |u_i| over the run, the joints and every draw [Nm]
    rms_torque_max: float | None = None  # every draw's RMS torque [Nm]
    failure_rate_max: float | None = None  # fraction of draws that fail (verified failures)
    # S: the design survives both delays times S; trained on the training draws at the delays x S
    # too, checked on the held-out draws at the delays x S (failure probability decided below
    # sweep.failure_level at sweep.confidence); goal_margin does not apply to it
    delay_margin_min: float | None = None
    # the training draws must meet each limit times (1 - margin): on two_link the worst peak over
    # the 64 held-out draws was 1.04-1.13x that over the 8 training draws at designs on the limit
    goal_margin: float = 0.10
    # "projection": the optimiser steps on the objective alone, each step projected onto the
    # goals linearised at the iterate; "al": an augmented Lagrangian (the penalty in the gradient)
    goal_method: str = "projection"
    al_rho: float = 10.0  # the augmented Lagrangian's initial penalty weight
    al_every: int = 10  # evaluations between multiplier updates
    heldout_candidates: int = (
        8  # training-feasible designs checked on the held-out draws: half the cheapest, half fallbacks
    )
    # -- the trade-off front: front=N tunings over peak-torque limits from front_min to front_max
    # times the start's held-out peak torque (geometric), each warm-started from the last
    front: int = 0
    front_min: float = 1.1  # above 1: at the start's own worst peak the start misses the limit less the margin
    front_max: float = 4.0
    front_steps: int | None = None  # steps per point; None: tune.steps
    random_search: bool = False  # also a random-search baseline at the same budget (front and report)
    # -- "tune": descend; "evaluate": the training objective at tune.at (normalised at the start),
    # one forward run, returned as the job's value (hydra/sweeper=fjtune_optuna minimises it)
    mode: str = "tune"
    at: PointConfig = field(default_factory=PointConfig)
    # -- robust tuning against a searched worst case (fjtune.worst): every adversary_every
    # evaluations a short worst-case search (worst.* keys: measure, starts, directions, ...) at
    # the current gains, adversary_iterations ascent steps from the training draws' worst, and
    # its plant replaces the last training member; the held-out record adds the worst case
    # searched against the start's and the tuned gains (worst.budget each)
    adversary: bool = False
    adversary_every: int = 10
    adversary_iterations: int = 3


# ---- python -m fjtune worst -------------------------------------------------------------------


@dataclasses.dataclass
class WorstConfig:
    """The worst case over the uncertainty set: the ``montecarlo.*`` ranges as a box (amplitude
    and frequency factors and phases of the perturbations, disturbance factors, the initial
    offset, the delays where montecarlo.tau1/tau2 are set), searched by projected gradient
    ascent from the worst Monte-Carlo draws of a first batch (:mod:`fjtune.worst`)."""

    measure: str = "ultimate_bound"  # maximised: ultimate_bound | rms_error | peak_torque
    budget: int = 1000  # compute, in forward runs of one member (Monte-Carlo draws' worth)
    first_batch: int = 256  # Monte-Carlo draws 0 .. first_batch-1 seed the starts (part of the budget)
    starts: int = 4  # the worst draws the ascent starts from
    directions: int = (
        7  # random directions per start and iteration (starts x (directions + 1): a power of two wastes nothing)
    )
    step: float = 0.25  # initial step: the largest coordinate change, in box units (the box is [0, 1]^d)
    fd_step: float = 1e-4  # forward-difference step, box units (gradient=fd)
    power: int = 16  # p of the p-norm of |e| over the settle window (the ultimate bound's smooth stand-in)
    save_every: float = (
        0.01  # the stand-in's time grid [s] (the true measure is on every step): a multiple of sim.save_every
    )
    gradient: str = "fd"  # "fd": forward differences along the directions; "jvp": one jax.jvp
    compare: bool = True  # also the Monte-Carlo maximum of the same budget (draws 0 .. budget-1)


# ---- python -m fjtune margin -------------------------------------------------------------------


@dataclasses.dataclass
class MarginConfig:
    """The robustness margin (:mod:`fjtune.study.margin`): the largest factor on one quantity of
    the Monte-Carlo draws at which the failure probability stays decided below
    ``sweep.failure_level`` at ``sweep.confidence``."""

    # delays (tau1 and tau2 together) | tau1 | tau2 | perturbation | delayed_terms | disturbance |
    # stiffness (the plant's K divided by the factor) | any per-member key (a sweep axis key)
    direction: str = "delays"
    draws: int = 64  # Monte-Carlo draws per factor, the same plants at every factor
    # 1: every factor gets every draw. L > 1: the draws in L looks of ceil(draws / L), and a factor
    # stops once decided (Bonferroni over the L looks: deciding "passes" needs more draws).
    looks: int = 1
    batch: int = 12  # factors simulated together in one batch
    start: float = 1.0  # the first batch spans start .. stop geometrically; start is the smallest factor tried
    stop: float = 8.0
    max_factor: float = 64.0  # with no failure, batches above stop go up to this factor, never beyond
    rtol: float = 0.02  # stop once the bracket's ends are within this relative width
    rounds: int = 8  # batches at most
    bound_max: float | None = None  # also the performance margin: the ultimate bound's p95 upper bound below this
    worst: bool = False  # also the worst case (worst.* keys) at both ends of the bracket
    figures: bool = True


# ---- the root ------------------------------------------------------------------------------------


@dataclasses.dataclass
class Config:
    name: str = MISSING  # the experiment
    plant: PlantConfig = field(default_factory=PlantConfig)
    gains: GainsConfig = field(default_factory=GainsConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    init: InitConfig = field(default_factory=InitConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    montecarlo: MonteCarloConfig = field(default_factory=MonteCarloConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    check: CheckConfig = field(default_factory=CheckConfig)
    tune: TuneConfig = field(default_factory=TuneConfig)
    worst: WorstConfig = field(default_factory=WorstConfig)
    margin: MarginConfig = field(default_factory=MarginConfig)
    seed: int = 0
