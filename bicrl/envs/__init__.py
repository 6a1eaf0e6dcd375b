"""Environments from other libraries as bicrl MDPs.

- :mod:`bicrl.envs.gymnasium`: any Gymnasium environment with a transition table
  ``env.unwrapped.P`` (FrozenLake, CliffWalking, Taxi), :func:`~bicrl.envs.gymnasium.tabular_mdp`;
- :mod:`bicrl.envs.cliff_walking`: CliffWalking with the cliff unknown to the model;
- :mod:`bicrl.envs.transition_table`: reading and validating such a table (no Gymnasium needed).

Gymnasium is an optional extra (``pip install 'bicrl[gymnasium]'``), imported only by
:func:`~bicrl.envs.gymnasium.make_tabular_env`; importing this package does not import it.
"""
