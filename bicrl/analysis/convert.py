"""ArviZ DataTrees from BICRL runs.

Layout of the DataTree
----------------------
``posterior``
    ``constraints`` with dims ``(chain, draw, row, col)`` for a gridworld and
    ``(chain, draw, state)`` otherwise; ``penalty`` ``(chain, draw)``; and
    ``constraint_probability`` under a Beta prior.
``sample_stats``
    ``lp`` (the log joint, NumPyro's ``-potential_energy``) and ``acceptance_rate``.
``map_estimate``
    Per chain, the highest log-joint state the chain visited (``lp`` and the sites).
Root attributes record the sampler, its settings, the seed and the package version.
"""

from __future__ import annotations

import arviz as az
import numpy as np
import xarray as xr

from bicrl.model.bicrl_model import CONSTRAINTS_SITE

__all__ = ["mcmc_to_datatree", "samples_to_datatree", "constraint_dims", "flat_constraints"]


def constraint_dims(grid_shape) -> tuple[list[str], dict]:
    """Dimension names and coordinates of ``constraints`` (without chain and draw)."""
    if grid_shape is None:
        return ["state"], {}
    rows, cols = grid_shape
    return ["row", "col"], {"row": np.arange(rows), "col": np.arange(cols)}


def _shape_constraints(values, grid_shape):
    values = np.asarray(values)
    return values if grid_shape is None else values.reshape(*values.shape[:-1], *grid_shape)


def samples_to_datatree(
    samples: dict,
    sample_stats: dict | None = None,
    map_estimate: dict | None = None,
    grid_shape=None,
    attrs: dict | None = None,
    state_coords: dict | None = None,
) -> xr.DataTree:
    """Build the DataTree from arrays with leading ``(chain, draw)`` dims.

    Parameters
    ----------
    samples : dict
        Site -> array of shape (chain, draw, ...); ``constraints`` is (chain, draw, S).
    sample_stats : dict, optional
        ``lp`` and ``acceptance_rate``, shape (chain, draw).
    map_estimate : dict, optional
        ``lp`` (chain,) and site values with a leading chain dim.
    grid_shape : (rows, cols), optional
    attrs : dict, optional
        Root attributes (netCDF-compatible scalars and strings).
    state_coords : dict, optional
        Extra coordinates on the ``state`` dimension (for instance ``x`` and ``y``
        positions), name -> array of shape (S,); only without ``grid_shape``.
    """
    dims, coords = constraint_dims(grid_shape)
    posterior = {name: np.asarray(value) for name, value in samples.items()}
    posterior[CONSTRAINTS_SITE] = _shape_constraints(posterior[CONSTRAINTS_SITE], grid_shape)
    groups = {"posterior": posterior}
    if sample_stats:
        groups["sample_stats"] = {name: np.asarray(value) for name, value in sample_stats.items()}
    tree = az.from_dict(groups, dims={CONSTRAINTS_SITE: dims}, coords=coords)
    if state_coords:
        tree["posterior"] = (
            tree["posterior"]
            .to_dataset()
            .assign_coords({name: ("state", np.asarray(value)) for name, value in state_coords.items()})
        )
    if map_estimate:
        data_vars = {}
        for name, value in map_estimate.items():
            value = np.asarray(value)
            if name == CONSTRAINTS_SITE:
                data_vars[name] = (["chain", *dims], _shape_constraints(value, grid_shape))
            else:
                data_vars[name] = (["chain"], value)
        tree["map_estimate"] = xr.Dataset(data_vars, coords={"chain": np.arange(len(map_estimate["lp"])), **coords})
    tree.attrs.update(attrs or {})
    return tree


def mcmc_to_datatree(mcmc, grid_shape=None, attrs: dict | None = None, state_coords: dict | None = None) -> xr.DataTree:
    """Convert a finished :class:`numpyro.infer.MCMC` run of a BICRL kernel.

    ``sample_stats`` is filled from the extra fields ``potential_energy`` and
    ``accept_prob`` when they were collected; ``map_estimate`` from the kernel's last
    state when it tracks one (``GridWalk`` does).
    """
    samples = {name: np.asarray(value) for name, value in mcmc.get_samples(group_by_chain=True).items()}
    extra = mcmc.get_extra_fields(group_by_chain=True)
    sample_stats = {}
    if "potential_energy" in extra:
        sample_stats["lp"] = -np.asarray(extra["potential_energy"])
    if "accept_prob" in extra:
        sample_stats["acceptance_rate"] = np.asarray(extra["accept_prob"])
    map_estimate = None
    last_state = mcmc.last_state
    if hasattr(last_state, "map_z"):
        n_chains = samples[CONSTRAINTS_SITE].shape[0]
        map_estimate = {
            # A single chain's state has no chain dim; vectorised chains have one.
            name: np.asarray(value).reshape(n_chains, *samples[name].shape[2:])
            for name, value in last_state.map_z.items()
        }
        map_estimate["lp"] = -np.asarray(last_state.map_potential_energy).reshape(n_chains)
    return samples_to_datatree(samples, sample_stats, map_estimate, grid_shape, attrs, state_coords)


def flat_constraints(values, grid_shape=None) -> np.ndarray:
    """Collapse trailing ``(row, col)`` dims of a constraints array back to ``(S,)``."""
    values = np.asarray(values)
    return values if grid_shape is None else values.reshape(*values.shape[:-2], -1)
