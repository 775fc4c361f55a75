"""megadagger: interactive imitation learning from multiple imperfect experts (MEGA-DAgger).

Subpackages (dependencies point downwards only)::

    experiments  -> il, scenarios -> experts -> tracks, sim

``il`` is domain-agnostic and imports none of the racing packages. Importing ``megadagger``
registers the Gymnasium envs ``megadagger/F110-v0`` and ``megadagger/Overtaking-v0`` (string
entry points: nothing is loaded).
"""

__version__ = "0.1.0"

from megadagger.registration import register_envs as _register_envs

_register_envs()  # makes gymnasium.make("megadagger/F110-v0") work after `import megadagger`
