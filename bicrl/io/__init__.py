"""File formats of bicrl, one module each, and the safe reading and writing of files.

ENV.json (:mod:`bicrl.io.environments`)
    An object with a ``"type"`` key that picks a builder from :data:`ENVIRONMENT_FORMATS`:

    ``"gridworld"``
        ``rows``, ``cols`` (int), ``goal``, ``start`` (lists of ``[row, col]``) required;
        ``slip``, ``gamma``, ``living_reward``, ``goal_reward`` optional (defaults of
        :func:`bicrl.model.gridworld.gridworld`); ``true_constraints`` (list of
        ``[row, col]``) and ``true_penalty`` optional.
    ``"tabular"``
        ``transitions`` (nested list of shape (S, A, S), or the path of a ``.npy`` file,
        relative paths resolved against the JSON file's folder), ``rewards`` (S numbers),
        ``terminal``, ``start`` (lists of state ids) and ``gamma`` required;
        ``true_constraints`` (state ids) and ``true_penalty`` optional.
    ``"pointmass"``
        The keyword arguments of :func:`bicrl.model.pointmass.pointmass`, all optional
        (``{"type": "pointmass"}`` alone gives its defaults): ``n_grid``, ``n_headings``
        (int), ``speeds`` (list of numbers), ``start``, ``goal_center``,
        ``constraint_center`` (``[x, y]``), ``goal_radius``, ``constraint_radius``,
        ``goal_reward``, ``living_reward``, ``gamma`` (numbers), ``bounds``
        (``[[x_min, y_min], [x_max, y_max]]``, default the unit square) and ``true_penalty``
        (a number <= 0, or ``null``). No ground truth unless given: without both
        ``constraint_center`` and ``constraint_radius`` there are no true constraints,
        and without ``true_penalty`` no true penalty.
    ``"gymnasium"`` (:mod:`bicrl.io.gymnasium_environments`, needs the ``gymnasium`` extra)
        ``id`` (one of Gymnasium's toy-text environments with a table ``unwrapped.P``)
        required; ``kwargs`` (JSON scalars), ``gamma`` (default 0.95) and ``rewards``
        (S numbers, not for CliffWalking) optional. CliffWalking ids carry the cliff as the
        true constraints (:mod:`bicrl.envs.cliff_walking`).

    Unknown or duplicate keys, missing keys, wrong types, NaN or inf, and out-of-range
    values raise ValueError naming the file and the key.
DEMOS.csv (:mod:`bicrl.io.demonstrations`)
    A header row naming ``state,action`` (or ``row,col,action`` for a gridworld) and
    optionally ``trajectory`` and ``demonstrator`` (a name per row: one rationality per
    demonstrator with ``--beta-prior``), in any order; then one state-action pair per row,
    in time order. Errors name the file and the line.
Position files (:mod:`bicrl.io.positions`)
    One continuous trajectory per CSV file, rows ``x,y`` (inside ``bounds`` where given).
POSTERIOR.nc (:mod:`bicrl.io.posterior`)
    The ArviZ DataTree of :func:`bicrl.analysis.convert.mcmc_to_datatree`, its root
    attributes recording how it was made (see :func:`posterior_attributes`).
POLICY.json (:mod:`bicrl.io.policy`)
    A policy planned from a posterior by ``bicrl plan``: one action id per state, how it
    was planned, its returns and violation probabilities, and the policies beside it.
queries.csv, rounds.csv (:mod:`bicrl.io.queries`)
    The expert's answers and the per-round metrics of ``bicrl active``.

Every text input is read through :mod:`bicrl.io.bounded_reads` (regular files or pipes,
bounded size, UTF-8 errors naming the line), and every writer goes through
:func:`atomic_write` (:mod:`bicrl.io.atomic_writes`): a failed write leaves any existing
file untouched. ``demonstrations_text`` and ``posterior_writer`` give the content for a
set of files written all-or-nothing with :func:`atomic_write_all`.
A command holds :func:`~bicrl.io.output_lock.output_lock` on its output while it writes,
so that two runs never write the same file.
"""

from bicrl.io.atomic_writes import NamedPath, WriteError, atomic_write, atomic_write_all, check_outputs, text_writer
from bicrl.io.bounded_reads import read_utf8_text
from bicrl.io.demonstrations import demonstrations_text, read_demonstrations, write_demonstrations
from bicrl.io.environments import (
    ENVIRONMENT_FORMATS,
    EnvironmentFormat,
    environment_files,
    environment_from_spec,
    load_environment_spec,
    read_environment,
    write_environment_spec,
)
from bicrl.io.policy import POLICY_FORMAT, policy_document, policy_text, write_policy
from bicrl.io.positions import position_file_paths, read_position_files
from bicrl.io.posterior import (
    environment_of_posterior,
    grid_shape_of_posterior,
    posterior_attributes,
    posterior_writer,
    read_posterior,
    write_posterior,
)
from bicrl.io.queries import QueryRecord, queries_text, read_queries, rounds_text, write_queries, write_rounds

__all__ = [
    "ENVIRONMENT_FORMATS",
    "EnvironmentFormat",
    "NamedPath",
    "POLICY_FORMAT",
    "QueryRecord",
    "WriteError",
    "atomic_write",
    "atomic_write_all",
    "check_outputs",
    "demonstrations_text",
    "environment_files",
    "environment_from_spec",
    "environment_of_posterior",
    "grid_shape_of_posterior",
    "load_environment_spec",
    "policy_document",
    "policy_text",
    "position_file_paths",
    "posterior_attributes",
    "posterior_writer",
    "queries_text",
    "read_demonstrations",
    "read_environment",
    "read_position_files",
    "read_posterior",
    "read_queries",
    "rounds_text",
    "read_utf8_text",
    "text_writer",
    "write_demonstrations",
    "write_environment_spec",
    "write_policy",
    "write_posterior",
    "write_queries",
    "write_rounds",
]
