"""Has a posterior converged? One verdict from ArviZ's split R-hat and bulk/tail ESS.

The verdict covers the penalty, the shared constraint probability and the rationality
``beta`` (when they are latent sites) and every constraint bit; none is left out.

- A bit's trace is its Rao-Blackwellised conditional ``P(C_k = 1 | rest)`` where the kernel
  recorded one (``sample_stats.conditional_probability``, :class:`~bicrl.samplers.gibbs.GibbsSweep`),
  otherwise its 0/1 draws. The conditional is what a Gibbs-type kernel samples: it is
  evaluated at every draw of everything else, so its R-hat and ESS are defined even for a
  bit the data pin to one value, and they are smoother than those of the 0/1 draws.
- A bit whose 0/1 draws never change in any chain, with no conditional recorded, has not
  been sampled: it counts as unconverged.
- A conditional that is exactly constant over every draw of every chain is known exactly
  (its Monte Carlo error is 0): it counts as converged.
- The penalty, the other scalar sites and every *uncertain* bit (posterior mean in
  ``[0.05, 0.95]``) need split R-hat <= ``max_rhat`` and bulk and tail ESS >= ``min_ess``.
- A *rare* bit (posterior mean below 0.05) or a *near-certain* one (above 0.95) that every
  chain puts on the same side of the band (each chain's own mean there) is judged by that
  agreement alone. Its R-hat is not judged: the conditional of a bit at 1e-6 is a nuisance
  function of the penalty, whose rank R-hat swings with one chain's excursion while the bit's
  mean moves by 1e-6 (measured: ``benchmarks/README.md``, "The verdict's rare bits").
- A rare or near-certain bit that some chain puts across the band *straddles* it, and is
  judged as an uncertain bit is, by R-hat and ESS: a chain that visits a mode where the bit is
  common gives it a large R-hat (the chains *disagree* on it), while a pooled mean of 0.04
  with one chain at 0.054 is Monte Carlo error, not disagreement (measured:
  ``benchmarks/README.md``, "Recorded positions, ninth session").
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

# ArviZ's diagnostics package (the top-level ``arviz`` also imports its plotting, about 1 s more).
import arviz_stats as az
import numpy as np
import xarray as xr

from bicrl.analysis.convert import CONDITIONAL_FIELD, MASS_BOUND_ATTRIBUTE, RESTARTS_ATTRIBUTE
from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    PENALTY_LOCATION_SITE,
    PENALTY_SITE,
    PENALTY_SPREAD_SITE,
    RATIONALITY_SCALE_SITE,
    RATIONALITY_SITE,
)
from bicrl.model.features import FEATURE_DIM
from bicrl.model.state_actions import ACTION_DIM

__all__ = [
    "BitDiagnostics",
    "Convergence",
    "bit_diagnostics",
    "convergence",
    "format_convergence",
    "MAX_RHAT",
    "MIN_ESS",
    "UNCERTAIN_BAND",
    "CONDITIONAL_FIELD",
]

MAX_RHAT = 1.01
MIN_ESS = 400.0
UNCERTAIN_BAND = (0.05, 0.95)
"""A bit whose posterior mean lies in this band is uncertain: judged by R-hat and ESS."""


class Convergence(NamedTuple):
    """The convergence verdict of one posterior.

    Attributes
    ----------
    converged : bool
    max_rhat : float
        Worst split R-hat over the judged quantities: the scalar sites, the uncertain bits,
        the rare bits the chains disagree on, and the bits that never moved (inf).
    min_ess_bulk, min_ess_tail : float
        Smallest bulk and tail ESS over the penalty, the uncertain bits and the straddling ones.
    n_chains, n_draws : int
    never_moved : int
        Bits whose 0/1 draws never changed and that have no recorded conditional.
    disagreeing_bits : int
        Rare or near-certain bits (pooled mean outside :data:`UNCERTAIN_BAND`) on which some
        chain's own mean lies on the other side of the band, with R-hat above ``max_rhat``.
    worst : str
        The quantity with the worst R-hat (``penalty`` or ``constraints[row, col]``).
    cause : str
        Why it has not converged ('' when it has).
    remedy : str
        What to try ('' when converged).
    chain_penalty_means : tuple of float
        E[penalty] per chain (chains in different modes show here).
    restarted_chains : tuple of int
        Chains the kernel restarted from other chains in its warm-up (``GibbsSweep``), from the
        tree's attribute ``warmup_restarts``; empty when none was or the kernel does not.
    restart_log_mass_bounds : tuple of float
        For each of them, the log of the bound on the posterior mass its region held.
    """

    converged: bool
    max_rhat: float
    min_ess_bulk: float
    min_ess_tail: float
    n_chains: int
    n_draws: int
    never_moved: int
    disagreeing_bits: int
    worst: str
    cause: str
    remedy: str
    chain_penalty_means: tuple
    restarted_chains: tuple = ()
    restart_log_mass_bounds: tuple = ()

    def as_attributes(self) -> dict:
        """The verdict as netCDF attributes of a posterior file."""
        return {
            "convergence": "converged" if self.converged else "not converged",
            "convergence_max_rhat": float(self.max_rhat),
            "convergence_min_ess_bulk": float(self.min_ess_bulk),
            "convergence_min_ess_tail": float(self.min_ess_tail),
            "convergence_never_moved": int(self.never_moved),
            "convergence_disagreeing_bits": int(self.disagreeing_bits),
            "convergence_cause": self.cause,
            "convergence_remedy": self.remedy,
        }


def _diagnostics(values):
    """Split R-hat, bulk and tail ESS of an array (chain, draw, k); NaN where a trace is constant."""
    dataset = xr.Dataset({"x": (("chain", "draw", "quantity"), values)})
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        rhat = np.asarray(az.rhat(dataset, method="rank")["x"], dtype=float)
        bulk = np.asarray(az.ess(dataset, method="bulk")["x"], dtype=float)
        tail = np.asarray(az.ess(dataset, method="tail")["x"], dtype=float)
    return rhat, bulk, tail


def _bit_name(index: int, shape) -> str:
    if len(shape) <= 1:
        return f"{CONSTRAINTS_SITE}[{index}]"
    return f"{CONSTRAINTS_SITE}[{', '.join(str(int(i)) for i in np.unravel_index(index, shape))}]"


class BitDiagnostics(NamedTuple):
    """Per-bit diagnostics of the trace the verdict judges (see the module docstring).

    Attributes
    ----------
    rhat, ess_bulk, ess_tail : ndarray, shape (S,)
        inf / 0 / 0 for a bit never sampled; 1 / inf / inf for an exactly constant conditional.
    mean : ndarray, shape (S,)
        Posterior mean of the trace (the Rao-Blackwellised marginal where recorded).
    chain_mean : ndarray, shape (C, S)
        Each chain's mean of the trace.
    never_moved : ndarray, shape (S,), bool
        0/1 draws constant in every chain, with no conditional recorded.
    rao_blackwellised : bool
        Whether the traces are the recorded conditionals.
    """

    rhat: np.ndarray
    ess_bulk: np.ndarray
    ess_tail: np.ndarray
    mean: np.ndarray
    chain_mean: np.ndarray
    never_moved: np.ndarray
    rao_blackwellised: bool


def bit_diagnostics(tree) -> BitDiagnostics:
    """Split R-hat, bulk and tail ESS of every constraint bit, a bit never sampled counted as the worst."""
    bits = np.asarray(tree["posterior"][CONSTRAINTS_SITE].values, dtype=float)
    n_chains, n_draws = bits.shape[:2]
    bits = bits.reshape(n_chains, n_draws, -1)
    conditional = None
    if "sample_stats" in tree.children and CONDITIONAL_FIELD in tree["sample_stats"]:
        conditional = np.asarray(tree["sample_stats"][CONDITIONAL_FIELD].values, dtype=float)
        conditional = conditional.reshape(n_chains, n_draws, -1)
    traces = conditional if conditional is not None else bits
    constant = np.all(traces == traces[:1, :1], axis=(0, 1))

    bit_rhat, bit_bulk, bit_tail = _diagnostics(traces)
    if n_chains * n_draws < 8:
        bit_rhat[:] = np.inf
    # Constant conditionals are exact (converged); constant 0/1 draws were never sampled.
    bit_rhat = np.where(constant, 1.0 if conditional is not None else np.inf, bit_rhat)
    bit_bulk = np.where(constant, np.inf if conditional is not None else 0.0, bit_bulk)
    bit_tail = np.where(constant, np.inf if conditional is not None else 0.0, bit_tail)
    chain_mean = traces.mean(axis=1)
    never_moved = constant if conditional is None else np.zeros_like(constant)
    return BitDiagnostics(
        bit_rhat, bit_bulk, bit_tail, chain_mean.mean(axis=0), chain_mean, never_moved, conditional is not None
    )


def straddling_bits(bit: BitDiagnostics) -> np.ndarray:
    """Which rare or near-certain bits some chain puts on the other side of :data:`UNCERTAIN_BAND`.

    The verdict judges them by R-hat and ESS, as uncertain bits (module docstring).

    Returns
    -------
    ndarray, shape (S,), bool
        False for the uncertain bits and for the bits that never moved (judged otherwise).
    """
    low, high = UNCERTAIN_BAND
    rare = (bit.mean < low) & np.any(bit.chain_mean >= low, axis=0)
    near_certain = (bit.mean > high) & np.any(bit.chain_mean <= high, axis=0)
    return (rare | near_certain) & ~bit.never_moved


def convergence(tree, max_rhat: float = MAX_RHAT, min_ess: float = MIN_ESS) -> Convergence:
    """The convergence verdict of a posterior DataTree (see the module docstring).

    Parameters
    ----------
    tree : xarray.DataTree
        With ``posterior.constraints`` (chain, draw, ...) and ``posterior.penalty`` (chain, draw),
        or (chain, draw, task) with per-task penalties: then each task's penalty is judged as
        a quantity of its own (``penalty[name]``), as are ``penalty_location`` and
        ``penalty_spread``, and ``chain_penalty_means`` are of the tasks' mean penalty.
    max_rhat, min_ess : float
        The thresholds.

    Returns
    -------
    Convergence
    """
    posterior = tree["posterior"]
    n_chains, n_draws, *bit_shape = posterior[CONSTRAINTS_SITE].shape
    penalty = np.asarray(posterior[PENALTY_SITE].values, dtype=float)
    if penalty.ndim == 3:  # one penalty per task: each judged as a quantity of its own
        task_names = posterior[PENALTY_SITE].coords[posterior[PENALTY_SITE].dims[2]].values.tolist()
        scalars = {f"{PENALTY_SITE}[{name}]": penalty[:, :, index] for index, name in enumerate(task_names)}
        for site in (PENALTY_LOCATION_SITE, PENALTY_SPREAD_SITE):
            if site in posterior:
                scalars[site] = np.asarray(posterior[site].values, dtype=float)
        # Chains in different modes show in the tasks' mean penalty as in a shared one.
        penalty = penalty.mean(axis=2)
    else:
        scalars = {PENALTY_SITE: penalty}
    if CONSTRAINT_PROBABILITY_SITE in posterior:
        scalars[CONSTRAINT_PROBABILITY_SITE] = np.asarray(posterior[CONSTRAINT_PROBABILITY_SITE].values, dtype=float)
    if RATIONALITY_SITE in posterior:
        beta = posterior[RATIONALITY_SITE]
        if beta.ndim == 3:  # one beta per demonstrator: each judged as a quantity of its own
            for index, name in enumerate(beta.coords[beta.dims[2]].values.tolist()):
                scalars[f"{RATIONALITY_SITE}[{name}]"] = np.asarray(beta.values[:, :, index], dtype=float)
        else:
            scalars[RATIONALITY_SITE] = np.asarray(beta.values, dtype=float)
    if RATIONALITY_SCALE_SITE in posterior:  # the demonstrators' shared scale (a hierarchical rationality)
        scalars[RATIONALITY_SCALE_SITE] = np.asarray(posterior[RATIONALITY_SCALE_SITE].values, dtype=float)

    bit = bit_diagnostics(tree)
    never_moved = int(bit.never_moved.sum())
    bit_rhat, bit_bulk, bit_tail = bit.rhat, bit.ess_bulk, bit.ess_tail
    uncertain = (bit.mean >= UNCERTAIN_BAND[0]) & (bit.mean <= UNCERTAIN_BAND[1])
    straddling = straddling_bits(bit)
    judged_as_uncertain = uncertain | straddling
    # A straddling bit whose chains differ beyond Monte Carlo error (NaN counts as beyond).
    disagreeing = straddling & ~(bit_rhat <= max_rhat)
    judged_by_rhat = judged_as_uncertain | bit.never_moved

    names, rhats, bulks, tails = [], [], [], []
    for name, values in scalars.items():
        rhat, bulk, tail = _diagnostics(values[..., None])
        names.append(name)
        rhats.append(rhat[0])
        bulks.append(bulk[0])
        tails.append(tail[0])
    constraints = posterior[CONSTRAINTS_SITE]
    # Feature constraints: a bit is named by its feature (constraints[lava]).
    feature_names = constraints.coords[FEATURE_DIM].values.tolist() if FEATURE_DIM in constraints.dims else None
    # State-action constraints: the last index is named by its action (constraints[2, 2, up]).
    action_names = constraints.coords[ACTION_DIM].values.tolist() if ACTION_DIM in constraints.dims else None
    for index in range(bit_rhat.shape[0]):
        if feature_names is not None:
            names.append(f"{CONSTRAINTS_SITE}[{feature_names[index]}]")
        elif action_names is not None:
            *state, action = np.unravel_index(index, bit_shape)
            names.append(f"{CONSTRAINTS_SITE}[{', '.join(str(int(i)) for i in state)}, {action_names[int(action)]}]")
        else:
            names.append(_bit_name(index, bit_shape))
        # A rare bit all chains agree on is judged by that agreement, not by its R-hat.
        rhats.append(bit_rhat[index] if judged_by_rhat[index] else 1.0)
        if judged_as_uncertain[index]:
            bulks.append(bit_bulk[index])
            tails.append(bit_tail[index])
    # A NaN diagnostic (a constant trace not caught above, too few draws) counts as the worst.
    rhats = np.asarray(rhats, dtype=float)
    bulks = np.asarray(bulks, dtype=float)
    tails = np.asarray(tails, dtype=float)
    rhats = np.where(np.isnan(rhats), np.inf, rhats)
    bulks = np.where(np.isnan(bulks), 0.0, bulks)
    tails = np.where(np.isnan(tails), 0.0, tails)
    worst_index = int(np.argmax(rhats))
    worst_rhat, min_bulk, min_tail = float(rhats[worst_index]), float(bulks.min()), float(tails.min())
    n_disagreeing = int(disagreeing.sum())
    converged = bool(
        worst_rhat <= max_rhat and min_bulk >= min_ess and min_tail >= min_ess and n_chains >= 2 and not n_disagreeing
    )

    chain_means = tuple(float(m) for m in penalty.mean(axis=1))
    cause, remedy = "", ""
    if not converged:
        cause, remedy = _explain(
            n_chains,
            n_draws,
            never_moved,
            n_disagreeing,
            worst_rhat,
            min_bulk,
            min_tail,
            names[worst_index],
            penalty,
            max_rhat,
            min_ess,
        )
    return Convergence(
        converged=converged,
        max_rhat=worst_rhat,
        min_ess_bulk=min_bulk,
        min_ess_tail=min_tail,
        n_chains=n_chains,
        n_draws=n_draws,
        never_moved=never_moved,
        disagreeing_bits=n_disagreeing,
        worst=names[worst_index],
        cause=cause,
        remedy=remedy,
        chain_penalty_means=chain_means,
        **_restarts(tree.attrs),
    )


def _restarts(attrs) -> dict:
    """``restarted_chains`` and their bounds from a tree's warm-up attributes (none if absent)."""
    restarts = np.atleast_1d(np.asarray(attrs.get(RESTARTS_ATTRIBUTE, []), dtype=float))
    bounds = np.atleast_1d(np.asarray(attrs.get(MASS_BOUND_ATTRIBUTE, [np.nan] * restarts.size), dtype=float))
    if bounds.shape != restarts.shape:  # a file written by something else: report no restarts
        return {}
    chains = np.flatnonzero(restarts > 0)
    return {
        "restarted_chains": tuple(int(chain) for chain in chains),
        "restart_log_mass_bounds": tuple(float(bounds[chain]) for chain in chains),
    }


def _explain(
    n_chains, n_draws, never_moved, n_disagreeing, worst_rhat, min_bulk, min_tail, worst, penalty, max_rhat, min_ess
):
    """The likely cause of non-convergence and a remedy, as two sentences."""
    if n_chains < 2:
        return (
            "one chain cannot show whether chains started apart agree (split R-hat needs several)",
            "run 4 chains (--chains 4)",
        )
    chain_means = penalty.mean(axis=1)
    pooled_sd = float(np.sqrt(penalty.var(axis=1).mean()))
    spread = float(chain_means.max() - chain_means.min())
    if never_moved:
        return (
            f"{never_moved} constraint bit(s) never changed in any chain: they were not sampled",
            "use a kernel that visits every bit each step (--sampler gibbs) or run longer",
        )
    if (worst_rhat > max_rhat or n_disagreeing) and spread > 2.0 * pooled_sd:
        per_chain = ", ".join(f"{m:.1f}" for m in chain_means)
        return (
            f"the chains sit in different modes (E[penalty] per chain: {per_chain}; worst R-hat {worst_rhat:.2f} "
            f"at {worst})",
            "run longer with more warm-up (--steps, --warmup), or a sparser constraint prior (--constraint-prior)",
        )
    if n_disagreeing:
        return (
            f"the chains disagree on whether {n_disagreeing} rare or near-certain bit(s) are so (some chain's mean "
            f"lies across [{UNCERTAIN_BAND[0]}, {UNCERTAIN_BAND[1]}] from the others'; worst R-hat "
            f"{worst_rhat:.3f} at {worst})",
            "run longer with more warm-up (--steps, --warmup)",
        )
    longer = f"run longer (--steps {int(n_draws * max(2, np.ceil(min_ess / max(min(min_bulk, min_tail), 1.0))))})"
    if min(min_bulk, min_tail) >= min_ess:
        # Enough effective draws, but the chains' halves still differ a little: R-hat alone fails.
        return (
            f"the chains still differ slightly (worst R-hat {worst_rhat:.3f} at {worst}, above {max_rhat}), "
            f"although each has enough effective draws (smallest bulk/tail ESS {min_bulk:.0f}/{min_tail:.0f})",
            longer,
        )
    return (
        f"too few effective draws (worst R-hat {worst_rhat:.3f} at {worst}; smallest bulk/tail ESS "
        f"{min_bulk:.0f}/{min_tail:.0f}, {n_chains} x {n_draws} draws, {min_ess:.0f} needed)",
        longer,
    )


def format_convergence(verdict: Convergence) -> str:
    """The verdict as two to four lines of text for the terminal."""
    head = (
        f"Convergence: worst split R-hat {verdict.max_rhat:.3f}, smallest bulk ESS {verdict.min_ess_bulk:.0f}, "
        f"tail ESS {verdict.min_ess_tail:.0f} (penalty and every bit with mean in [{UNCERTAIN_BAND[0]}, "
        f"{UNCERTAIN_BAND[1]}]; {verdict.n_chains} chain(s) x {verdict.n_draws} draws); rare and near-certain "
        f"bits: "
        + (f"{verdict.disagreeing_bits} the chains disagree on" if verdict.disagreeing_bits else "every chain agrees")
    )
    if verdict.restarted_chains:
        bounds = ", ".join(f"e^{bound:.0f}" for bound in verdict.restart_log_mass_bounds)
        head += (
            f"\nWarm-up: chain(s) {', '.join(map(str, verdict.restarted_chains))} restarted from another chain; "
            f"the region each left held at most {bounds} of the posterior mass"
        )
    if verdict.converged:
        return f"{head}\nVerdict: converged (R-hat <= {MAX_RHAT}, ESS >= {MIN_ESS:.0f})"
    return f"{head}\nVerdict: NOT converged: {verdict.cause}.\nRemedy: {verdict.remedy}."
