"""megadagger: interactive imitation learning from multiple imperfect experts (MEGA-DAgger).

Subpackages (dependencies point downwards only)::

    experiments  -> il, scenarios -> experts -> tracks, sim

``il`` is domain-agnostic and imports none of the racing packages. Importing ``megadagger``
registers the Gymnasium envs ``megadagger/F110-v0`` and ``megadagger/Overtaking-v0`` (string
entry points: nothing is loaded).
"""

from importlib import metadata as _metadata

try:  # one source of truth: the version in pyproject.toml, as installed
    __version__: str = _metadata.version("megadagger")
except _metadata.PackageNotFoundError:  # source tree on sys.path without an install
    __version__ = "0+unknown"

from megadagger.registration import register_envs as _register_envs

_register_envs()  # makes gymnasium.make("megadagger/F110-v0") work after `import megadagger`
