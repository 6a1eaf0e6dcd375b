"""Compilation of a default Gibbs run with NumPyro's Beta against :class:`~bicrl.model.lean_beta.LeanBeta`.

Run: ``.venv/bin/python benchmarks/beta_compilation.py [--rounds 2]``

A default run (``gibbs``, ``Beta(1, 9)``) on the paper workload, 2 chains x (3 + 2) sweeps,
with JAX's persistent compilation cache off, so that every run compiles its programs
afresh. Each round runs both variants in this process, alternately, after one warm-up run
(so that the small eager operations both share are compiled before either is timed):

- ``numpyro``: the model samples ``constraint_probability`` from NumPyro's ``Beta`` and the
  restart bound calls ``jax.scipy.special.betaln`` (the code before ``lean_beta``);
- ``lean``: the library as it is.

Printed per variant: the seconds of XLA compilation of the programs (from
``jax_log_compiles``), those of the three largest, and the run's wall time, each the median
over the rounds, and the ratio lean / numpyro. Draws are not compared here: the pinned
hashes of ``tests/samplers/test_draw_hashes.py`` (Beta cases) do that.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import statistics
import sys
import time


class _CompileLog(logging.Handler):
    def __init__(self):
        super().__init__()
        self.seconds = []

    def emit(self, record):
        message = record.getMessage()
        if message.startswith("Finished XLA compilation of"):
            words = message.split()
            self.seconds.append((words[4], float(words[6])))


@contextlib.contextmanager
def _numpyro_beta():
    """The code before ``lean_beta``: NumPyro's Beta in the model, JAX's betaln in the restart bound."""
    import jax

    import bicrl.samplers.restarts as restarts

    # The package exports the function bicrl_model under the module's name: take the module itself.
    model_module = sys.modules["bicrl.model.bicrl_model"]

    def betaln_bits_prior(constraints, beta_prior, log_prior, penalty_log_prior):
        if beta_prior is None:
            return log_prior - penalty_log_prior
        a, b = beta_prior
        n_states = constraints.shape[-1]
        n_on = constraints.sum(axis=-1).astype(log_prior.dtype)
        return jax.scipy.special.betaln(a + n_on, b + n_states - n_on) - jax.scipy.special.betaln(a, b)

    saved = model_module.lean_beta, restarts.log_bits_prior
    model_module.lean_beta, restarts.log_bits_prior = (lambda prior: prior), betaln_bits_prior
    try:
        yield
    finally:
        model_module.lean_beta, restarts.log_bits_prior = saved


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    options = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_log_compiles", True)
    log = _CompileLog()
    jax_logger = logging.getLogger("jax")
    jax_logger.addHandler(log)
    jax_logger.setLevel(logging.WARNING)
    jax_logger.propagate = False

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from workloads import paper_workload

    from bicrl.model import make_problem
    from bicrl.samplers.registry import run_sampler
    from bicrl.samplers.run_settings import make_run_settings

    environment, demonstrations = paper_workload()

    def one_run(seed):
        log.seconds.clear()
        started = time.perf_counter()
        problem = make_problem(environment.mdp, demonstrations)  # the default priors: Beta(1, 9)
        run_sampler("gibbs", problem, make_run_settings(num_samples=2, num_warmup=3, num_chains=2, seed=seed))
        wall = time.perf_counter() - started
        largest = sorted(log.seconds, key=lambda item: -item[1])[:3]
        return {"compile": sum(seconds for _, seconds in log.seconds), "wall": wall, "largest": largest}

    one_run(0)  # warm-up: the small eager programs both variants share
    results = {"numpyro": [], "lean": []}
    for round_index in range(options.rounds):
        for variant in ("numpyro", "lean") if round_index % 2 == 0 else ("lean", "numpyro"):
            context = _numpyro_beta() if variant == "numpyro" else contextlib.nullcontext()
            with context:
                results[variant].append(one_run(round_index + 1))
    summary = {}
    for variant, runs in results.items():
        summary[variant] = {
            "compile_s": round(statistics.median(run["compile"] for run in runs), 1),
            "wall_s": round(statistics.median(run["wall"] for run in runs), 1),
            "largest": [(name, round(seconds, 1)) for name, seconds in runs[-1]["largest"]],
        }
        print(variant, summary[variant])
    ratio = summary["lean"]["compile_s"] / summary["numpyro"]["compile_s"]
    print(f"compilation lean / numpyro: {ratio:.2f}")
    summary["ratio"] = round(ratio, 2)
    return summary


if __name__ == "__main__":
    main()
